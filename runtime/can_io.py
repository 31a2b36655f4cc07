"""The runtime's CAN adapter: DBC signals <-> the runtime's input, feedback and output vectors.

The only runtime module that touches a python-can bus. Each cycle :meth:`CanIO.read` drains
the receive queue without blocking, checks every protected frame (E2E, :mod:`protocol.e2e`:
CRC, alive counter and the freshness rules of a periodic stream), keeps the latest good value
of each input and feedback signal, collects operator command frames, and closes the cycle on
each receiver so silence becomes TIMEOUT after ``timeout_cycles`` cycles. :meth:`CanIO.write`
sends the actuator frame(s), the RuntimeStatus frame, the runtime heartbeat and one CommandAck
per command answered.

Commands. With a command key (:class:`protocol.secoc.SecOcKey`) a RuntimeCommand frame is
applied only when the RuntimeCommandAuth frame that follows it, in the same or the next read,
carries its MAC and a fresh freshness value; forged and replayed commands are dropped without
an answer and counted (:class:`IoCounters`). Without a key commands are taken on their E2E
check alone, as anyone on the bus can make them: the adapter says so in one warning.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can
import numpy as np

from protocol.codec import MessageCodec, Receiver
from protocol.e2e import E2EStatus, crc_ok
from protocol.errors import ConfigurationError, ProtocolError
from runtime.commands import COMMAND_AUTH_MESSAGE, Command, CommandError, Result, from_can
from runtime.io_map import ACK_MESSAGE, COMMAND_MESSAGE, RuntimeIo

if TYPE_CHECKING:
    from protocol.secoc import SecOcKey, SecOcVerifier

_log = logging.getLogger(__name__)

STATUS_MESSAGE = "RuntimeStatus"
SYNC_MESSAGE = "Sync"
RUNTIME_SENDER = "Runtime"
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
    integrity_errors: int  # received frames that were not OK (CRC, counter, length, stale)
    timeouts: int  # receiver cycles that ended in TIMEOUT
    commands_forged: int = 0  # CAN commands refused for a wrong or missing MAC (with a key)
    commands_replayed: int = 0  # CAN commands refused for a genuine MAC on a used freshness value


class _InputMessage:
    __slots__ = ("receiver", "slots", "values", "held", "fresh", "errors", "timed_out")

    def __init__(self, receiver: Receiver, slots: list[tuple[str, int]]):
        self.receiver = receiver
        self.slots = slots  # (signal name, controller input index)
        self.values: dict[str, float] | None = None  # latest good decode
        self.held: dict[str, float] | None = None  # values at the start of this cycle's read
        self.fresh = False
        self.errors = 0  # non-OK frames this cycle
        self.timed_out = True  # no good frame yet


class CanIO:
    """Runtime side of one CAN bus, for the signals of a :class:`RuntimeIo`."""

    def __init__(
        self,
        bus: can.BusABC,
        db,
        io: RuntimeIo,
        timeout_cycles: int = 3,
        max_delta_counter: int = 1,
        max_frames_per_cycle: int = 64,
        command_key: SecOcKey | str | os.PathLike[str] | None = None,
    ):
        """``timeout_cycles``: cycles without a good frame before an input is invalid.
        ``max_delta_counter``: alive-counter jumps accepted as OK (1: any lost frame makes
        the next one WRONG_SEQUENCE, so one corrupted frame costs two).
        ``max_frames_per_cycle``: bound on the frames one read drains (bounded work per cycle
        even when a babbling node floods the bus); the rest wait for the next cycle.
        ``command_key``: the key (or its file, :meth:`protocol.secoc.SecOcKey.load`) that CAN
        commands must be authenticated with; None: unauthenticated commands (a warning)."""
        if max_frames_per_cycle < 1:
            raise ConfigurationError("max_frames_per_cycle", "must be >= 1")
        self._max_frames = max_frames_per_cycle
        self._bus = bus
        self.io = io
        self._inputs: dict[int, _InputMessage] = {}
        # Inputs first (indices 0..p-1), then feedback (p..p+m'-1) in one receive table.
        p = len(io.inputs)
        watched = list(io.inputs) + [f for f in io.feedback if f is not None]
        for index, signal in enumerate(watched):
            message, name = signal.split(".", 1)
            codec = MessageCodec(db, message)
            if codec.data_id is None:
                raise ConfigurationError(f"inputs[{index}]", f"{signal}: message is not E2E protected")
            entry = self._inputs.get(codec.frame_id)
            if entry is None:
                # Sensors and feedback come once per cycle: the EARLY rule applies (protocol.e2e).
                receiver = Receiver(codec, max_delta_counter=max_delta_counter, timeout_cycles=timeout_cycles,
                                    periodic=True)
                entry = _InputMessage(receiver, [])
                self._inputs[codec.frame_id] = entry
            entry.slots.append((name, index))
        n_watched = len(watched)
        self._fb_index: list[int | None] = []  # per output: its row in the receive table
        for f in io.feedback:
            self._fb_index.append(None if f is None else p + sum(x is not None for x in self._fb_index))
        self._outputs = _output_messages(db, io.outputs)
        self._status = MessageCodec(db, STATUS_MESSAGE)
        self._heartbeat = MessageCodec(db, HEARTBEAT_MESSAGE)
        self._command = Receiver(MessageCodec(db, COMMAND_MESSAGE), max_delta_counter=14,
                                 timeout_cycles=2**31 - 1)  # sporadic by nature: no timeout
        self._ack = MessageCodec(db, ACK_MESSAGE)
        self._command_id = self._command.codec.frame_id
        self._verifier, self._auth_id = _command_verifier(db, self._command.codec, command_key)
        self._pending: bytes | None = None  # a command frame waiting for its authentication
        self._pending_cycle = 0
        self._forged = 0
        self._replayed = 0
        self._sync_id = db.get_message_by_name(SYNC_MESSAGE).frame_id
        # Heartbeats of the other nodes (CANopen 0x700 + node): presence, per cycle seen.
        self._heartbeats = {m.frame_id: m.senders[0] for m in db.messages
                            if m.name.startswith("Heartbeat_") and RUNTIME_SENDER not in m.senders}
        self._heartbeat_seen: dict[int, int] = {}
        self._cycle = 0
        self._tx_counter = 0
        self._ack_counter = 0
        self._frames_tx = 0
        self._frames_rx = 0
        self._integrity = 0
        self._timeouts = 0
        self._values = np.zeros(n_watched)
        self._valid = np.zeros(n_watched, dtype=bool)
        self._integrity_now = np.zeros(n_watched, dtype=bool)
        self._timeout_now = np.zeros(n_watched, dtype=bool)
        self._send_values: list[dict[str, float]] = [dict() for _ in self._outputs]
        self.commands: list[tuple[int, Command | CommandError]] = []  # (seq, command) this cycle
        # Loops beyond the status frame's three are not reported there (the log has them).
        self._status_values: dict[str, float] = {"CycleCounter": 0}
        for loop in range(_MAX_STATUS_LOOPS):
            self._status_values[_MODE_KEYS[loop]] = 0  # OFF: no such loop
            self._status_values[_FAULT_KEYS[loop]] = 0

    # --- read ----------------------------------------------------------------------------

    def read(self, y: np.ndarray, fb: np.ndarray, wait_s: float = 0.0) -> None:
        """Drain the bus: latest good value per input into ``y``, per feedback into ``fb``,
        update the flags, and collect this cycle's operator commands in :attr:`commands`.

        ``wait_s`` > 0 (SYNC mode): after draining, wait up to that long (wall) for every
        input message to have arrived fresh this cycle (the plant's answer to the SYNC)."""
        for entry in self._inputs.values():
            entry.held = entry.values
            entry.fresh = False
            entry.errors = 0
        if self.commands:
            self.commands.clear()
        budget = self._max_frames
        while budget:
            msg = self._bus.recv(timeout=0.0)
            if msg is None:
                break
            self._take(msg)
            budget -= 1
        if wait_s > 0:
            deadline = time.monotonic() + wait_s
            while budget and not all(e.fresh for e in self._inputs.values()):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                msg = self._bus.recv(timeout=remaining)
                if msg is not None:
                    self._take(msg)
                    budget -= 1
        values = self._values
        for entry in self._inputs.values():
            status = entry.receiver.end_cycle()
            entry.timed_out = entry.values is None or status is E2EStatus.TIMEOUT
            if status is E2EStatus.TIMEOUT:
                self._timeouts += 1
            self._integrity += entry.errors
            for signal, index in entry.slots:
                self._timeout_now[index] = entry.timed_out
                self._integrity_now[index] = entry.errors > 0
                self._valid[index] = not entry.timed_out
                if not entry.timed_out:
                    values[index] = entry.values[signal]
        if self._pending is not None and self._pending_cycle < self._cycle:
            self._forged += 1  # its authentication did not come within a cycle: never applied
            self._pending = None
        self._cycle += 1
        p = len(y)
        y[:] = values[:p]
        for j, k in enumerate(self._fb_index):
            if k is not None:
                fb[j] = values[k]

    def _take(self, msg: can.Message) -> None:
        self._frames_rx += 1
        if msg.is_remote_frame or msg.is_error_frame:
            return
        frame_id = msg.arbitration_id
        if frame_id == self._command_id:
            self._receive_command(bytes(msg.data))
            return
        if frame_id == self._auth_id:
            self._receive_command_auth(bytes(msg.data))
            return
        if frame_id in self._heartbeats:
            self._heartbeat_seen[frame_id] = self._cycle
            return
        entry = self._inputs.get(frame_id)
        if entry is None:
            return
        reception = entry.receiver.receive(bytes(msg.data))  # wrong length is BAD_LENGTH
        status = reception.status
        if status is E2EStatus.OK:
            entry.values = reception.values
            entry.fresh = True
        elif status is E2EStatus.STALE:
            # Two frames with one counter: one is old, so neither is this cycle's value.
            entry.values = entry.held
            entry.fresh = False
            entry.errors += 1
        elif status is not E2EStatus.EARLY:  # EARLY alone is a burst after a stall: no error
            entry.errors += 1

    def send_sync(self, cycle: int) -> None:
        """SYNC mode: the CANopen-style SYNC that asks the plant for this cycle's sensors."""
        self._send(self._sync_id, bytes([cycle & 0xFF]))

    def nodes_silent(self, max_cycles: int) -> list[str]:
        """Nodes whose heartbeat has not been seen for more than ``max_cycles`` cycles."""
        return [name for fid, name in self._heartbeats.items()
                if self._cycle - self._heartbeat_seen.get(fid, -10**9) > max_cycles]

    def _receive_command(self, data: bytes) -> None:
        if self._verifier is None:
            reception = self._command.receive(data)
            if reception.status is not E2EStatus.OK:
                self._integrity += 1  # a corrupted command is dropped, never guessed at
                return
            self._queue_command(reception.values)
            return
        # Authenticated: the CRC still screens corruption; the freshness value supersedes the
        # alive counter, so a replay is refused as one whatever its E2E counter.
        codec = self._command.codec
        if len(data) != codec.length or not crc_ok(data, codec.data_id):
            self._integrity += 1
            return
        if self._pending is not None:
            self._forged += 1  # the previous command's authentication never came
        # Decoded only once authenticated: a flood of forged frames costs a CRC each, no decode.
        self._pending, self._pending_cycle = data, self._cycle

    def _receive_command_auth(self, data: bytes) -> None:
        # Commands are sporadic, so this import (cached after the first) costs no cycle time.
        from protocol.secoc import SecOcStatus, parse_auth_frame

        fields = parse_auth_frame(data)
        pending, self._pending = self._pending, None
        if pending is None or fields is None or self._verifier is None:
            self._forged += 1  # nothing to authenticate, or not an authentication frame
            return
        status = self._verifier.verify(pending, fields[0], fields[1], time.time_ns() // 1_000_000)
        if status is SecOcStatus.OK:
            self._queue_command(self._command.codec.decode(pending))
        elif status is SecOcStatus.REPLAYED:
            self._replayed += 1
        else:
            self._forged += 1

    def _queue_command(self, values: dict[str, float]) -> None:
        seq = int(values["CommandSeq"])
        try:
            self.commands.append((seq, from_can(values)))
        except (CommandError, ValueError) as exc:
            self.commands.append((seq, CommandError("RuntimeCommand", str(exc))))

    @property
    def commands_authenticated(self) -> bool:
        """Whether CAN commands must carry a MAC (a command key is configured)."""
        return self._verifier is not None

    @property
    def input_valid(self) -> np.ndarray:
        """Per input: a good value no older than the timeout exists."""
        return self._valid[: len(self.io.inputs)]

    @property
    def input_integrity_error(self) -> np.ndarray:
        """Per input: a frame of its message failed its check this cycle."""
        return self._integrity_now[: len(self.io.inputs)]

    @property
    def input_timeout(self) -> np.ndarray:
        return self._timeout_now[: len(self.io.inputs)]

    def feedback_valid(self, out: np.ndarray) -> np.ndarray:
        """Per output: a good feedback value exists (False where the DBC has none)."""
        for j, k in enumerate(self._fb_index):
            out[j] = False if k is None else self._valid[k]
        return out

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

    def acknowledge(self, seq: int, result: Result) -> None:
        """Answer one CAN command with a CommandAck frame."""
        values = {"CommandSeq": seq & 0xFF, "Result": 1 if result.accepted else 2,
                  "Reason": int(result.refusal), "Cycle": result.cycle & 0xFFFF}
        try:
            data = self._ack.encode(values, self._ack_counter)
        except ProtocolError:
            return  # unreachable with the values above; never an exception in the loop
        self._send(self._ack.frame_id, data)
        self._ack_counter = (self._ack_counter + 1) & 0xF

    def _send(self, frame_id: int, data: bytes) -> None:
        self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        self._frames_tx += 1

    @property
    def output_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) per output: the values the actuator frames can carry."""
        return self.io.output_grid

    def counters(self) -> IoCounters:
        return IoCounters(self._frames_tx, self._frames_rx, self._integrity, self._timeouts,
                          self._forged, self._replayed)

    @property
    def integrity_count(self) -> int:
        """Cumulative non-OK frames (no allocation: for per-cycle telemetry)."""
        return self._integrity

    @property
    def timeout_count(self) -> int:
        return self._timeouts


def _command_verifier(db, command: MessageCodec,
                      key: SecOcKey | str | os.PathLike[str] | None) -> tuple[SecOcVerifier | None, int | None]:
    """The verifier of authenticated commands and the authentication frame's ID (None, None
    without a key: then one warning says commands are unauthenticated)."""
    if key is None:
        _log.warning("CAN commands are not authenticated: no command key is configured, so any node on "
                     "the bus can send RuntimeCommand frames (Runtime(can_command_key=...), docs/security.md)")
        return None, None
    # Imported here: cryptography costs start-up time, and only a runtime with a key needs it.
    from protocol.secoc import AUTH_FRAME_BYTES, SecOcKey, SecOcVerifier

    if not isinstance(key, SecOcKey):
        key = SecOcKey.load(key)
    try:
        auth = db.get_message_by_name(COMMAND_AUTH_MESSAGE)
    except KeyError:
        raise ConfigurationError("command_key", f"the DBC has no {COMMAND_AUTH_MESSAGE} message: commands "
                                 "cannot be authenticated on it") from None
    if auth.length != AUTH_FRAME_BYTES or command.data_id is None:
        raise ConfigurationError("command_key", f"{COMMAND_AUTH_MESSAGE} must be {AUTH_FRAME_BYTES} bytes and "
                                 f"{command.name} E2E protected")
    # Freshness values start at this adapter's start: nothing recorded before it can be replayed.
    verifier = SecOcVerifier(key, command.data_id, command.length, not_before=time.time_ns() // 1_000_000 - 1)
    _log.info("CAN commands authenticated with key %s", key.fingerprint)
    return verifier, auth.frame_id


def _output_messages(db, outputs: tuple[str, ...]) -> list[tuple[MessageCodec, list[tuple[str, int]]]]:
    grouped: dict[str, list[tuple[str, int]]] = {}
    for index, signal in enumerate(outputs):
        message, name = signal.split(".", 1)
        grouped.setdefault(message, []).append((name, index))
    return [(MessageCodec(db, message), slots) for message, slots in grouped.items()]
