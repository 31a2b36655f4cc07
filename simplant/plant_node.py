"""A simulated plant as a CAN node: actuator frames in, sensor, feedback and heartbeat frames out.

:class:`PlantBusNode` is the bus side every simulated plant shares; a subclass supplies the
model (its state, :meth:`~PlantBusNode._integrate_to` with the inputs held, and
:meth:`~PlantBusNode.outputs`). What the node does on the bus, per exchange:

- **Actuators in.** Every good frame (E2E checked; a bad one is counted and the last good
  command held, as a drive holds its last command) sets ``command``; an actuator under an
  ``actuator_stuck``/``output_frozen`` fault ignores it (or moves to the fault's position).
  With ``watchdog_s`` set, actuators whose frames stop for longer than that (plant time) go to
  their safe values, as a drive or valve positioner does on loss of communication, and follow
  commands again when good frames return. An exchange reads the frames, and judges the
  silence, at the plant time it starts from (the previous exchange's). By default the drives
  take ``command`` at once (``u = command``); a plant whose drives have dynamics overrides
  :meth:`~PlantBusNode._apply_commands`. Remote and error frames are no commands.
- **Sensors out**, one frame per sensor message: each transmitter saturates at its range
  (:func:`transmitter_reading`), a failed one reads the bottom of its DBC signal's range
  (NAMUR NE 43: below range), a frozen one repeats its last reading; the fault schedule can
  silence the sensor frames and the feedback (``frame_loss``), make a hung gateway repeat
  them (``frame_frozen``) or flip a payload bit (``corrupt``). Then the feedback frames (the
  positions ``u`` actually applied) and the heartbeat, when the wiring has one.

Two ways to meet the runtime: free-running (:meth:`run_wall`: :meth:`advance_to` on the
plant's own clock, typically half a period before each runtime deadline, sending sensors at
every exchange) or SYNC (CANopen style: :meth:`serve_sync` waits for the runtime's SYNC frame,
integrates one runtime period and answers with its sensor frames, so plant time advances with
the runtime's cycles even across processes).
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can
import numpy as np
from cantools.database.can import Database
from numpy.typing import ArrayLike

from protocol.e2e import E2EStatus
from simplant.faults import FaultSchedule
from simplant.history import History
from simplant.node_wiring import NodeWiring, message_plan

NODE_OPERATIONAL = 5  # CANopen NMT state in the heartbeat


class WallTime(Protocol):
    """The clock :meth:`PlantBusNode.run_wall` runs on (the runtime's wall clock has this)."""

    def now(self) -> float:
        """Loop time now, s."""

    def wall_remaining(self, t: float) -> float:
        """Wall seconds until loop time ``t`` (negative when past)."""


@dataclass(frozen=True)
class PlantCounters:
    frames_tx: int
    frames_rx: int
    integrity_errors: int
    sensor_saturations: int
    frames_corrupted: int = 0  # by fault injection


class PlantBusNode(ABC):
    """One simulated plant on one bus. Subclasses own the model and call ``__init__`` with the
    wiring and the initial inputs ``u0`` (model units, model order)."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        wiring: NodeWiring,
        u0: ArrayLike,
        faults: FaultSchedule | None = None,
        watchdog_s: float | None = None,
        safe_u: dict[str, float] | None = None,
    ):
        """``safe_u``: actuator name -> value on watchdog trip (absent: hold last)."""
        self.bus = bus
        # A bus that puts a cycle's frames on the wire together (Zenoh) is told where each
        # exchange's frames end; simplant knows only the bus, so it asks the bus by name.
        self._end_of_cycle = getattr(bus, "end_of_cycle", None)
        # A bus that takes a frame as (ID, bytes) is given it so: no can.Message per frame.
        self._send_frame: Callable[[int, bytes], None] = getattr(bus, "send_bytes", None) or self._send_message
        self.wiring = wiring
        self.t = 0.0
        self.u = np.array(u0, dtype=float)  # applied inputs
        self.command = self.u.copy()  # what each drive is told: last good command, or a fault's or the watchdog's
        self.faults = faults or FaultSchedule()
        self._plan = message_plan(db, wiring)
        hb = self._plan.heartbeat  # the same frame every exchange: encoded once
        self._heartbeat = None if hb is None else (hb.frame_id, hb.encode({hb.signal_names[0]: NODE_OPERATIONAL}))
        self._actuator_names = tuple(w.name for w in wiring.actuators)
        # Per sensor: its model output and bus units per model unit.
        self._scaling = tuple((w.output, w.scale) for w in wiring.sensors)
        # What each exchange encodes, looked up once: (frame ID, positional encoder, value order[, ranges]).
        self._sensor_frames = tuple((m.codec.frame_id, m.codec.compiled.encode, m.order) for m in self._plan.sensors)
        self._feedback_frames = tuple((m.codec.frame_id, m.codec.compiled.encode, tuple(zip(m.order, m.ranges)))
                                      for m in self._plan.feedback)
        self._watchdog_s = watchdog_s
        self._safe_u = dict(safe_u or {})
        unknown = set(self._safe_u) - set(self._actuator_names)
        if unknown:
            raise ValueError(f"safe_u: unknown actuator signals {sorted(unknown)}")
        self._last_command_t = 0.0
        self.watchdog_tripped = False
        self.watchdog_trips = 0
        self._pending_syncs = 0
        self._fault_rng = np.random.default_rng(self.faults.seed)
        self._last_frames: dict[int, bytes] = {}  # last fresh sensor frame per frame ID, for frame_frozen
        self._frozen: dict[str, float] = {}
        self._last_readings: list[float] = []  # per sensor, wiring order, as last sent
        self._counter = 0
        self._tx = self._rx = self._bad = self._saturated = self._corrupted = 0
        # Truth, for reports: plant time, the model outputs (before sensor quantization) and
        # the inputs actually applied, at every sensor exchange.
        self.history = History()

    # --- the model, from the subclass ----------------------------------------------------

    @abstractmethod
    def outputs(self) -> np.ndarray:
        """True model outputs now, in model order and units."""

    @abstractmethod
    def _integrate_to(self, t: float) -> None:
        """Advance the model from ``self.t`` to plant time ``t`` with ``u`` held (``self.t``
        may move along; it is ``max(self.t, t)`` afterwards)."""

    def _disturbance_readings(self) -> tuple[float, ...]:
        """Measured disturbances now, in the order of ``wiring.disturbances``, bus units."""
        return ()

    def _apply_commands(self) -> None:
        """At an exchange, after the commands are read: ideal drives take them at once."""
        self.u[:] = self.command

    def _record_truth(self, y: np.ndarray) -> None:
        self.history.append(self.t, y, self.u)

    @property
    def history_t(self) -> np.ndarray:
        """Plant time of every exchange kept, s (the newest ``History.max_rows``)."""
        return self.history.t

    @property
    def history_y(self) -> np.ndarray:
        """True model outputs at those exchanges, rows x outputs."""
        return self.history.y

    @property
    def history_u(self) -> np.ndarray:
        """Inputs applied at those exchanges, rows x inputs."""
        return self.history.u

    # --- running -------------------------------------------------------------------------

    def advance_to(self, t: float, send: bool = True) -> None:
        """Apply the latest actuator frames, integrate to plant time ``t``, send sensors."""
        self._poll_actuators()
        self._watchdog()
        self._apply_commands()
        self._integrate_to(t)
        self.t = max(self.t, t)
        if send:
            self._send_sensors()

    def start_at(self, t: float) -> None:
        """Begin at plant time ``t`` (a node joining a running bench), watchdog fresh."""
        self.t = t
        self._last_command_t = t

    def serve_sync(self, period_s: float, timeout_s: float) -> bool:
        """SYNC mode: wait up to ``timeout_s`` (wall) for a SYNC frame; on one, integrate one
        ``period_s`` of plant time and answer with the sensor frames. False on timeout."""
        if self._plan.sync_id is None:
            raise ValueError("this plant's bus has no SYNC message")
        deadline = time.monotonic() + timeout_s
        while not self._pending_syncs:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            msg = self.bus.recv(timeout=remaining)
            if msg is not None:
                self._take(msg)
        self._pending_syncs -= 1
        self.advance_to(self.t + period_s)
        return True

    def run_wall(self, clock: WallTime, period_s: float, offset_s: float, until_s: float,
                 stop: threading.Event, catch_up: bool = False) -> None:
        """Free-running on ``clock`` (loop time, s): exchange at ``k * period_s - offset_s``
        from the first such time after ``self.t`` up to ``until_s``, until ``stop`` is set
        (a wait on it, so a shutdown never hangs).

        ``offset_s``: how long before the runtime's deadlines ``k * period_s`` the node
        samples (half a period: a fresh sensor frame waits for every cycle although the two
        loops run free). ``catch_up``: after a pause or starvation of more than a whole
        period, integrate the gap in one step and answer once (a process that was away; the
        plant itself was not), instead of serving every missed exchange at once."""
        k = math.floor(self.t / period_s + offset_s / period_s) + 1
        while k * period_s - offset_s <= until_s:
            t = k * period_s - offset_s
            if stop.wait(max(clock.wall_remaining(t), 0.0)):
                return
            if catch_up:
                behind = math.floor((clock.now() - t) / period_s)
                if behind > 0:
                    k += behind
                    t = k * period_s - offset_s
            self.advance_to(t)
            k += 1

    def counters(self) -> PlantCounters:
        return PlantCounters(self._tx, self._rx, self._bad, self._saturated, self._corrupted)

    # --- actuators in --------------------------------------------------------------------

    def _watchdog(self) -> None:
        if self._watchdog_s is None:
            return
        silent = self.t - self._last_command_t > self._watchdog_s
        if silent and not self.watchdog_tripped:
            self.watchdog_trips += 1
        self.watchdog_tripped = silent
        if silent:
            for j, name in enumerate(self._actuator_names):
                if name in self._safe_u:
                    self.command[j] = self._safe_u[name]

    def _poll_actuators(self) -> None:
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self._take(msg)

    def _take(self, msg: can.Message) -> None:
        self._rx += 1
        if msg.is_remote_frame or msg.is_error_frame:
            return  # a request or a bus error, no command
        if msg.arbitration_id == self._plan.sync_id:
            self._pending_syncs += 1
            return
        entry = self._plan.actuators.get(msg.arbitration_id)
        if entry is None:
            return
        data = bytes(msg.data)
        if entry.receiver.checker.check(data) is not E2EStatus.OK:  # wrong length is BAD_LENGTH
            self._bad += 1
            return
        values = entry.receiver.codec.compiled.decode(data)
        self._last_command_t = self.t
        quiet = self.faults.quiet(self.t)
        for position, j in entry.positions:
            name = self._actuator_names[j]
            if quiet or not self.faults.actuator_held(name, self.t):
                self.command[j] = values[position]
            else:
                stuck = self.faults.stuck_position(name, self.t)
                if stuck is not None:
                    self.command[j] = stuck

    # --- sensors out ---------------------------------------------------------------------

    def _send_sensors(self) -> None:
        y = self.outputs()
        faults, t = self.faults, self.t
        quiet = faults.quiet(t)
        # Sensor readings, then disturbances: SensorMessage.order.
        pool = (self._sensor_readings(y.tolist(), quiet)
                + self._saturated_readings(self._disturbance_readings(), self._plan.disturbance_ranges))
        sent = 0
        if quiet or not faults.frame_lost(t):  # lost: the sensor node is silent, heartbeat aside
            sent = self._send_measurements(pool, quiet)
        if self._heartbeat is not None:
            self._send_frame(*self._heartbeat)
            sent += 1
        self._tx += sent
        self._counter = (self._counter + 1) & 0xF
        if self._end_of_cycle is not None:
            self._end_of_cycle()
        # Once the frames are out, off the bus's path (a send that raises ends the exchange unrecorded).
        self._record_truth(y)

    def _send_measurements(self, pool: list[float], quiet: bool) -> int:
        """The sensor frames of ``pool`` (readings in SensorMessage.order), their faults applied
        unless ``quiet``, then the feedback frames; returns how many frames that was."""
        counter, send, last_frames = self._counter, self._send_frame, self._last_frames
        if quiet:
            for frame_id, encode, order in self._sensor_frames:
                frame = last_frames[frame_id] = encode([pool[k] for k in order], counter)
                send(frame_id, frame)
        else:
            frozen, rate = self.faults.frame_frozen(self.t), self.faults.corruption_rate(self.t)
            for frame_id, encode, order in self._sensor_frames:
                self._send_faulty(frame_id, encode([pool[k] for k in order], counter), frozen, rate)
        u = self.u.tolist()  # where each drive is, reported within its feedback signal's range
        for frame_id, encode, positions in self._feedback_frames:
            send(frame_id, encode([u[j] if lo <= u[j] <= hi else min(max(u[j], lo), hi) for j, (lo, hi) in positions],
                                  counter))
        return len(self._sensor_frames) + len(self._feedback_frames)

    def _sensor_readings(self, y: list[float], quiet: bool) -> list[float]:
        """What each transmitter reads now (wiring order, bus units) from the model outputs
        ``y``, faults applied (``quiet``: none is active now)."""
        readings = self._saturated_readings([y[output] * scale for output, scale in self._scaling],
                                            self._plan.sensor_ranges)
        if not quiet:
            faults, t = self.faults, self.t
            for i, (wire, dead) in enumerate(zip(self.wiring.sensors, self._plan.sensor_failed)):
                if faults.sensor_failed(wire.name, t):
                    readings[i] = dead  # NAMUR NE 43: a dead transmitter reads below range
                elif faults.sensor_frozen(wire.name, t):
                    last = self._last_readings[i] if self._last_readings else readings[i]
                    readings[i] = self._frozen.setdefault(wire.name, last)
                else:
                    self._frozen.pop(wire.name, None)
        elif self._frozen:
            self._frozen.clear()  # every freeze is over
        self._last_readings = readings
        return readings

    def _saturated_readings(self, values, spans: tuple[tuple[float, float], ...]) -> list[float]:
        """``values`` as transmitters with these ranges read them (:func:`transmitter_reading`),
        the saturated ones counted."""
        readings = []
        for value, (lo, hi) in zip(values, spans):
            value = float(value)
            if not lo <= value <= hi:  # transmitter_reading's own test (NaN fails it too): only then the call
                value, _ = transmitter_reading(value, lo, hi)
                self._saturated += 1
            readings.append(value)
        return readings

    def _send_faulty(self, frame_id: int, frame: bytes, frozen: bool, corruption_rate: float) -> None:
        """One sensor frame, as encoded now, while some fault is active: ``frozen``: a hung
        gateway now; ``corruption_rate``: the probability that a payload bit flips now."""
        last = self._last_frames.get(frame_id)
        if frozen and last is not None:
            self._send_frame(frame_id, last)  # a hung gateway repeats the last frame byte for byte
            return
        self._last_frames[frame_id] = frame
        if corruption_rate > 0 and self._fault_rng.random() < corruption_rate:
            frame = _flip_bit(frame, int(self._fault_rng.integers(8, 8 * len(frame))))
            self._corrupted += 1
        self._send_frame(frame_id, frame)

    def _send_message(self, frame_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))


class FixedStepNode(PlantBusNode):
    """A plant integrated at a fixed step of at most ``step_s`` (the last step of an interval
    is shorter), so a run is deterministic and its cost per simulated second known."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        wiring: NodeWiring,
        u0: ArrayLike,
        step_s: float,
        faults: FaultSchedule | None = None,
        watchdog_s: float | None = None,
        safe_u: dict[str, float] | None = None,
    ):
        if not step_s > 0:
            raise ValueError(f"integration step must be > 0 s, got {step_s}")
        self.step_s = step_s
        super().__init__(bus, db, wiring, u0, faults, watchdog_s, safe_u)

    @abstractmethod
    def _step(self, h: float) -> None:
        """Advance the model state by ``h`` seconds from plant time ``self.t``, ``u`` held."""

    def _integrate_to(self, t: float) -> None:
        while self.t < t - 1e-12:
            h = min(self.step_s, t - self.t)
            self._step(h)
            self.t += h


def transmitter_reading(value: float, lo: float, hi: float) -> tuple[float, bool]:
    """What a transmitter with range [lo, hi] reads, and whether it saturated: it clamps at its
    range ends, and a non-finite value reads as the low end (a failed sensing element)."""
    if value < lo or value > hi or value != value:
        return (lo if not value > lo else hi), True
    return value, False


def _flip_bit(frame: bytes, bit: int) -> bytes:
    data = bytearray(frame)
    data[bit // 8] ^= 1 << (bit % 8)
    return bytes(data)
