"""Where a plant's signals travel on the bus: the link between a plant description and a DBC.

A generated DBC (:mod:`protocol.plant_dbc`) comes with its contract; a user's own DBC comes
with a binding map that names, per plant signal, its ``Message.Signal``::

    {"sensors":   {"xD": "ColumnSensors.TopComposition", ...},  every plant output, by name
     "actuators": {"Reflux": "ColumnCommands.RefluxFlow", ...}, every plant input, by name
     "feedback"?: {"Reflux": "ColumnFeedback.RefluxFlowFb" | null, ...},
                  per input; absent: what the DBC's FeedbackOf attributes say
     "heartbeat"?: "Heartbeat_Plant" | null,                  the plant node's (default null)
     "sync"?: "Sync" | null}                                   SYNC mode on this bus (default null)

:func:`contract_from_binding_map` checks the map against the DBC and the description, and every
refusal is a :class:`BindingMapError` whose ``field`` is the key (``$.sensors.xD``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Database

from protocol.codec import MessageCodec
from protocol.coefficients import COMMAND_MESSAGES, RESERVED_OUTPUT_MESSAGES, RUNTIME_NODE
from protocol.database import SignalRef, e2e_data_id, feedback_signals, get_message, resolve_signal
from protocol.errors import ConfigurationError, ProtocolError
from protocol.plant_file import PlantDescription, PlantSignal
from protocol.strict_json import read_bounded
from protocol.strict_json import StrictJsonError, parse_strict_json

MAX_BINDING_MAP_BYTES = 1024 * 1024
MAX_QUALIFIED_NAME_LENGTH = 200
SYNC_MESSAGE = "Sync"
HEARTBEAT_PREFIX = "Heartbeat_"  # how the runtime recognizes other nodes' heartbeats
# What the runtime's CAN adapter opens on any bus, whatever the plant.
REQUIRED_RUNTIME_MESSAGES = ("Sync", "RuntimeStatus", "RuntimeCommand", "CommandAck", "Heartbeat_Runtime")
_REQUIRED = ("sensors", "actuators")
_OPTIONAL = ("feedback", "heartbeat", "sync")


@dataclass(frozen=True)
class BusContract:
    """Qualified DBC names (``Message.Signal``) per plant signal, in the plant's model order.

    ``sensors[i]`` carries plant output ``i``; ``actuators[j]`` commands plant input ``j``;
    ``feedback[j]`` reports the position input ``j`` took (None: the DBC has no feedback for
    it); ``heartbeat`` is the plant node's heartbeat message (None: the plant sends none, and
    the runtime must not expect one); ``sync`` is the runtime's SYNC message (None: no SYNC
    mode on this bus)."""

    sensors: tuple[str, ...]
    actuators: tuple[str, ...]
    feedback: tuple[str | None, ...]
    heartbeat: str | None = None
    sync: str | None = None


class BindingMapError(ConfigurationError):
    """A binding map was refused; ``field`` is the key (``$.actuators.Reflux``)."""


def load_binding_map(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The binding map in the file at ``path`` (size bounded, strict JSON, shape checked; its
    meaning is checked against a DBC by :func:`contract_from_binding_map`)."""
    try:
        document = parse_strict_json(read_bounded(path, MAX_BINDING_MAP_BYTES))
    except StrictJsonError as exc:
        raise BindingMapError("$", f"{os.fspath(path)}: {exc}") from None
    _check_shape(document)
    return document


def contract_from_binding_map(db: Database, desc: PlantDescription, mapping: Any) -> BusContract:
    """The contract ``mapping`` (module docstring) binds ``desc`` to on ``db``, checked: every
    plant signal bound to its own signal, which exists, travels in an E2E-protected message in
    the right direction, and whose DBC range covers the declared range (same unit); feedback as
    the DBC's FeedbackOf attributes link it; the heartbeat and SYNC messages as the runtime
    recognizes them; the runtime's own messages present."""
    _check_shape(mapping)
    _check_names(mapping, desc)
    missing = [name for name in REQUIRED_RUNTIME_MESSAGES if name not in {m.name for m in db.messages}]
    if missing:
        raise BindingMapError("$", f"the DBC lacks the runtime's own messages {missing} (take them from "
                              "fieldloop's boiler_header.dbc)")
    try:
        links = feedback_signals(db)
    except ProtocolError as exc:
        raise BindingMapError("$", f"the DBC's FeedbackOf attributes: {exc}") from None
    feedback_names = set(links.values())
    used: dict[str, str] = {}

    def bind(qualified: str, path: str, signal: PlantSignal, from_runtime: bool, measured: bool = False) -> str:
        ref = _resolve(db, qualified, path, from_runtime)
        _check_covers(ref, signal, path, strict=measured)
        if ref.qualified_name in used:
            raise BindingMapError(path, f"{ref.qualified_name} is already bound at {used[ref.qualified_name]}")
        used[ref.qualified_name] = path
        return ref.qualified_name

    sensors = []
    for signal in desc.outputs:
        path = f"$.sensors.{signal.name}"
        name = bind(mapping["sensors"][signal.name], path, signal, from_runtime=False, measured=True)
        if name in feedback_names:
            raise BindingMapError(path, f"{name} is actuator feedback (a FeedbackOf attribute), not a measurement")
        sensors.append(name)
    actuators = [bind(mapping["actuators"][s.name], f"$.actuators.{s.name}", s, from_runtime=True)
                 for s in desc.inputs]
    feedback: list[str | None] = []
    given = mapping.get("feedback", {})
    for signal, actuator in zip(desc.inputs, actuators):
        path = f"$.feedback.{signal.name}"
        linked = links.get(actuator)
        wanted = given.get(signal.name, linked)
        if wanted is None:
            if linked is not None:
                raise BindingMapError(path, f"the DBC links {linked} to {actuator} (FeedbackOf): the runtime "
                                      "will expect it, so the plant must send it")
            feedback.append(None)
            continue
        name = bind(wanted, path, signal, from_runtime=False)
        if name != linked:
            raise BindingMapError(path, f"no FeedbackOf attribute links {name} to {actuator}"
                                  + (f" (the DBC links {linked})" if linked else ""))
        feedback.append(name)
    return BusContract(
        sensors=tuple(sensors), actuators=tuple(actuators), feedback=tuple(feedback),
        heartbeat=_heartbeat(db, mapping.get("heartbeat")), sync=_sync(db, mapping.get("sync")),
    )


def _resolve(db: Database, qualified: str, path: str, from_runtime: bool) -> SignalRef:
    try:
        ref = resolve_signal(db, qualified)
        message = get_message(db, ref.message)
        protected = e2e_data_id(message) is not None
        MessageCodec(db, ref.message)  # refuses what the codecs cannot carry (bit ranges, multiplexing)
    except ProtocolError as exc:
        raise BindingMapError(path, str(exc)) from None
    if not protected:
        raise BindingMapError(path, f"message {ref.message} is not E2E protected (E2E_CRC, E2E_Counter, E2E_DataID)")
    sent_by_runtime = RUNTIME_NODE in message.senders
    if from_runtime and (not sent_by_runtime or ref.message in RESERVED_OUTPUT_MESSAGES):
        raise BindingMapError(path, f"message {ref.message} is not an actuator message sent by the "
                              f"{RUNTIME_NODE} node (senders {message.senders})")
    if not from_runtime and (sent_by_runtime or ref.message in COMMAND_MESSAGES):
        raise BindingMapError(path, f"message {ref.message} is sent by the {RUNTIME_NODE} node or is a "
                              "command: the plant must send it")
    return ref


def _check_covers(ref: SignalRef, signal: PlantSignal, path: str, strict: bool) -> None:
    """The DBC signal carries the declared range; a measurement (``strict``) with room beyond
    it: the runtime reads a DBC range end as a failed or saturated transmitter (NAMUR NE 43),
    so a reading at a declared limit must lie strictly inside the DBC's range."""
    if ref.unit and ref.unit != signal.unit:
        raise BindingMapError(path, f"{ref.qualified_name} is in {ref.unit!r}, the plant signal in {signal.unit!r}")
    if ref.minimum > signal.minimum or ref.maximum < signal.maximum:
        raise BindingMapError(
            path, f"{ref.qualified_name} carries {ref.minimum!r}..{ref.maximum!r}, less than the declared "
            f"range {signal.minimum!r}..{signal.maximum!r} {signal.unit}".rstrip())
    if strict and not (ref.minimum < signal.minimum and ref.maximum > signal.maximum):
        raise BindingMapError(
            path, f"{ref.qualified_name} carries {ref.minimum!r}..{ref.maximum!r}: no room beyond the declared range "
            f"{signal.minimum!r}..{signal.maximum!r}, so a reading at a limit would look like a failed transmitter "
            "to the runtime; widen the DBC signal (fieldloop dbc generates 7 % headroom)")


def _heartbeat(db: Database, name: str | None) -> str | None:
    plant_heartbeats = [m.name for m in db.messages
                        if m.name.startswith(HEARTBEAT_PREFIX) and RUNTIME_NODE not in m.senders]
    if name is None:
        if plant_heartbeats:
            raise BindingMapError("$.heartbeat", f"the DBC declares {plant_heartbeats}: the runtime expects "
                                  "them, so the plant must send one; bind it")
        return None
    if name not in plant_heartbeats:
        raise BindingMapError("$.heartbeat", f"{name!r} is not a heartbeat message of a plant node in the DBC "
                              f"(a message '{HEARTBEAT_PREFIX}...' the {RUNTIME_NODE} does not send); "
                              f"there are {plant_heartbeats}")
    return name


def _sync(db: Database, name: str | None) -> str | None:
    if name is None:
        return None
    if name != SYNC_MESSAGE:
        raise BindingMapError("$.sync", f"the runtime sends SYNC as {SYNC_MESSAGE!r}, got {name!r}")
    if RUNTIME_NODE not in db.get_message_by_name(name).senders:  # present: checked with the runtime's
        raise BindingMapError("$.sync", f"{name} must be sent by the {RUNTIME_NODE} node")
    return name


def _check_shape(mapping: Any) -> None:
    """JSON types and keys only (no DBC): names are checked against the DBC later."""
    if not isinstance(mapping, dict):
        raise BindingMapError("$", f"must be an object, got {type(mapping).__name__}")
    for key in _REQUIRED:
        if key not in mapping:
            raise BindingMapError(f"$.{key}", "missing field")
    for key in mapping:
        if key not in _REQUIRED + _OPTIONAL:
            raise BindingMapError(f"$.{str(key)[:40]}", "unknown field")
    for key in ("sensors", "actuators", "feedback"):
        if key not in mapping:
            continue
        table = mapping[key]
        if not isinstance(table, dict):
            raise BindingMapError(f"$.{key}", f"must be an object (plant signal -> 'Message.Signal'), got {type(table).__name__}")
        for name, value in table.items():
            path = f"$.{key}.{str(name)[:40]}"
            if value is None and key == "feedback":
                continue
            _check_qualified(value, path)
    for key in ("heartbeat", "sync"):
        value = mapping.get(key)
        if value is not None and (not isinstance(value, str) or len(value) > MAX_QUALIFIED_NAME_LENGTH):
            raise BindingMapError(f"$.{key}", f"must be a message name or null, got {type(value).__name__}")


def _check_qualified(value: Any, path: str) -> None:
    if not isinstance(value, str) or len(value) > MAX_QUALIFIED_NAME_LENGTH:
        raise BindingMapError(path, f"must be 'Message.Signal' (at most {MAX_QUALIFIED_NAME_LENGTH} characters)")


def _check_names(mapping: dict[str, Any], desc: PlantDescription) -> None:
    """Every plant output in ``sensors`` and input in ``actuators``, no other names (feedback:
    inputs only)."""
    for key, signals, what in (("sensors", desc.outputs, "output"), ("actuators", desc.inputs, "input"),
                               ("feedback", desc.inputs, "input")):
        table = mapping.get(key, {})
        names = [s.name for s in signals]
        for name in table:
            if name not in names:
                raise BindingMapError(f"$.{key}.{str(name)[:40]}", f"not a plant {what} (plant {what}s: {names})")
        if key == "feedback":
            continue
        for name in names:
            if name not in table:
                raise BindingMapError(f"$.{key}.{name}", f"missing: plant {what} {name} must be bound")
