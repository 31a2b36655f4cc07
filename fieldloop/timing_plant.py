"""The timing drill's plant in a process of its own: ``python -m fieldloop.timing_plant``, and the
drill's handle on it (:class:`PlantProcess`).

The child builds the boiler plant node (:class:`simplant.node.PlantNode`, the default DBC) on a
unix datagram bus (:class:`fieldloop.unix_bus.UnixDatagramBus`) and runs it free on the drill's
epoch, sampling half a period before each runtime deadline, exactly as the in-thread plant
does: behind its schedule it serves every exchange in turn, as fast as it can (not
``catch_up``, which integrates the whole gap in one call: at 1 kHz the plant runs 6000x real
time, a 0.1 s stall is 600 plant seconds, 1200 RK4 steps, and the plant never answers again
in time, so every sensor times out). It applies the scheduling the drill asks for
(:attr:`PlantSetup.fifo_priority`, :attr:`PlantSetup.affinity`: one notch below the runtime's,
:func:`fieldloop.timing_drill.plant_settings`) and runs with the garbage collector paused, as
the in-thread plant does under the runtime's process-wide setting. Its first exchange is half a
period before the first deadline, like every later one, after a warm-up on a twin
(:func:`fieldloop.plant_timing.serve`), and each exchange's timing is in its report.

The handshake is one line each way on the child's stdin and stdout, bounded before it is
parsed: the parent sends :class:`PlantSetup` as JSON, the child answers ``ready`` once its bus
is bound and its model built, the parent sends the epoch (``time.monotonic_ns()`` of loop time
0, one clock for every process of a host), and at the end (the horizon, SIGTERM or SIGINT) the
child prints its report as one JSON line. The child is started through
:mod:`fieldloop.child_guard`, so it ends with the drill even if the drill is killed.
"""

from __future__ import annotations

import json
import os
import resource
import select
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO

from fieldloop.child_guard import guarded
from fieldloop.plant_timing import ExchangeTimes, TimedPlantNode, serve, twin_of
from fieldloop.unix_bus import UnixDatagramBus
from protocol.database import load_database
from protocol.errors import ConfigurationError
from runtime.clock import WallClock
from runtime.realtime import RealtimeReport, RealtimeSettings, current_scheduler, realtime
from simplant.node import LoadStep, Scenario

MAX_LINE = 64 * 1024  # bytes of one handshake or report line
READY_TIMEOUT_S = 60.0  # a cold start imports numpy, cantools and the model
STOP_TIMEOUT_S = 10.0
OFFSET = 0.5  # of a period: the plant exchanges this long before each runtime deadline
MAX_CPUS = 4096


@dataclass(frozen=True)
class PlantSetup:
    """What the plant child runs. Times in plant (loop) seconds unless named ``wall``."""

    channel: str  # the unix bus directory
    Ts: float  # the runtime's period: one exchange per period
    rate_hz: float  # runtime cycles per wall second: loop time runs Ts * rate_hz times wall time
    horizon_s: float  # the last exchange at or before this plant time
    step_s: float = 0.5  # RK4 step
    load_steps: tuple[tuple[float, float], ...] = ()  # (plant time s, header demand step kpph)
    fifo_priority: int | None = None  # SCHED_FIFO for the child (None: the scheduler it starts with)
    affinity: tuple[int, ...] | None = None  # CPUs for the child (None: any)

    def to_line(self) -> bytes:
        return json.dumps(asdict(self)).encode() + b"\n"

    @classmethod
    def from_line(cls, line: bytes) -> "PlantSetup":
        """The setup in one handshake line; ConfigurationError names the field that is wrong."""
        data = _json_line(line, "setup")
        if not isinstance(data, dict) or set(data) != set(cls.__dataclass_fields__):
            raise ConfigurationError("setup", f"an object with exactly {sorted(cls.__dataclass_fields__)}")
        if not isinstance(data["channel"], str) or not data["channel"]:
            raise ConfigurationError("setup.channel", "a non-empty directory path")
        for name in ("Ts", "rate_hz", "horizon_s", "step_s"):
            value = data[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1e9:
                raise ConfigurationError(f"setup.{name}", f"a number in (0, 1e9), got {value!r}")
        steps = data["load_steps"]
        if not isinstance(steps, list) or len(steps) > 64 or not all(
                isinstance(s, list) and len(s) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            for v in s) for s in steps):
            raise ConfigurationError("setup.load_steps", "at most 64 [time_s, kpph] pairs")
        priority = data["fifo_priority"]
        if priority is not None and (not _is_int(priority) or not 1 <= priority <= 99):
            raise ConfigurationError("setup.fifo_priority", f"null or an integer 1..99, got {priority!r}")
        cpus = data["affinity"]
        if cpus is not None and (not isinstance(cpus, list) or not 0 < len(cpus) <= MAX_CPUS
                                 or not all(_is_int(c) and 0 <= c < MAX_CPUS for c in cpus)):
            raise ConfigurationError("setup.affinity", f"null or 1..{MAX_CPUS} CPU numbers below {MAX_CPUS}")
        return cls(data["channel"], float(data["Ts"]), float(data["rate_hz"]), float(data["horizon_s"]),
                   float(data["step_s"]), tuple((float(t), float(d)) for t, d in steps),
                   priority, tuple(cpus) if cpus is not None else None)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _json_line(line: bytes, name: str):
    if len(line) >= MAX_LINE or not line.endswith(b"\n"):
        raise ConfigurationError(name, f"one line of fewer than {MAX_LINE} bytes")
    try:
        return json.loads(line)
    except ValueError as exc:
        raise ConfigurationError(name, f"not JSON: {exc}") from None


def _epoch_line(line: bytes) -> int:
    text = line.strip()
    if len(line) > 32 or not text.isdigit():
        raise ConfigurationError("epoch_ns", f"a non-negative integer line, got {line[:32]!r}")
    return int(text)


# --- the child --------------------------------------------------------------------------------


def run_child(stdin: IO[bytes], stdout: IO[bytes]) -> int:
    """The plant program: handshake, run, report (exit status 0, or 1 if the plant failed)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    setup = PlantSetup.from_line(stdin.readline(MAX_LINE))
    bus = UnixDatagramBus(channel=setup.channel)
    errors: list[str] = []
    plant = times = granted = None
    try:
        scenario = Scenario(tuple(LoadStep(t, d) for t, d in setup.load_steps))
        db = load_database()
        plant = TimedPlantNode(bus, db, scenario=scenario, step_s=setup.step_s)
        twin = twin_of(db, scenario, setup.step_s)
        _say(stdout, b"ready\n")
        line = stdin.readline(64)
        if not line:  # the parent went away before the start
            return 1
        clock = WallClock(time_scale=setup.Ts * setup.rate_hz, epoch_ns=_epoch_line(line))
        # The garbage collector paused: a collection stalls an exchange by milliseconds at 1 kHz.
        settings = RealtimeSettings(fifo_priority=setup.fifo_priority, affinity=setup.affinity, gc_disable=True)
        with realtime(settings) as granted:
            times = serve(plant, clock, setup.Ts, OFFSET * setup.Ts, setup.horizon_s, stop, twin)
    except Exception as exc:  # reported to the parent, never swallowed
        errors.append(f"{type(exc).__name__}: {exc}")
    finally:
        bus.shutdown()
        report = _child_report(plant, bus, errors, times, setup, granted)
        _say(stdout, json.dumps(report).encode() + b"\n")
        # The report is out; a stop asked for now (the parent's, racing a plant that reached
        # its horizon) must not kill the exit: finalization restores the default handlers.
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
    return 1 if errors else 0


def _child_report(plant, bus, errors: list[str], times: ExchangeTimes | None, setup: PlantSetup,
                  granted: RealtimeReport | None) -> dict:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "exchange_timing": times.summary(setup.Ts, OFFSET * setup.Ts, OFFSET / setup.rate_hz) if times else None,
        "refusals": granted.refusals if granted else [],
        "pid": os.getpid(),
        "exchanges": len(plant.history_t) if plant is not None else 0,
        "plant_time_s": plant.t if plant is not None else 0.0,
        "counters": asdict(plant.counters()) if plant is not None else None,
        "bus": asdict(bus.counters()),
        "queue_datagrams": bus.queue_datagrams,
        # What was in force while it ran (read back inside the settings, undone by now).
        "scheduler": granted.scheduler.value if granted else "%s %d" % current_scheduler(),
        "affinity": granted.affinity.value if granted else sorted(os.sched_getaffinity(0)),
        "cpu_s": round(ru.ru_utime + ru.ru_stime, 3),
        "errors": errors,
    }


def _say(stdout: IO[bytes], line: bytes) -> None:
    try:
        stdout.write(line)
        stdout.flush()
    except BrokenPipeError:  # the parent is gone: nobody to tell
        pass


# --- the parent's handle ----------------------------------------------------------------------


class PlantProcess:
    """The plant child of one drill: :meth:`start` (returns once it is ready), :meth:`go` (the
    epoch), :meth:`finish` (stopped, waited for, its report)."""

    where = "process"

    def __init__(self, setup: PlantSetup, stderr_path: Path):
        self.setup = setup
        self.stderr_path = stderr_path
        self.proc: subprocess.Popen | None = None
        self._report: dict | None = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def start(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Spawn the child (guarded: it dies with this process) and wait for its ``ready``."""
        with open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen(guarded([sys.executable, "-m", "fieldloop.timing_plant"]),
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err)
        self.proc.stdin.write(self.setup.to_line())
        self.proc.stdin.flush()
        line = self._line(timeout_s)
        if line != b"ready\n":
            self.finish()
            raise RuntimeError(f"the plant process did not start: {line[:200]!r}; {self._stderr_tail()}")

    def go(self, epoch_ns: int) -> None:
        """Loop time 0 is ``epoch_ns`` on ``time.monotonic_ns()``."""
        self.proc.stdin.write(f"{epoch_ns}\n".encode())
        self.proc.stdin.flush()

    def finish(self, timeout_s: float = STOP_TIMEOUT_S) -> dict:
        """Stop the child (SIGTERM; SIGKILL after ``timeout_s``), wait for it, and return its
        report with ``exit_code`` and ``alive_after`` (False: no process is left); once."""
        if self._report is not None:
            return self._report
        proc = self.proc
        if proc is None:
            return {"errors": ["the plant process was never started"], "exit_code": None, "alive_after": False}
        try:
            proc.stdin.close()  # a child still waiting for its epoch reads the end and leaves
        except OSError:
            pass
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
        report = None
        tail = proc.stdout.read(MAX_LINE).splitlines()
        if tail and tail[-1].startswith(b"{"):
            try:
                report = _json_line(tail[-1] + b"\n", "report")
            except ConfigurationError:
                report = None
        proc.stdout.close()
        if not isinstance(report, dict):
            report = {"errors": [f"the plant process left no report (exit {proc.returncode}); {self._stderr_tail()}"]}
        self._report = dict(report, exit_code=proc.returncode, alive_after=proc.poll() is None)
        return self._report

    def _line(self, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([self.proc.stdout], [], [], remaining)
            if ready:
                return self.proc.stdout.readline(MAX_LINE)
        return b""

    def _stderr_tail(self) -> str:
        try:
            text = self.stderr_path.read_bytes()[-1000:].decode(errors="replace").strip()
        except OSError:
            return "no stderr"
        return f"stderr: {text}" if text else "no stderr"


if __name__ == "__main__":
    sys.exit(run_child(sys.stdin.buffer, sys.stdout.buffer))
