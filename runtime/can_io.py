"""The runtime's CAN adapter: DBC signals <-> the runtime's input, feedback and output vectors.

The only runtime module that touches a python-can bus. Each cycle :meth:`CanIO.read` drains
the receive queue without blocking, checks every protected frame (E2E, :mod:`protocol.e2e`:
CRC, alive counter and the freshness rules of a periodic stream), keeps the latest good value
of each input and feedback signal, collects operator command frames, and closes the cycle on
each receiver so silence becomes TIMEOUT after ``timeout_cycles`` cycles. :meth:`CanIO.write`
sends the actuator frame(s), the RuntimeStatus frame, the runtime heartbeat and one CommandAck
per command answered. Frames are packed and unpacked by the compiled codecs
(:class:`protocol.compiled_codec.CompiledCodec`): values go between the vectors and the bytes
with no dict per frame.

Frame age. Bound to a clock (:meth:`CanIO.use_clock`, or :meth:`CanIO.judge_age` for a bus
that stamps on another clock), a frame whose receive timestamp (``msg.timestamp``, set by the
bus) is more than the detection timeout old when it is read is stale: checked (so the alive
counter follows the stream) but never used, and an input whose held value came from a frame
that old is invalid (a timeout). So after a stall of the runtime the backlog in the receive
queue is not taken for fresh measurements, however few cycles the runtime itself ran.

Commands. With a command key (:class:`protocol.secoc.SecOcKey`) a RuntimeCommand frame is
applied only when the RuntimeCommandAuth frame that follows it, in the same or the next read,
carries its MAC and a fresh freshness value; forged and replayed commands are dropped without
an answer and counted (:class:`IoCounters`). Without a key commands are taken on their E2E
check alone, as anyone on the bus can make them: the adapter says so in one warning.
"""

from __future__ import annotations

import logging
import math
import operator
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can
import numpy as np

from protocol.codec import MessageCodec, Receiver
from protocol.compiled_codec import CompiledCodec
from protocol.e2e import E2EChecker, E2EStatus, crc_ok
from protocol.errors import ConfigurationError, ProtocolError
from runtime.clock import Clock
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
# Per frame: a module constant is one lookup, an enum member two.
_OK, _STALE, _EARLY, _TIMEOUT = E2EStatus.OK, E2EStatus.STALE, E2EStatus.EARLY, E2EStatus.TIMEOUT


@dataclass(frozen=True)
class IoCounters:
    """Cumulative frame counts of one adapter."""

    frames_tx: int
    frames_rx: int
    integrity_errors: int  # received frames that were not OK (CRC, counter, length, stale)
    timeouts: int  # receiver cycles that ended in TIMEOUT
    commands_forged: int = 0  # CAN commands refused for a wrong or missing MAC (with a key)
    commands_replayed: int = 0  # CAN commands refused for a genuine MAC on a used freshness value
    frames_aged: int = 0  # input frames that checked OK but were older than the detection timeout: unused


class _InputMessage:
    """One received input message's state. Per-read fields are reset lazily, by the first frame
    of the message in a read (``seen``): a read touches only the messages that sent frames."""

    __slots__ = ("checker", "decode", "slots", "values", "held", "stamp", "held_stamp", "seen", "fresh_read",
                 "errors", "timed_out", "flags", "written")

    def __init__(self, checker: E2EChecker, codec: CompiledCodec):
        self.checker = checker
        self.decode = codec.decode
        self.slots: list[tuple[int, int]] = []  # (position in the decoded tuple, receive-table row)
        self.values: tuple[float, ...] | None = None  # latest good decode
        self.held: tuple[float, ...] | None = None  # values at the start of read ``seen``
        self.stamp = -math.inf  # receive time of the frame ``values`` came from
        self.held_stamp = -math.inf
        self.seen = -1  # the read that last took a frame of this message
        self.fresh_read = -1  # the read that last took a good, fresh frame
        self.errors = 0  # non-OK frames in read ``seen``
        self.timed_out = True  # no good frame yet
        self.flags = -1  # (timed out, integrity error) as last written to the flag vectors
        self.written: tuple[float, ...] | None = None  # the values last copied into the value list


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
            codec = CompiledCodec(db, message)
            if codec.data_id is None:
                raise ConfigurationError(f"inputs[{index}]", f"{signal}: message is not E2E protected")
            entry = self._inputs.get(codec.frame_id)
            if entry is None:
                # Sensors and feedback come once per cycle: the EARLY rule applies (protocol.e2e).
                checker = E2EChecker(codec.data_id, codec.length, max_delta_counter, timeout_cycles, periodic=True)
                entry = _InputMessage(checker, codec)
                self._inputs[codec.frame_id] = entry
            entry.slots.append((_position(codec, name, f"inputs[{index}]"), index))
        self._timeout_cycles = timeout_cycles
        self._now: Callable[[], float] | None = None  # the receive timestamps' clock (None: no age check)
        self._max_age = math.inf
        self._oldest = -math.inf  # this read's limit: a frame stamped before it is stale
        self._aged = 0
        n_watched = len(watched)
        self._fb_index: list[int | None] = []  # per output: its row in the receive table
        for f in io.feedback:
            self._fb_index.append(None if f is None else p + sum(x is not None for x in self._fb_index))
        self._outputs = _output_messages(db, io.outputs)
        # No can.Message per frame where the bus takes a frame as (ID, bytes): the in-process
        # and the Zenoh bus, and a capture tap over either.
        self._transmit: Callable[[int, bytes], None] = getattr(bus, "send_bytes", None) or self._send_message
        # A batching bus (runtime.bus.CycleBatchingBus) puts a cycle's frames on the wire when
        # the cycle's writing is done. Looked up, not isinstance-checked: a wrapper that forwards
        # attributes (a capture tap) passes it on, and from Python 3.12 a runtime protocol check
        # no longer sees forwarded attributes.
        self._end_of_cycle: Callable[[], None] | None = getattr(bus, "end_of_cycle", None)
        self._status = CompiledCodec(db, STATUS_MESSAGE)
        self._status_values: list[float] = [0] * len(self._status.signal_names)  # modes OFF: no such loop
        self._status_cycle = _position(self._status, "CycleCounter", STATUS_MESSAGE)
        self._status_modes = [_position(self._status, k, STATUS_MESSAGE) for k in _MODE_KEYS]
        self._status_faults = [_position(self._status, k, STATUS_MESSAGE) for k in _FAULT_KEYS]
        heartbeat = MessageCodec(db, HEARTBEAT_MESSAGE)
        self._heartbeat_id = heartbeat.frame_id
        self._heartbeat_frame = heartbeat.encode({"NodeState": NODE_OPERATIONAL})  # the same every cycle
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
        self._latest: list[float] = [0.0] * n_watched  # per receive-table row: the value it holds
        # Feedback rows p.. in output order for every output: one slice copy instead of a loop.
        self._fb_all = all(k == p + j for j, k in enumerate(self._fb_index))
        self._valid = np.zeros(n_watched, dtype=bool)
        self._integrity_now = np.zeros(n_watched, dtype=bool)
        self._timeout_now = np.zeros(n_watched, dtype=bool)
        self._fb_valid_view = self._valid[p:]
        self._fb_valid_view.flags.writeable = False
        self.commands: list[tuple[int, Command | CommandError]] = []  # (seq, command) this cycle

    # --- frame age -------------------------------------------------------------------------

    def use_clock(self, clock: Clock, period_s: float) -> None:
        """Judge frame age on the runtime's ``clock`` with cycles of ``period_s`` loop seconds.

        Wall clock: python-can buses (``virtual``, SocketCAN, the in-process bus by default)
        stamp frames on ``time.time()``; the limit is the detection timeout,
        ``timeout_cycles * period_s`` of loop time, in wall seconds. Virtual clock: no age check,
        as no loop time passes while a frame waits (every frame read in cycle k was sent for
        it) and wall stamps would make a virtual-time run depend on the machine; a bus stamped
        in loop time is judged exactly with :meth:`judge_age`."""
        if clock.virtual:
            self.judge_age(None)
        else:
            self.judge_age(time.time, clock.wall_seconds(self._timeout_cycles * period_s))

    def judge_age(self, now: Callable[[], float] | None, max_age_s: float = math.inf) -> None:
        """From the next read on, a frame stamped more than ``max_age_s`` before ``now()`` (read
        once per read, on the clock the bus stamps ``msg.timestamp`` with, s) is stale. ``now``
        None: no age check (the default)."""
        if now is not None and not max_age_s >= 0:
            raise ConfigurationError("max_age_s", f"must be >= 0 s, got {max_age_s}")
        self._now, self._max_age = now, max_age_s

    # --- read ----------------------------------------------------------------------------

    def read(self, y: np.ndarray, fb: np.ndarray, wait_s: float = 0.0, max_frames: int | None = None) -> None:
        """Drain the bus: latest good value per input into ``y``, per feedback into ``fb``,
        update the flags, and collect this cycle's operator commands in :attr:`commands`.

        ``wait_s`` > 0 (SYNC mode): after draining, wait up to that long (wall) for every
        input message to have arrived fresh this cycle (the plant's answer to the SYNC).
        ``max_frames``: this read's frame budget instead of one cycle's (after a stall, the
        whole backlog a bus queue holds, so the next cycle's frames are fresh ones)."""
        self._oldest = -math.inf if self._now is None else self._now() - self._max_age
        if self.commands:
            self.commands.clear()
        allowed = self._max_frames if max_frames is None else max_frames
        budget = self._drain(allowed, None)
        if wait_s > 0:
            budget = self._drain(budget, time.monotonic() + wait_s)
        self._frames_rx += allowed - budget
        self._close_inputs()
        if self._pending is not None and self._pending_cycle < self._cycle:
            self._forged += 1  # its authentication did not come within a cycle: never applied
            self._pending = None
        self._cycle += 1
        latest, p = self._latest, len(y)
        y[:] = latest[:p]
        if self._fb_all:
            fb[:] = latest[p:]
        else:
            for j, k in enumerate(self._fb_index):
                if k is not None:
                    fb[j] = latest[k]

    def _close_inputs(self) -> None:
        """End the read on every input message: timeouts, counters, and the flag vectors and
        value list, each written only where it changed (a clean cycle writes values only)."""
        latest, oldest, cycle = self._latest, self._oldest, self._cycle
        for entry in self._inputs.values():
            status = entry.checker.end_cycle()
            errors = entry.errors if entry.seen == cycle else 0
            # By receive time too: a value held from before a stall is as old as its frame.
            too_old = entry.stamp < oldest
            timed_out = entry.values is None or status is _TIMEOUT or too_old
            entry.timed_out = timed_out
            if status is _TIMEOUT or (too_old and entry.values is not None):
                self._timeouts += 1
            if errors:
                self._integrity += errors
            flags = timed_out + 2 * (errors > 0)
            if flags != entry.flags:
                entry.flags = flags
                for _, index in entry.slots:
                    self._timeout_now[index] = timed_out
                    self._integrity_now[index] = errors > 0
                    self._valid[index] = not timed_out
            if not timed_out and entry.values is not entry.written:
                entry.written = values = entry.values
                for position, index in entry.slots:
                    latest[index] = values[position]

    def _drain(self, budget: int, deadline: float | None) -> int:
        """Take at most ``budget`` frames; returns the budget left. ``deadline`` None: what is
        queued now; else (SYNC mode) wait until every input message is fresh this read, or
        ``deadline`` (``time.monotonic``) passes.

        The input path is written out in the loop, not called: it runs once per frame, and at
        hundreds of frames a cycle the call is a tenth of its cost."""
        recv, inputs, cycle = self._bus.recv, self._inputs, self._cycle
        while budget:
            if deadline is None:
                msg = recv(timeout=0.0)
                if msg is None:
                    break
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or all(e.fresh_read == cycle for e in inputs.values()):
                    break
                msg = recv(timeout=remaining)
                if msg is None:
                    continue
            budget -= 1
            entry = inputs.get(msg.arbitration_id)  # an input frame, nearly always: looked up first
            if entry is None or msg.is_remote_frame or msg.is_error_frame:
                self._take_other(msg)
                continue
            if entry.seen != cycle:  # its first frame this read: the per-read state starts here
                entry.seen = cycle
                entry.held = entry.values
                entry.held_stamp = entry.stamp
                entry.errors = 0
            data = bytes(msg.data)  # the same object when it is bytes already (the in-process bus)
            status = entry.checker.check(data)  # wrong length is BAD_LENGTH
            if status is _OK:
                if msg.timestamp < self._oldest:
                    self._aged += 1  # checked, so the counter follows the stream; too old to use
                    continue
                entry.values = entry.decode(data)
                entry.stamp = msg.timestamp
                entry.fresh_read = cycle
            elif status is _STALE:
                # Two frames with one counter: one is old, so neither is this cycle's value.
                entry.values = entry.held
                entry.stamp = entry.held_stamp
                entry.fresh_read = -1
                entry.errors += 1
            elif status is not _EARLY:  # EARLY alone is a burst after a stall: no error
                entry.errors += 1
        return budget

    def _take_other(self, msg: can.Message) -> None:
        """A frame that is no input: a command, its authentication, a heartbeat, or ignored."""
        if msg.is_remote_frame or msg.is_error_frame:
            return
        frame_id = msg.arbitration_id
        if frame_id == self._command_id:
            self._receive_command(bytes(msg.data))
        elif frame_id == self._auth_id:
            self._receive_command_auth(bytes(msg.data))
        elif frame_id in self._heartbeats:
            self._heartbeat_seen[frame_id] = self._cycle

    def send_sync(self, cycle: int) -> None:
        """SYNC mode: the CANopen-style SYNC that asks the plant for this cycle's sensors."""
        self._send(self._sync_id, bytes([cycle & 0xFF]))
        if self._end_of_cycle is not None:
            self._end_of_cycle()  # the plant waits for it: it cannot wait for the cycle's end

    def nodes_silent(self, max_cycles: int) -> list[str]:
        """Nodes whose heartbeat has not been seen for more than ``max_cycles`` cycles (a node
        never heard counts from this adapter's first read: nobody is lost at the start)."""
        return [name for fid, name in self._heartbeats.items()
                if self._cycle - self._heartbeat_seen.get(fid, 0) > max_cycles]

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
        """Per output: a good feedback value exists (False where the DBC has none), until the
        next read. Returns ``out``, filled; or, where every output has feedback in output order,
        a read-only view of the adapter's own flags instead (no copy on the cycle path)."""
        if self._fb_all:
            return self._fb_valid_view
        for j, k in enumerate(self._fb_index):
            out[j] = False if k is None else self._valid[k]
        return out

    # --- write ---------------------------------------------------------------------------

    def write(self, u: np.ndarray, modes, faults, cycle: int) -> None:
        """Send actuator frames for ``u``, the status frame and the heartbeat."""
        counter = self._tx_counter
        transmit = self._transmit
        outputs = u.tolist()  # Python floats, as the frames were always encoded from
        for frame_id, encode, pick in self._outputs:
            transmit(frame_id, encode(pick(outputs), counter))
        # Loops beyond the status frame's three are not reported there (the log has them).
        status = self._status_values
        status[self._status_cycle] = cycle & 0xFFFF
        modes, faults = modes[:_MAX_STATUS_LOOPS].tolist(), faults[:_MAX_STATUS_LOOPS].tolist()
        for loop, (mode, fault) in enumerate(zip(modes, faults)):
            status[self._status_modes[loop]] = mode
            status[self._status_faults[loop]] = fault
        transmit(self._status.frame_id, self._status.encode(status, counter))
        transmit(self._heartbeat_id, self._heartbeat_frame)
        self._frames_tx += len(self._outputs) + 2
        self._tx_counter = (counter + 1) & 0xF
        if self._end_of_cycle is not None:
            self._end_of_cycle()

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
        self._transmit(frame_id, data)
        self._frames_tx += 1

    def _send_message(self, frame_id: int, data: bytes) -> None:
        self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    @property
    def output_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) per output: the values the actuator frames can carry."""
        return self.io.output_grid

    def counters(self) -> IoCounters:
        return IoCounters(self._frames_tx, self._frames_rx, self._integrity, self._timeouts,
                          self._forged, self._replayed, self._aged)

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


def _position(codec: CompiledCodec, signal: str, field: str) -> int:
    """Where ``signal`` sits in ``codec``'s value tuple; ConfigurationError naming ``field``."""
    try:
        return codec.signal_names.index(signal)
    except ValueError:
        raise ConfigurationError(field, f"message {codec.name} has no signal {signal!r}") from None


def _output_messages(db, outputs: tuple[str, ...]) -> list[tuple[int, Callable, Callable[[list], Sequence]]]:
    """Per actuator message: its frame ID, its encoder and the picker of its values (in codec
    order) from the list of outputs: a slice where the outputs are consecutive, as they are
    for the DBC's own order (cheaper than gathering them one by one)."""
    grouped: dict[str, dict[str, int]] = {}
    for index, signal in enumerate(outputs):
        message, name = signal.split(".", 1)
        grouped.setdefault(message, {})[name] = index
    result = []
    for message, by_name in grouped.items():
        codec = CompiledCodec(db, message)
        missing = [s for s in codec.signal_names if s not in by_name]
        if missing:
            raise ConfigurationError("outputs", f"message {message}: signals {missing} are driven by no output")
        indices = [by_name[s] for s in codec.signal_names]
        consecutive = indices == list(range(indices[0], indices[0] + len(indices))) if indices else True
        pick = (operator.itemgetter(slice(indices[0] if indices else 0, (indices[-1] + 1) if indices else 0))
                if consecutive else operator.itemgetter(*indices))
        result.append((codec.frame_id, codec.encode, pick))
    return result
