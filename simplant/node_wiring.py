"""Which DBC signals a plant bus node reads and writes, and which model variable each one is.

A :class:`NodeWiring` names every signal as ``"Message.Signal"``. :func:`message_plan` groups
them by message once, checking them against the DBC, so the node's per-exchange work is a
loop over prepared codecs.
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database

from protocol.codec import MessageCodec, Receiver
from protocol.database import resolve_signal

# Commands are held until a better one arrives, as a drive does: the checker never times out.
_NEVER = 1_000_000


@dataclass(frozen=True)
class SensorWire:
    """DBC signal ``signal`` carries model output ``output`` times ``scale`` (bus units per
    model unit). ``name`` is what fault windows target. ``span``: the range (bus units) the
    transmitter saturates at, when narrower than the DBC signal's (None: the DBC range); a
    failed transmitter reads the DBC signal's minimum either way (NAMUR NE 43: below range)."""

    signal: str
    output: int
    name: str
    scale: float = 1.0
    span: tuple[float, float] | None = None


@dataclass(frozen=True)
class ActuatorWire:
    """DBC command signal ``signal`` drives the model input at this wire's position in
    :attr:`NodeWiring.actuators`; ``feedback`` reports the position it took (None: no
    feedback). ``name`` is what fault windows and safe values name."""

    signal: str
    name: str
    feedback: str | None = None


@dataclass(frozen=True)
class NodeWiring:
    """A plant node's signals. ``actuators[j]`` drives model input ``j``. ``disturbances``:
    measured disturbances the node reports beside its outputs (``Message.Signal``, values from
    the node's model, not subject to sensor faults). ``heartbeat``: the node's heartbeat
    message, one signal carrying the NMT state (None: no heartbeat). ``sync``: the runtime's
    SYNC message (None: no SYNC mode)."""

    sensors: tuple[SensorWire, ...]
    actuators: tuple[ActuatorWire, ...]
    disturbances: tuple[str, ...] = ()
    heartbeat: str | None = None
    sync: str | None = None


@dataclass(frozen=True)
class SensorMessage:
    """One sensor frame: its codec, (signal, sensor index) and (signal, disturbance index).
    ``order``: per signal in codec order, its index in the readings followed by the
    disturbances (what :meth:`CompiledCodec.encode` takes, no dict per frame)."""

    codec: MessageCodec
    sensors: tuple[tuple[str, int], ...]
    disturbances: tuple[tuple[str, int], ...]
    order: tuple[int, ...] = ()


@dataclass(frozen=True)
class FeedbackMessage:
    """One feedback frame: its codec and (signal, model input index). ``order``: the model
    input index per signal in codec order; ``ranges``: (low, high) per signal in that order."""

    codec: MessageCodec
    inputs: tuple[tuple[str, int], ...]
    order: tuple[int, ...] = ()
    ranges: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class ActuatorMessage:
    """One command frame: its E2E receiver and (signal, model input index). ``positions``:
    (position in the decoded tuple, model input index) per bound signal."""

    receiver: Receiver
    inputs: tuple[tuple[str, int], ...]
    positions: tuple[tuple[int, int], ...] = ()


@dataclass(frozen=True)
class MessagePlan:
    """The wiring resolved against a DBC. Ranges are (low, high) in bus units."""

    sensors: tuple[SensorMessage, ...]
    feedback: tuple[FeedbackMessage, ...]
    actuators: dict[int, ActuatorMessage]  # by frame ID
    sensor_ranges: tuple[tuple[float, float], ...]  # per sensor wire, where it saturates
    sensor_failed: tuple[float, ...]  # per sensor wire, what it reads when failed
    disturbance_ranges: tuple[tuple[float, float], ...]  # per disturbance
    feedback_ranges: dict[str, tuple[float, float]]  # by qualified feedback signal
    heartbeat: MessageCodec | None
    sync_id: int | None


def message_plan(db: Database, wiring: NodeWiring) -> MessagePlan:
    """Group ``wiring`` by message; ValueError (or the protocol's UnknownSignalError) naming
    the signal or message that does not fit the DBC."""
    heartbeat = MessageCodec(db, wiring.heartbeat) if wiring.heartbeat else None
    if heartbeat is not None and len(heartbeat.signal_names) != 1:
        raise ValueError(f"heartbeat message {heartbeat.name}: expected one signal (the NMT state), "
                         f"got {list(heartbeat.signal_names)}")
    return MessagePlan(
        sensors=_sensor_messages(db, wiring),
        feedback=_feedback_messages(db, wiring),
        actuators=_actuator_messages(db, wiring),
        sensor_ranges=tuple(_sensor_range(db, w) for w in wiring.sensors),
        sensor_failed=tuple(_range(db, w.signal)[0] for w in wiring.sensors),
        disturbance_ranges=tuple(_range(db, s) for s in wiring.disturbances),
        feedback_ranges={w.feedback: _range(db, w.feedback) for w in wiring.actuators if w.feedback},
        heartbeat=heartbeat,
        sync_id=db.get_message_by_name(wiring.sync).frame_id if wiring.sync else None,
    )


def _range(db: Database, signal: str) -> tuple[float, float]:
    ref = resolve_signal(db, signal)
    return ref.minimum, ref.maximum


def _sensor_range(db: Database, wire: SensorWire) -> tuple[float, float]:
    lo, hi = _range(db, wire.signal)
    if wire.span is not None:
        lo, hi = max(lo, wire.span[0]), min(hi, wire.span[1])
        if not lo < hi:
            raise ValueError(f"sensor {wire.name}: range {wire.span} lies outside {wire.signal}'s DBC range")
    return lo, hi


def _grouped(signals: list[tuple[str, str, int]]) -> dict[str, list[tuple[str, str, int]]]:
    """(kind, "Message.Signal", index) grouped by message, in order of first appearance."""
    by_message: dict[str, list[tuple[str, str, int]]] = {}
    for kind, qualified, index in signals:
        message, _, signal = qualified.partition(".")
        by_message.setdefault(message, []).append((kind, signal, index))
    return by_message


def _complete(codec: MessageCodec, bound: list[str], what: str) -> None:
    """A frame is encoded whole: every application signal of ``codec`` must be bound."""
    unbound = [s for s in codec.signal_names if s not in bound]
    if unbound:
        raise ValueError(f"{what} message {codec.name}: signals {unbound} are bound to nothing")


def _sensor_messages(db: Database, wiring: NodeWiring) -> tuple[SensorMessage, ...]:
    signals = [("sensor", w.signal, i) for i, w in enumerate(wiring.sensors)]
    signals += [("disturbance", s, k) for k, s in enumerate(wiring.disturbances)]
    out = []
    for message, slots in _grouped(signals).items():
        for _, signal, _ in slots:
            resolve_signal(db, f"{message}.{signal}")  # names a missing signal
        codec = MessageCodec(db, message)
        _complete(codec, [s for _, s, _ in slots], "sensor")
        pool = {s: (i if kind == "sensor" else len(wiring.sensors) + i) for kind, s, i in slots}
        out.append(SensorMessage(
            codec,
            tuple((s, i) for kind, s, i in slots if kind == "sensor"),
            tuple((s, k) for kind, s, k in slots if kind == "disturbance"),
            tuple(pool[s] for s in codec.signal_names),
        ))
    return tuple(out)


def _feedback_messages(db: Database, wiring: NodeWiring) -> tuple[FeedbackMessage, ...]:
    signals = [("feedback", w.feedback, j) for j, w in enumerate(wiring.actuators) if w.feedback]
    out = []
    for message, slots in _grouped(signals).items():
        for _, signal, _ in slots:
            resolve_signal(db, f"{message}.{signal}")
        codec = MessageCodec(db, message)
        _complete(codec, [s for _, s, _ in slots], "feedback")
        by_name = {s: j for _, s, j in slots}
        out.append(FeedbackMessage(codec, tuple((s, j) for _, s, j in slots),
                                   tuple(by_name[s] for s in codec.signal_names),
                                   tuple(_range(db, f"{message}.{s}") for s in codec.signal_names)))
    return tuple(out)


def _actuator_messages(db: Database, wiring: NodeWiring) -> dict[int, ActuatorMessage]:
    signals = [("actuator", w.signal, j) for j, w in enumerate(wiring.actuators)]
    out = {}
    for message, slots in _grouped(signals).items():
        for _, signal, _ in slots:
            resolve_signal(db, f"{message}.{signal}")
        receiver = Receiver(MessageCodec(db, message), timeout_cycles=_NEVER)
        names = receiver.codec.signal_names
        out[receiver.codec.frame_id] = ActuatorMessage(receiver, tuple((s, j) for _, s, j in slots),
                                                       tuple((names.index(s), j) for _, s, j in slots))
    return out
