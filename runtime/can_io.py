"""The runtime's CAN adapter: bound DBC signals <-> the controller's input and output vectors.

The only runtime module that touches a python-can bus. Each cycle :meth:`CanIO.read` drains
the receive queue without blocking, checks every protected frame (E2E profile-1 style),
keeps the latest good value of each bound signal, and closes the cycle on each receiver so
silence becomes TIMEOUT after ``timeout_cycles`` cycles. :meth:`CanIO.write` sends the
actuator frame(s), the RuntimeStatus frame and the runtime heartbeat.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np

from protocol.codec import MessageCodec, Receiver
from protocol.coefficients import Binding, CoefficientSet
from protocol.database import resolve_signal
from protocol.e2e import E2EStatus
from protocol.errors import ConfigurationError

STATUS_MESSAGE = "RuntimeStatus"
HEARTBEAT_MESSAGE = "Heartbeat_Runtime"
NODE_OPERATIONAL = 5
_MAX_STATUS_LOOPS = 3
_MODE_KEYS = tuple(f"Loop{i + 1}Mode" for i in range(_MAX_STATUS_LOOPS))
_FAULT_KEYS = tuple(f"Loop{i + 1}Faults" for i in range(_MAX_STATUS_LOOPS))


@dataclass(frozen=True)
class IoCounters:
    """Cumulative frame counts of one adapter."""

    frames_tx: int
    frames_rx: int
    integrity_errors: int  # received frames that were not OK (CRC, counter, length)
    timeouts: int  # receiver cycles that ended in TIMEOUT


class _InputMessage:
    __slots__ = ("receiver", "slots", "values", "fresh", "errors", "timed_out")

    def __init__(self, receiver: Receiver, slots: list[tuple[str, int]]):
        self.receiver = receiver
        self.slots = slots  # (signal name, controller input index)
        self.values: dict[str, float] | None = None  # latest good decode
        self.fresh = False
        self.errors = 0  # non-OK frames this cycle
        self.timed_out = True  # no good frame yet


class CanIO:
    """Runtime side of one CAN bus for one coefficient set."""

    def __init__(
        self,
        bus: can.BusABC,
        db,
        coeffs: CoefficientSet,
        timeout_cycles: int = 3,
        max_delta_counter: int = 1,
        max_frames_per_cycle: int = 64,
    ):
        """``timeout_cycles``: cycles without a good frame before an input is invalid.
        ``max_delta_counter``: alive-counter jumps accepted as OK (1: any lost frame makes
        the next one WRONG_SEQUENCE, so one corrupted frame costs two).
        ``max_frames_per_cycle``: bound on the frames one read drains (bounded work per cycle
        even when a babbling node floods the bus); the rest wait for the next cycle."""
        if max_frames_per_cycle < 1:
            raise ConfigurationError("max_frames_per_cycle", "must be >= 1")
        self._max_frames = max_frames_per_cycle
        self._bus = bus
        self._inputs: dict[int, _InputMessage] = {}
        for index, binding in enumerate(coeffs.inputs):
            codec = MessageCodec(db, binding.message)
            if codec.data_id is None:
                raise ConfigurationError(
                    f"bindings.inputs[{index}]", f"{binding.signal}: message is not E2E protected"
                )
            entry = self._inputs.get(codec.frame_id)
            if entry is None:
                receiver = Receiver(codec, max_delta_counter=max_delta_counter, timeout_cycles=timeout_cycles)
                entry = _InputMessage(receiver, [])
                self._inputs[codec.frame_id] = entry
            entry.slots.append((binding.signal_name, index))
        self._outputs = _output_messages(db, coeffs.outputs)
        refs = [resolve_signal(db, b.signal) for b in coeffs.outputs]
        self._grid = (np.array([r.scale for r in refs]), np.array([r.offset for r in refs]))
        self._status = MessageCodec(db, STATUS_MESSAGE)
        self._heartbeat = MessageCodec(db, HEARTBEAT_MESSAGE)
        self._tx_counter = 0
        self._frames_tx = 0
        self._frames_rx = 0
        self._integrity = 0
        self._timeouts = 0
        self._input_valid = np.zeros(len(coeffs.inputs), dtype=bool)
        self._input_integrity = np.zeros(len(coeffs.inputs), dtype=bool)
        self._input_timeout = np.zeros(len(coeffs.inputs), dtype=bool)
        self._send_values: list[dict[str, float]] = [dict() for _ in self._outputs]
        # Loops beyond the status frame's three are not reported there (the log has them).
        self._status_values: dict[str, float] = {"CycleCounter": 0}
        for loop in range(_MAX_STATUS_LOOPS):
            self._status_values[_MODE_KEYS[loop]] = 0  # OFF: no loop of this controller
            self._status_values[_FAULT_KEYS[loop]] = 0

    # --- read ----------------------------------------------------------------------------

    def read(self, y: np.ndarray) -> None:
        """Drain the bus into ``y`` (latest good value per input) and update the flags."""
        for entry in self._inputs.values():
            entry.fresh = False
            entry.errors = 0
        for _ in range(self._max_frames):
            msg = self._bus.recv(timeout=0.0)
            if msg is None:
                break
            self._frames_rx += 1
            entry = self._inputs.get(msg.arbitration_id)
            if entry is None or msg.is_remote_frame or msg.is_error_frame:
                continue
            reception = entry.receiver.receive(bytes(msg.data))  # wrong length is BAD_LENGTH
            if reception.status is E2EStatus.OK:
                entry.values = reception.values
                entry.fresh = True
            else:
                entry.errors += 1
        for entry in self._inputs.values():
            status = entry.receiver.end_cycle()
            entry.timed_out = entry.values is None or status is E2EStatus.TIMEOUT
            if status is E2EStatus.TIMEOUT:
                self._timeouts += 1
            self._integrity += entry.errors
            for signal, index in entry.slots:
                self._input_timeout[index] = entry.timed_out
                self._input_integrity[index] = entry.errors > 0
                self._input_valid[index] = not entry.timed_out
                if not entry.timed_out:
                    y[index] = entry.values[signal]

    @property
    def input_valid(self) -> np.ndarray:
        """Per input: a good value no older than the timeout exists."""
        return self._input_valid

    @property
    def input_integrity_error(self) -> np.ndarray:
        """Per input: a frame of its message failed its check this cycle."""
        return self._input_integrity

    @property
    def input_timeout(self) -> np.ndarray:
        return self._input_timeout

    # --- write ---------------------------------------------------------------------------

    def write(self, u: np.ndarray, modes, faults, cycle: int) -> None:
        """Send actuator frames for ``u``, the status frame and the heartbeat."""
        counter = self._tx_counter
        for (codec, slots), values in zip(self._outputs, self._send_values):
            for signal, index in slots:
                values[signal] = float(u[index])
            self._send(codec.frame_id, codec.encode(values, counter))
        status = self._status_values
        status["CycleCounter"] = cycle & 0xFFFF
        for loop in range(min(len(modes), _MAX_STATUS_LOOPS)):
            status[_MODE_KEYS[loop]] = int(modes[loop])
            status[_FAULT_KEYS[loop]] = int(faults[loop])
        self._send(self._status.frame_id, self._status.encode(status, counter))
        self._send(self._heartbeat.frame_id, self._heartbeat.encode({"NodeState": NODE_OPERATIONAL}))
        self._tx_counter = (counter + 1) & 0xF

    def _send(self, frame_id: int, data: bytes) -> None:
        self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        self._frames_tx += 1

    @property
    def output_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) per output: the values the actuator frames can carry."""
        return self._grid

    def counters(self) -> IoCounters:
        return IoCounters(self._frames_tx, self._frames_rx, self._integrity, self._timeouts)


def _output_messages(db, outputs: tuple[Binding, ...]) -> list[tuple[MessageCodec, list[tuple[str, int]]]]:
    grouped: dict[str, list[tuple[str, int]]] = {}
    for index, binding in enumerate(outputs):
        grouped.setdefault(binding.message, []).append((binding.signal_name, index))
    result = []
    for message, slots in grouped.items():
        codec = MessageCodec(db, message)
        missing = set(codec.signal_names) - {s for s, _ in slots}
        if missing:
            # A frame always carries every signal; guessing a value for an unbound actuator
            # would command it, so an incomplete binding is a configuration error.
            raise ConfigurationError(
                "bindings.outputs", f"message {message!r} has unbound signals {sorted(missing)}"
            )
        result.append((codec, slots))
    return result
