"""The runtime's CAN adapter: DBC signals <-> the runtime's input, feedback and output vectors.

The only runtime module that touches a python-can bus. Each cycle :meth:`CanIO.read` drains
the receive queue without blocking, checks every protected frame (E2E, :mod:`protocol.e2e`:
CRC, alive counter and the freshness rules of a periodic stream), keeps the latest good value
of each input and feedback signal, collects operator command frames, and closes the cycle on
each receiver so silence becomes TIMEOUT after ``timeout_cycles`` cycles. :meth:`CanIO.write`
sends the actuator frame(s), the RuntimeStatus frame, the runtime heartbeat and one CommandAck
per command answered. Input frames are checked and decoded by a receive table in C
(``runtime/_receive.c``), output frames packed from the vectors by a frame packer in C
(``runtime/_transmit.c``): protocol.e2e's checker and the compiled codecs
(:class:`protocol.compiled_codec.CompiledCodec`) written for these vectors, held to them bit for
bit by the tests; no dict and no Python number per signal on the cycle path.

Frame age. Bound to a clock (:meth:`CanIO.use_clock`, or :meth:`CanIO.judge_age` for a bus
that stamps on another clock), a frame whose receive timestamp (``msg.timestamp``, set by the
bus; over Zenoh, when its sample was put: runtime.zenoh_bus) is more than the detection
timeout old when it is read is stale: checked (so the alive counter follows the stream) but
never used, and an input whose held value came from a frame that old is invalid (a timeout).
So after a stall of the runtime the backlog in the receive queue is not taken for fresh
measurements, however few cycles the runtime itself ran.

Commands. With a command key (:class:`protocol.secoc.SecOcKey`) a RuntimeCommand frame is
applied only when the RuntimeCommandAuth frame that follows it, in the same or the next read,
carries its MAC and a fresh freshness value; forged and replayed commands are dropped without
an answer and counted (:class:`IoCounters`). Without a key commands are taken on their E2E
check alone, as anyone on the bus can make them: the adapter says so in one warning.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can
import numpy as np

from protocol.codec import MessageCodec, Receiver
from protocol.compiled_codec import CompiledCodec
from protocol.crc import H2F_TABLE
from protocol.e2e import COUNTER_MODULO, E2EStatus, crc_ok, data_id_register
from protocol.errors import ConfigurationError, EncodeError, ProtocolError
from runtime._receive import EXACT_BITS, ReceiveTable
from runtime._transmit import TransmitTable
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
MAX_PACKED_BITS = 52  # an output signal's raw value must be exact in a float64
MAX_TIMEOUT_CYCLES = 2**31 - 1  # the receive table counts silent cycles in a C int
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
    frames_aged: int = 0  # input frames that checked OK but were older than the detection timeout: unused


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
        # protocol.e2e.E2EChecker's limits, which the receive table applies as it does
        if not 1 <= max_delta_counter <= COUNTER_MODULO - 2:
            raise ConfigurationError("max_delta_counter", f"must be 1..{COUNTER_MODULO - 2}, got {max_delta_counter}")
        if not 1 <= timeout_cycles <= MAX_TIMEOUT_CYCLES:
            raise ConfigurationError("timeout_cycles", f"must be 1..{MAX_TIMEOUT_CYCLES}, got {timeout_cycles}")
        self._max_frames = max_frames_per_cycle
        self._bus = bus
        self.io = io
        # Inputs first (rows 0..p-1), then feedback (p..p+m'-1) in one receive table.
        p = len(io.inputs)
        watched = list(io.inputs) + [f for f in io.feedback if f is not None]
        n_watched = len(watched)
        self._fb_index: list[int | None] = []  # per output: its row in the receive table
        for f in io.feedback:
            self._fb_index.append(None if f is None else p + sum(x is not None for x in self._fb_index))
        self._valid = np.zeros(n_watched, dtype=bool)
        self._integrity_now = np.zeros(n_watched, dtype=bool)
        self._timeout_now = np.zeros(n_watched, dtype=bool)
        # Sensors and feedback come once per cycle: the EARLY rule applies (protocol.e2e).
        self._table = ReceiveTable(_input_messages(db, watched, max_delta_counter, timeout_cycles), n_watched, p,
                                   tuple(-1 if k is None else k for k in self._fb_index), H2F_TABLE,
                                   self._valid, self._integrity_now, self._timeout_now)
        self._timeout_cycles = timeout_cycles
        self._now: Callable[[], float] | None = None  # the receive timestamps' clock (None: no age check)
        self._max_age = math.inf
        # Output frames are packed in C (runtime/_transmit.c); a value it refuses is handed to
        # the compiled codecs, whose EncodeError names the signal.
        self._outputs = _output_messages(db, io.outputs)
        self._output_ids = tuple(codec.frame_id for codec, _, _ in self._outputs)
        self._tx = TransmitTable(
            tuple(_transmit_message(codec, sources, "outputs") for codec, sources, _ in self._outputs),
            len(io.outputs), H2F_TABLE)
        # No can.Message per frame where the bus takes a frame as (ID, bytes): the in-process
        # and the Zenoh bus, and a capture tap over either.
        self._transmit: Callable[[int, bytes], None] = getattr(bus, "send_bytes", None) or self._send_message
        # A batching bus (runtime.bus.CycleBatchingBus) puts a cycle's frames on the wire when
        # the cycle's writing is done. Looked up, not isinstance-checked: a wrapper that forwards
        # attributes (a capture tap) passes it on, and from Python 3.12 a runtime protocol check
        # no longer sees forwarded attributes.
        self._end_of_cycle: Callable[[], None] | None = getattr(bus, "end_of_cycle", None)
        self._status = CompiledCodec(db, STATUS_MESSAGE)
        self._status_values = np.zeros(len(self._status.signal_names))  # modes OFF: no such loop
        in_order = {name: k for k, name in enumerate(self._status.signal_names)}
        self._status_tx = TransmitTable((_transmit_message(self._status, in_order, STATUS_MESSAGE),),
                                        len(self._status_values), H2F_TABLE)
        self._status_cycle = _position(self._status, "CycleCounter", STATUS_MESSAGE)
        self._status_modes = [_position(self._status, k, STATUS_MESSAGE) for k in _MODE_KEYS]
        self._status_faults = [_position(self._status, k, STATUS_MESSAGE) for k in _FAULT_KEYS]
        self._status_reported = b""  # the modes' and faults' bytes last copied into the values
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
        self._integrity = 0  # corrupted command frames (the receive table counts the inputs')
        # Feedback rows p.. in output order for every output: the flags are a view, not a copy.
        self._fb_all = all(k == p + j for j, k in enumerate(self._fb_index))
        self._fb_valid_view = _read_only(self._valid[p:])
        self._input_valid = _read_only(self._valid[:p])
        self._input_integrity = _read_only(self._integrity_now[:p])
        self._input_timeout = _read_only(self._timeout_now[:p])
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
        """Drain the bus: latest good value per input into ``y``, per feedback into ``fb`` (both
        writable float64 vectors), update the flags, and collect this cycle's operator commands
        in :attr:`commands`.

        ``wait_s`` > 0 (SYNC mode): after draining, wait up to that long (wall) for every
        input message to have arrived fresh this cycle (the plant's answer to the SYNC).
        ``max_frames``: this read's frame budget instead of one cycle's (after a stall, the
        whole backlog a bus queue holds, so the next cycle's frames are fresh ones)."""
        table = self._table
        table.begin(-math.inf if self._now is None else self._now() - self._max_age)
        if self.commands:
            self.commands.clear()
        allowed = self._max_frames if max_frames is None else max_frames
        budget = self._drain(allowed, None)
        if wait_s > 0:
            budget = self._drain(budget, time.monotonic() + wait_s)
        self._frames_rx += allowed - budget
        table.close(y, fb)  # timeouts, flags and values of every input message
        if self._pending is not None and self._pending_cycle < self._cycle:
            self._forged += 1  # its authentication did not come within a cycle: never applied
            self._pending = None
        self._cycle += 1

    def _drain(self, budget: int, deadline: float | None) -> int:
        """Take at most ``budget`` frames; returns the budget left. ``deadline`` None: what is
        queued now; else (SYNC mode) wait until every input message is fresh this read, or
        ``deadline`` (``time.monotonic``) passes. An input frame goes to the receive table (its
        E2E check, decode and the read's bookkeeping); any other to :meth:`_take_other`."""
        recv, take, all_fresh = self._bus.recv, self._table.take, self._table.all_fresh
        while budget:
            if deadline is None:
                msg = recv(timeout=0.0)
                if msg is None:
                    break
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or all_fresh():
                    break
                msg = recv(timeout=remaining)
                if msg is None:
                    continue
            budget -= 1
            if msg.is_remote_frame or msg.is_error_frame or not take(msg.arbitration_id, msg.data, msg.timestamp):
                self._take_other(msg)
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
        """Per input: a good value no older than the timeout exists (a read-only view, until
        the next read)."""
        return self._input_valid

    @property
    def input_integrity_error(self) -> np.ndarray:
        """Per input: a frame of its message failed its check this cycle (a read-only view)."""
        return self._input_integrity

    @property
    def input_timeout(self) -> np.ndarray:
        """Per input: its message timed out, or its value is older than the timeout (a view)."""
        return self._input_timeout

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
        """Send actuator frames for ``u`` (a float64 vector), the status frame and the heartbeat.
        An output the actuator frames cannot carry is an EncodeError naming it, and no frame
        of the cycle is sent."""
        counter = self._tx_counter
        transmit = self._transmit
        frames = self._tx.encode(u, counter)
        if frames is None:
            outputs = u.tolist()
            _refuse([(codec, pick(outputs)) for codec, _, pick in self._outputs], counter)
        for frame_id, data in zip(self._output_ids, frames):
            transmit(frame_id, data)
        # Loops beyond the status frame's three are not reported there (the log has them).
        status = self._status_values
        status[self._status_cycle] = cycle & 0xFFFF
        modes, faults = modes[:_MAX_STATUS_LOOPS], faults[:_MAX_STATUS_LOOPS]
        reported = modes.tobytes() + faults.tobytes()
        if reported != self._status_reported:  # modes and faults change rarely: copied when they do
            self._status_reported = reported
            for loop, (mode, fault) in enumerate(zip(modes.tolist(), faults.tolist())):
                status[self._status_modes[loop]] = mode
                status[self._status_faults[loop]] = fault
        frames = self._status_tx.encode(status, counter)
        if frames is None:
            _refuse([(self._status, status.tolist())], counter)
        transmit(self._status.frame_id, frames[0])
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
        timeouts, integrity, aged = self._table.counts()
        return IoCounters(self._frames_tx, self._frames_rx, integrity + self._integrity, timeouts,
                          self._forged, self._replayed, aged)

    @property
    def integrity_count(self) -> int:
        """Cumulative non-OK frames (for per-cycle telemetry)."""
        return self._table.integrity + self._integrity

    @property
    def timeout_count(self) -> int:
        return self._table.timeouts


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


def _input_messages(db, watched: Sequence[str], max_delta_counter: int, timeout_cycles: int) -> tuple:
    """The receive table's messages (runtime._receive.ReceiveTable): per input message its
    frame ID, length, E2E register and limits, and the watched signals' layouts with their
    rows (the position of each signal in ``watched``)."""
    messages: dict[str, tuple[CompiledCodec, list[tuple]]] = {}
    for row, signal in enumerate(watched):
        message, name = signal.split(".", 1)
        field = f"inputs[{row}]"
        if message not in messages:
            codec = CompiledCodec(db, message)
            if codec.data_id is None:
                raise ConfigurationError(field, f"{signal}: message is not E2E protected")
            messages[message] = (codec, [])
        codec, fields = messages[message]
        layout = codec.layouts[_position(codec, name, field)]
        bits = layout.mask.bit_length()
        if layout.integral and (abs(layout.scale) << bits) + abs(layout.offset) >= 1 << EXACT_BITS:
            raise ConfigurationError(field, f"{signal}: {bits} bits at integer scale {layout.scale}, offset "
                                     f"{layout.offset} can reach 2^{EXACT_BITS}, beyond the integers the runtime "
                                     "decodes in exactly")
        # An integer scale and offset go as ints: exact, as the compiled codec computes with them.
        fields.append((row, layout.shift, bits, bool(layout.sign_bit), layout.little_endian, layout.integral,
                       layout.scale, layout.offset))
    return tuple((codec.frame_id, codec.length, data_id_register(codec.data_id), max_delta_counter,
                  timeout_cycles, tuple(fields)) for codec, fields in messages.values())


def _refuse(messages: list[tuple[CompiledCodec, list[float]]], counter: int) -> None:
    """Raise the compiled codec's EncodeError, naming the signal, for the value the frame packer
    refused among ``messages`` (each codec with its values, in codec order)."""
    for codec, values in messages:
        codec.refuse(values, counter)
    names = ", ".join(codec.name for codec, _ in messages)  # unreachable: the two refuse the same values
    raise EncodeError(names, None, "a value the frame packer refused and the codec accepts")


def _output_sources(outputs: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """Per actuator message: its signals' positions in the output vector."""
    grouped: dict[str, dict[str, int]] = {}
    for index, signal in enumerate(outputs):
        message, name = signal.split(".", 1)
        grouped.setdefault(message, {})[name] = index
    return grouped


def _transmit_message(codec: CompiledCodec, sources: dict[str, int], field: str) -> tuple:
    """The frame packer's message (runtime._transmit.TransmitTable): its length, E2E register
    (-1 unprotected) and per signal its value's position in the vector (``sources``, by signal
    name), bits and range."""
    fields = []
    for layout in codec.layouts:
        bits = layout.mask.bit_length()
        if bits > MAX_PACKED_BITS:
            raise ConfigurationError(field, f"{codec.name}.{layout.name}: {bits} bits; an output signal carries at "
                                     f"most {MAX_PACKED_BITS} (the integers a float64 holds exactly)")
        fields.append((sources[layout.name], layout.shift, bits, layout.little_endian, layout.integral, float(layout.scale),
                       float(layout.offset), float(layout.low), float(layout.high)))
    register = -1 if codec.data_id is None else data_id_register(codec.data_id)
    return codec.length, register, tuple(fields)


def _read_only(view: np.ndarray) -> np.ndarray:
    view.flags.writeable = False
    return view


def _position(codec: CompiledCodec, signal: str, field: str) -> int:
    """Where ``signal`` sits in ``codec``'s value tuple; ConfigurationError naming ``field``."""
    try:
        return codec.signal_names.index(signal)
    except ValueError:
        raise ConfigurationError(field, f"message {codec.name} has no signal {signal!r}") from None


def _output_messages(db, outputs: tuple[str, ...]) -> list[tuple[CompiledCodec, dict[str, int], Callable[[list], list]]]:
    """Per actuator message: its codec, its signals' positions in the output vector, and the
    picker of its values (in codec order) from the list of outputs (for the codec's refusal)."""
    result = []
    for message, by_name in _output_sources(outputs).items():
        codec = CompiledCodec(db, message)
        missing = [s for s in codec.signal_names if s not in by_name]
        if missing:
            raise ConfigurationError("outputs", f"message {message}: signals {missing} are driven by no output")
        indices = [by_name[s] for s in codec.signal_names]
        result.append((codec, by_name, lambda values, indices=indices: [values[i] for i in indices]))
    return result
