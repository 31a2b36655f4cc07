"""``fieldloop replay``: re-run a controller offline on a recorded bus capture and compare.

A capture (``fieldloop hil`` writes ``hil-out/bus.asc`` and ``bus.log``; any file python-can's
``can.LogReader`` reads: ``.asc``, ``.blf``, candump ``.log``) is cut into the runtime's
cycles by bus order. The frames the runtime's CAN adapter sends (actuators, RuntimeStatus,
CommandAck, its heartbeat) are its outputs; its heartbeat, the last frame it sends in a
cycle, closes the cycle. Every other frame (the plant's sensors, feedback and heartbeat,
operator command frames) is an input of the next runtime cycle, or of the one after if it
arrived while the runtime was writing. Timestamps are not used: in virtual time the capture
is in exact bus order, so the replay feeds the runtime the same frames in the same cycles
as the recorded run did.

The replay runs the real runtime (:class:`~runtime.runtime.Runtime`: the CAN adapter, the
supervisor and the executor, on a :class:`~runtime.clock.VirtualClock`) on
:class:`ReplayBus`, a python-can bus in memory that
serves the recorded inputs cycle by cycle and keeps what the runtime sends. Per cycle, the
actuator frames sent are compared with the recorded ones, raw bytes and decoded values, and
the RuntimeStatus frames by their loop modes and fault bits. A deterministic controller
replayed with the recorded coefficient file, detection settings and supervisor configuration
reproduces every byte.

What a capture cannot carry: commands and deployments that came over Zenoh (they are not on
the bus), so a replay of a run that had them differs from their cycle on. A wall-time
capture is in the order frames reached the recorder, close to but not exactly the order the
runtime read them: its replay is approximate.
"""

from __future__ import annotations

import collections
import json
import math
import struct
import sys
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Sequence

import can
import click
from cantools.database.errors import DecodeError

from protocol.coefficients import CoefficientError, CoefficientSet, load_coefficients
from protocol.database import E2E_SIGNALS, load_database, resolve_signal
from protocol.errors import ProtocolError
from runtime.can_io import HEARTBEAT_MESSAGE, STATUS_MESSAGE
from runtime.clock import VirtualClock
from runtime.config import SupervisorConfig, load_supervisor_config
from runtime.executor import OverrunPolicy
from runtime.io_map import ACK_MESSAGE, RuntimeIo, runtime_io
from runtime.record import CycleLog
from runtime.runtime import Runtime

REPORT_FORMAT = "fieldloop.replay/1"
_CYCLE_COUNTER = "CycleCounter"


class ReplayError(ValueError):
    """A capture that cannot be replayed (unreadable, empty, or not from the run's start)."""


@dataclass(frozen=True)
class RecordedCycle:
    """One runtime cycle of a capture."""

    inputs: tuple[can.Message, ...]  # frames on the bus for the runtime to read this cycle
    outputs: tuple[can.Message, ...]  # frames the runtime sent this cycle, in bus order


@dataclass(frozen=True)
class Capture:
    path: str
    frames: int  # frames in the file
    cycles: tuple[RecordedCycle, ...]
    trailing_frames: int  # input frames after the runtime's last cycle (never read by it)


@dataclass(frozen=True)
class RuntimeFrames:
    """The CAN identifiers the runtime's adapter sends, from the DBC."""

    sent: frozenset[int]  # every frame the runtime sends
    actuators: tuple[str, ...]  # actuator message names, in the runtime's output order
    status: str = STATUS_MESSAGE
    end_of_cycle: str = HEARTBEAT_MESSAGE  # the last frame the runtime sends in a cycle


@dataclass(frozen=True)
class Difference:
    """The first signal of a cycle whose recorded and replayed frames disagree.

    ``recorded`` / ``replayed`` are physical values in the signal's DBC unit (None: the frame
    is missing or cannot be decoded); ``*_data`` the frames' bytes in hex ("" if missing)."""

    cycle: int
    t: float  # loop time of the cycle, s (cycle * Ts)
    signal: str  # "Message.Signal"; "Message" when a frame is missing
    recorded: float | None
    replayed: float | None
    recorded_data: str
    replayed_data: str


@dataclass(frozen=True)
class ReplayReport:
    capture: str
    coeffs_sha256: str
    frames: int
    cycles: int  # recorded cycles replayed
    identical_cycles: int  # cycles whose actuator frames are byte-identical
    status_differences: int  # cycles whose RuntimeStatus modes or fault bits differ
    trailing_frames: int
    first_difference: Difference | None  # actuator frames
    first_status_difference: Difference | None
    max_abs_difference: dict[str, float]  # per output (loop label), DBC unit

    @property
    def identical(self) -> bool:
        return self.identical_cycles == self.cycles and self.status_differences == 0

    def as_dict(self) -> dict:
        return {"format": REPORT_FORMAT, **asdict(self), "identical": self.identical}


class ReplayBus(can.BusABC):
    """A bus in memory: :meth:`next_cycle` queues a cycle's recorded inputs for ``recv``;
    ``send`` keeps each frame in :attr:`sent` under the current cycle.

    Frames the runtime does not drain in a cycle stay queued for the next, as on a real bus."""

    def __init__(self, inputs: Sequence[Sequence[can.Message]]):
        self._inputs = inputs
        self._queue: collections.deque[can.Message] = collections.deque()
        self.sent: list[list[can.Message]] = []
        super().__init__(channel="replay")

    def next_cycle(self) -> None:
        n = len(self.sent)
        if n >= len(self._inputs):
            raise ReplayError(f"the runtime asked for cycle {n}; the capture has {len(self._inputs)}")
        self._queue.extend(self._inputs[n])
        self.sent.append([])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._queue.popleft() if self._queue else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.sent:
            raise can.CanOperationError("send before the first replayed cycle")
        self.sent[-1].append(msg)


def runtime_frames(db, io: RuntimeIo) -> RuntimeFrames:
    actuators = tuple(dict.fromkeys(name.split(".", 1)[0] for name in io.outputs))
    names = actuators + (STATUS_MESSAGE, ACK_MESSAGE, HEARTBEAT_MESSAGE)
    return RuntimeFrames(sent=frozenset(db.get_message_by_name(n).frame_id for n in names), actuators=actuators)


def split_cycles(messages: Iterable[can.Message], frames: RuntimeFrames, db) -> tuple[list[RecordedCycle], int]:
    """Cut a capture (in bus order) into runtime cycles; also return the input frames left
    after the last cycle. A capture that ends inside a cycle keeps that cycle."""
    sent, end = frames.sent, db.get_message_by_name(frames.end_of_cycle).frame_id
    cycles: list[RecordedCycle] = []
    inputs: list[can.Message] = []
    outputs: list[can.Message] = []
    late: list[can.Message] = []  # arrived while the runtime was writing: read next cycle
    for msg in messages:
        if msg.arbitration_id in sent and not (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame):
            outputs.append(msg)
            if msg.arbitration_id == end:
                cycles.append(RecordedCycle(tuple(inputs), tuple(outputs)))
                inputs, outputs, late = late, [], []
        elif outputs:
            late.append(msg)
        else:
            inputs.append(msg)
    if outputs:
        cycles.append(RecordedCycle(tuple(inputs), tuple(outputs)))
        inputs = late
    return cycles, len(inputs)


def read_capture(path: str | Path, db, io: RuntimeIo) -> Capture:
    """Read a capture with ``can.LogReader`` (format from the suffix) and cut it into cycles."""
    try:
        with can.LogReader(str(path)) as reader:
            messages = list(reader)
    # What python-can's readers raise: ValueError for an unknown suffix or a malformed ASC or
    # candump line; BLFParseError, struct or zlib errors for a damaged BLF file.
    except (can.io.blf.BLFParseError, ValueError, IndexError, struct.error, zlib.error) as exc:
        raise ReplayError(f"{path}: cannot read the capture: {exc}") from exc
    frames = runtime_frames(db, io)
    cycles, trailing = split_cycles(messages, frames, db)
    if not cycles:
        raise ReplayError(f"{path}: no frame the runtime sends ({', '.join(frames.actuators)}, "
                          f"{frames.status}, {frames.end_of_cycle}) in {len(messages)} frames: not a "
                          "runtime's bus capture, or a different DBC")
    _check_start(path, cycles[0], db, frames)
    return Capture(str(path), len(messages), tuple(cycles), trailing)


def _check_start(path, first: RecordedCycle, db, frames: RuntimeFrames) -> None:
    """A replay rebuilds the controller's state from cycle 0: the capture must start there."""
    status = db.get_message_by_name(frames.status)
    for msg in first.outputs:
        if msg.arbitration_id == status.frame_id:
            try:
                counter = status.decode(bytes(msg.data), decode_choices=False)[_CYCLE_COUNTER]
            except DecodeError as exc:  # a short frame
                raise ReplayError(f"{path}: first RuntimeStatus frame cannot be decoded: {exc}") from exc
            if counter != 0:
                raise ReplayError(f"{path}: the capture starts at runtime cycle {counter}, not 0; a replay "
                                  "needs the run from its start (the controller's state)")
            return


def replay_capture(
    capture: Capture,
    coeffs: CoefficientSet,
    db,
    timeout_cycles: int = 3,
    config: SupervisorConfig = SupervisorConfig(),
) -> tuple[ReplayReport, CycleLog]:
    """Run ``coeffs`` on the capture's inputs and compare with its outputs.

    ``timeout_cycles`` (CAN adapter) and ``config`` (supervisor) must be the recorded run's
    (``fieldloop hil``: 3 and the defaults) for the replay to be exact."""
    bus = ReplayBus([c.inputs for c in capture.cycles])
    try:
        runtime = Runtime(bus, db, {str(coeffs.metadata["method"]): coeffs}, len(capture.cycles), config,
                          timeout_cycles=timeout_cycles)
        runtime.run(VirtualClock(lambda t: bus.next_cycle()), policy=OverrunPolicy.SKIP)
    finally:
        bus.shutdown()
    return _compare(capture, bus.sent, coeffs, db, runtime.io_map), runtime.log


def _compare(capture: Capture, sent: list[list[can.Message]], coeffs: CoefficientSet, db, io: RuntimeIo) -> ReplayReport:
    frames = runtime_frames(db, io)
    actuators = [db.get_message_by_name(n) for n in frames.actuators]
    status = db.get_message_by_name(frames.status)
    status_signals = [s.name for s in status.signals if s.name not in E2E_SIGNALS and s.name != _CYCLE_COUNTER]
    max_abs = {io.loop_label(j): 0.0 for j in range(len(io.outputs))}
    identical = status_diffs = 0
    first = first_status = None
    for k, (recorded, replayed) in enumerate(zip(capture.cycles, sent)):
        t = k * coeffs.Ts
        same = True
        for message in actuators:
            rec, rep = _frame(recorded.outputs, message.frame_id), _frame(replayed, message.frame_id)
            _accumulate(max_abs, message, rec, rep)
            if rec is not None and rep is not None and rec == rep:
                continue
            same = False
            if first is None:
                first = _difference(k, t, message, rec, rep, [s.name for s in message.signals])
        identical += same
        rec, rep = _frame(recorded.outputs, status.frame_id), _frame(replayed, status.frame_id)
        diff = _difference(k, t, status, rec, rep, status_signals, compare_bytes=False)
        if diff is not None:
            status_diffs += 1
            first_status = first_status or diff
    return ReplayReport(
        capture=capture.path, coeffs_sha256=coeffs.sha256, frames=capture.frames, cycles=len(capture.cycles),
        identical_cycles=identical, status_differences=status_diffs, trailing_frames=capture.trailing_frames,
        first_difference=first, first_status_difference=first_status, max_abs_difference=max_abs,
    )


def _frame(messages: Sequence[can.Message], frame_id: int) -> bytes | None:
    for msg in messages:
        if msg.arbitration_id == frame_id:
            return bytes(msg.data)
    return None


def _decode(message, data: bytes | None) -> dict[str, float] | None:
    if data is None:
        return None
    try:
        return message.decode(data, decode_choices=False)
    except DecodeError:  # a short frame: a corrupted recording (the bytes still differ)
        return None


def _accumulate(max_abs: dict[str, float], message, rec: bytes | None, rep: bytes | None) -> None:
    a, b = _decode(message, rec), _decode(message, rep)
    if a is None or b is None:
        return
    for name in max_abs:
        if name in a and name in b:
            max_abs[name] = max(max_abs[name], abs(float(a[name]) - float(b[name])))


def _difference(k: int, t: float, message, rec: bytes | None, rep: bytes | None, signals: list[str],
                compare_bytes: bool = True) -> Difference | None:
    """The first of ``signals`` that differs (application signals before E2E ones); None if
    they all agree (and, with ``compare_bytes``, the bytes too)."""
    hex_rec, hex_rep = (rec or b"").hex().upper(), (rep or b"").hex().upper()
    if rec is None or rep is None:
        return Difference(k, t, message.name, None, None, hex_rec, hex_rep)
    a, b = _decode(message, rec), _decode(message, rep)
    if a is None or b is None:
        return Difference(k, t, message.name, None, None, hex_rec, hex_rep)
    ordered = [s for s in signals if s not in E2E_SIGNALS] + [s for s in signals if s in E2E_SIGNALS]
    for name in ordered:
        if a[name] != b[name]:
            return Difference(k, t, f"{message.name}.{name}", float(a[name]), float(b[name]), hex_rec, hex_rep)
    if compare_bytes and rec != rep:  # unused bits differ
        return Difference(k, t, message.name, None, None, hex_rec, hex_rep)
    return None


# --- command line ---------------------------------------------------------------------------


@click.command()
@click.argument("capture_path", metavar="LOG", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("coeffs_path", metavar="COEFFS.json", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--timeout-cycles", type=click.IntRange(min=1), default=3, show_default=True,
              help="The recorded runtime's input timeout, cycles (fieldloop hil: 3).")
@click.option("--supervisor-config", "config_path", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="The recorded runtime's supervisor TOML [default: built-in defaults, as hil].")
@click.option("--dbc", "dbc_path", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="CAN database [default: the packaged boiler_header.dbc].")
@click.option("--cycles-csv", "csv_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the replay's cycle log here.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
def replay(capture_path, coeffs_path, timeout_cycles, config_path, dbc_path, csv_path, as_json) -> None:
    """Re-run COEFFS.json on a recorded bus capture LOG (.asc, .blf, candump .log) and compare
    its actuator frames with the recorded ones, cycle by cycle; exit 1 on any difference."""
    try:
        db = load_database(dbc_path)
        coeffs = load_coefficients(coeffs_path, db=db)
        config = load_supervisor_config(config_path) if config_path else SupervisorConfig()
        capture = read_capture(capture_path, db, runtime_io(db))
        report, log = replay_capture(capture, coeffs, db, timeout_cycles, config)
    except CoefficientError as exc:
        raise click.ClickException(f"{coeffs_path}: {exc}") from exc
    except (ReplayError, ProtocolError, ValueError) as exc:  # ValueError: a file the runtime refuses
        raise click.ClickException(str(exc)) from exc
    if csv_path is not None:
        log.write_csv(csv_path)
    if as_json:
        click.echo(json.dumps(report.as_dict()))
    else:
        _print_report(report, db, coeffs_path, csv_path)
    if not report.identical:
        sys.exit(1)


def _print_report(report: ReplayReport, db, coeffs_path: Path, csv_path: Path | None) -> None:
    io = runtime_io(db)
    units = {io.loop_label(j): resolve_signal(db, io.outputs[j]).unit or "1" for j in range(len(io.outputs))}
    click.echo(f"capture {report.capture}: {report.frames} frames, {report.cycles} runtime cycles"
               + (f" ({report.trailing_frames} frames after the last cycle, not replayed)" if report.trailing_frames else ""))
    click.echo(f"coefficients {coeffs_path} sha256 {report.coeffs_sha256}")
    click.echo(f"cycles identical {report.identical_cycles} / {report.cycles}   "
               f"status differences (modes, faults) {report.status_differences}")
    click.echo("")
    click.echo(f"{'output':<16} {'unit':<6} {'max |recorded - replayed|':>26}")
    for name, value in report.max_abs_difference.items():
        click.echo(f"{name:<16} {units.get(name, ''):<6} {value:>26.6g}")
    click.echo("")
    for what, diff in (("first difference", report.first_difference),
                       ("first status difference", report.first_status_difference)):
        if diff is not None:
            click.echo(f"{what}: {_describe(diff)}")
    if report.identical:
        click.echo("identical: every actuator frame and every loop mode and fault of every cycle")
    if csv_path is not None:
        click.echo(f"wrote {csv_path}")


def _describe(diff: Difference) -> str:
    values = ("frame missing or undecodable" if diff.recorded is None or diff.replayed is None
              else f"recorded {_number(diff.recorded)}, replayed {_number(diff.replayed)}")
    return (f"cycle {diff.cycle} (t = {diff.t:g} s) {diff.signal}: {values} "
            f"(bytes {diff.recorded_data or '-'} vs {diff.replayed_data or '-'})")


def _number(v: float) -> str:
    return f"{v:.9g}" if math.isfinite(v) else str(v)
