"""The timing drill (``fieldloop drill timing``): how close the real runtime runs to its deadlines
in wall time.

The drill runs the same code as ``fieldloop hil --clock wall``: :class:`runtime.runtime.Runtime`
(the executor on a :class:`runtime.clock.WallClock`: absolute deadlines on ``time.monotonic_ns``,
optional final spin; the supervisor and the CAN adapter) against the boiler plant node
(:mod:`simplant.node`) free-running on its own clock
(:meth:`~simplant.plant_node.PlantBusNode.run_wall`), both clocks on one epoch, the plant
sampling half a period before each runtime deadline, the first deadline's included
(:func:`fieldloop.plant_timing.serve`).
Plant time is scaled so that one controller period (Ts = 6 s for ``examples/boiler_pi.json``)
takes ``1 / rate`` wall seconds. The scenario is the main job's: a 30 kpph header load step at
plant minute 10.

Where the plant runs (``DrillConfig.plant_process``):

- **its own process** (the default, :class:`ProcessPlant`): a child started through
  :mod:`fieldloop.child_guard` (:mod:`fieldloop.timing_plant`), over a unix datagram bus
  (:mod:`fieldloop.unix_bus`) in a temporary directory. The runtime's process runs nothing
  but the runtime: receiving is a non-blocking ``recv`` in the cycle's own thread, so no
  other thread takes the interpreter lock. This is how the runtime is deployed (``fieldloop
  run``, the plant elsewhere), at every rate: an in-process plant holds the interpreter lock
  while it computes an exchange (hundreds of us; a waiting thread gets the lock when the
  holder blocks or after the 5 ms switch interval), which a runtime wake-up then waits for,
  at 100 Hz as at 1 kHz, only less often.
- **a thread of the runtime's process** (``--plant-thread``, :class:`ThreadPlant`), over
  python-can ``virtual``: kept to measure what sharing the interpreter costs.

The real-time settings (:mod:`runtime.realtime`) apply to the runtime's thread. The plant
process stands in for physics, which is never late, so it follows them one notch down
(:func:`plant_settings`): SCHED_FIFO one priority below a SCHED_FIFO runtime, pinned to the
CPUs a pinned runtime leaves; a runtime with neither leaves the plant as it starts
(SCHED_OTHER). A late plant made the runtime's inputs time out and its loops fall back and
switch back, the costliest cycles of all: the drill measured the plant. The in-thread plant
keeps the defaults (it exists before the settings). PM QoS is system-wide, the garbage
collector per process (the plant process pauses its own).

The first :data:`WARM_UP_CYCLES` deadlines are the warm-up (:mod:`fieldloop.timing_cycles`):
the runtime's start, reported apart; every other figure is over the ``cycles`` after it.

The JSON report (``--json`` prints it; always written to ``OUT/drill.json``) has the keys of
:data:`REPORT_KEYS`; times in microseconds:

- ``format`` ("fieldloop.drill.timing/1"), ``rate_hz``, ``period_us``, ``time_scale``,
  ``cycles_planned``, ``cycles`` (measured: executed after the warm-up), ``spin_us``,
  ``gc_in_loop``, ``wall_time_s`` (the whole run), ``plant_time_s``, ``coeffs_sha256``
- ``lateness_us``: ``p50``, ``p99``, ``p99_9``, ``max``, ``mean``, ``min`` (wake-up after the
  deadline, per measured cycle)
- ``compute_us``, ``io_us``, ``cycle_us`` (compute + I/O): ``p50``, ``p99``, ``max``
- ``overrun_policy``: ``policy``, ``overruns``, ``ran_late`` (overruns followed by an immediate
  late cycle), ``skipped_after`` (overruns after which deadlines were dropped),
  ``skipped_deadlines``
- ``overruns``: each measured overrun (the first 100), with ``k``, ``lateness_us``,
  ``compute_us``, ``io_us``, ``finished_us``, ``mode_change``, ``after_skip``, ``events``, the
  cycle thread's ``cpu_us``, ``away_us``, ``faults`` and ``switches`` in it
  (:mod:`fieldloop.cycle_probe`) and a ``cause`` (:func:`fieldloop.timing_cycles.overrun_rows`)
- ``warm_up``: ``cycles`` (planned), ``executed``, ``overruns``, ``skipped_deadlines``,
  ``first_cycle_us`` (``lateness``, ``compute``, ``io`` of the runtime's first cycle)
- ``realtime``: per setting (``pm_qos``, ``scheduler``, ``affinity``, ``timer_slack``, ``gc``)
  ``requested``, ``granted``, ``value`` (read back), ``detail``; ``refusals`` lists what was
  asked for and not granted
- ``load``: ``enabled``, ``cpu``, ``pinned``, ``detail``
- ``plant``: ``where`` ("process" or "thread"), ``pid``, ``runtime_pid``, ``interface``
  ("unix" or "virtual"), ``channel``, ``exchanges``, ``frames_tx``, ``frames_rx``,
  ``integrity_errors``, ``plant_time_s``, ``exchange_timing`` (each exchange's start lateness and
  duration, and those whose frames came after their deadline:
  :meth:`fieldloop.plant_timing.ExchangeTimes.summary`), and for the process: ``cpu_s``,
  ``scheduler`` and ``affinity`` (in force while it ran), ``refusals``, ``queue_datagrams``
  (``net.unix.max_dgram_qlen``), ``bus`` (both sides' :class:`fieldloop.unix_bus.UnixBusCounters`),
  ``exit_code``; ``alive_after`` (False: the plant's process or thread is gone)
- ``runtime``: ``fallback_cycles`` (measured), ``integrity_errors``, ``frames_tx``, ``frames_rx``,
  ``plant_errors``, ``gc_collections`` (per generation, during the whole run)
- ``machine``: ``cpu_model``, ``cpus``, ``kernel``, ``python``; and, as % of all CPUs during
  the loop, ``busy_pct`` (everything), ``own_pct`` (the runtime and the plant, thread or process),
  ``load_pct`` (the ``--load`` child), ``other_pct`` (the rest: other processes, the "idle
  machine" check), ``steal_pct`` (the hypervisor ran something else)
- ``files``: ``report_json``, ``histogram_png``, ``cycles_csv``
"""

from __future__ import annotations

import gc
import os
import platform
import resource
import select
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import can
import numpy as np

from fieldloop.cycle_probe import ThreadProbe
from fieldloop.plant_timing import SHORT_KEYS, TimedPlantNode, distribution_us, serve, twin_of
from fieldloop.timing_cycles import Window, overrun_rows, policy_actions
from fieldloop.timing_plant import OFFSET, PlantProcess, PlantSetup
from fieldloop.unix_bus import UnixDatagramBus
from runtime.clock import WallClock
from runtime.executor import OverrunPolicy
from runtime.modes import LoopMode
from runtime.realtime import RealtimeSettings, realtime
from runtime.runtime import Runtime
from simplant.node import LoadStep, Scenario

REPORT_FORMAT = "fieldloop.drill.timing/1"
REPORT_KEYS = (
    "format", "rate_hz", "period_us", "time_scale", "cycles_planned", "cycles", "spin_us",
    "gc_in_loop", "wall_time_s", "plant_time_s", "coeffs_sha256", "lateness_us", "compute_us",
    "io_us", "cycle_us", "overrun_policy", "overruns", "warm_up", "realtime", "load", "plant", "runtime",
    "machine", "files",
)
QUICK_CYCLES = 300
DEFAULT_COEFFS = "examples/boiler_pi.json"
LOAD_GRACE_S = 2.0
EPOCH_LEAD_S = 0.2  # wall time from the start signal to loop time 0: the plant is waiting by then
# The runtime's start (takeover from the actuators' feedback: several times a cycle's cost) and
# the few executions after which the interpreter has specialized the cycle's code.
WARM_UP_CYCLES = 10
PEERS_FIXED_S = 1e6  # the runtime side's peer-list refresh, s: never, in a drill's lifetime


@dataclass(frozen=True)
class DrillConfig:
    rate_hz: float = 100.0
    cycles: int = 3000
    spin_s: float = 0.0
    overrun_policy: str = "skip"
    gc_in_loop: bool = False  # True: leave the cyclic GC enabled inside the loop
    load: bool = False
    load_cpu: int | None = None  # None: a CPU outside the runtime's affinity (the last one)
    load_step_kpph: float = 30.0
    load_step_minute: float = 10.0
    plant_step_s: float | None = None  # None: plant_step_for(rate_hz)
    timeout_cycles: int = 3
    channel: str = "fieldloop-drill"  # the in-thread plant's virtual channel
    plant_process: bool = True  # False: the plant on a thread of the runtime's process
    warm_up_cycles: int = WARM_UP_CYCLES  # run before the measured cycles, reported apart (timing_cycles)
    plant_follows_realtime: bool = True  # the plant process's scheduling follows the runtime's (plant_settings)
    probe: bool = True  # the cycle thread's CPU time, faults and switches per cycle (fieldloop.cycle_probe)
    realtime: RealtimeSettings = field(default_factory=RealtimeSettings)  # gc_disable: see gc_in_loop


FAST_RATE_HZ = 500.0  # from here up the plant's exchange must fit half a period of 1 ms or less


def plant_step_for(rate_hz: float) -> float:
    """The plant's default RK4 step, plant s: 0.5 (12 steps per 6 s exchange), or 2 from
    :data:`FAST_RATE_HZ` up, where 12 numpy RK4 steps (about 0.3 ms) would fill the half period
    the plant is given before each deadline (BENCHMARKS.md, timing drill)."""
    return 2.0 if rate_hz >= FAST_RATE_HZ else 0.5


def _plant_step(config: DrillConfig) -> float:
    return config.plant_step_s if config.plant_step_s is not None else plant_step_for(config.rate_hz)


def machine_info() -> dict:
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu_model": model, "cpus": os.cpu_count(), "kernel": platform.release(),
            "python": platform.python_version()}


def cpu_times() -> tuple[int, int, int] | None:
    """(busy, steal, total) jiffies summed over all CPUs, from /proc/stat (None where unavailable).
    Steal is time the hypervisor ran something else while this guest wanted the CPU."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    fields += [0] * (8 - len(fields))
    idle = fields[3] + fields[4]  # idle + iowait
    steal = fields[7]
    total = sum(fields[:8])  # guest time is already inside user
    return total - idle - steal, steal, total


def _pct(jiffies: float, before, after) -> float | None:
    if before is None or after is None or after[2] == before[2]:
        return None
    return round(100.0 * jiffies / (after[2] - before[2]), 1)


def busy_pct(before, after) -> float | None:
    """Share of all CPUs busy between two :func:`cpu_times` samples, %."""
    return None if before is None or after is None else _pct(after[0] - before[0], before, after)


def cpu_share_pct(cpu_seconds: float, before, after) -> float | None:
    """``cpu_seconds`` as a share of all CPUs' time between two :func:`cpu_times` samples, %."""
    return _pct(cpu_seconds * os.sysconf("SC_CLK_TCK"), before, after)


def machine_load(busy0, busy1, own_s: float, load_s: float = 0.0) -> dict:
    """As % of all CPUs between two :func:`cpu_times` samples: everything busy, this process,
    the --load child, the rest (other processes on the machine: the "idle machine" check), and
    the hypervisor's steal."""
    busy, own = busy_pct(busy0, busy1), cpu_share_pct(own_s, busy0, busy1)
    load = cpu_share_pct(load_s, busy0, busy1) if load_s else 0.0
    other = None if busy is None or own is None else round(max(busy - own - (load or 0.0), 0.0), 1)
    steal = None if busy0 is None or busy1 is None else _pct(busy1[1] - busy0[1], busy0, busy1)
    return {"busy_pct": busy, "own_pct": own, "load_pct": load, "other_pct": other, "steal_pct": steal}


def process_cpu_s(pid: int) -> float:
    """CPU time (user + system) process ``pid`` has used so far, s (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def _self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


# --- CPU load on the other core --------------------------------------------------------------

_LOAD_CODE = r"""
import os, sys, time
cpu, seconds = int(sys.argv[1]), float(sys.argv[2])
try:
    os.sched_setaffinity(0, {cpu})
    pinned = ",".join(map(str, sorted(os.sched_getaffinity(0))))
except OSError as exc:
    pinned = "refused:" + str(exc).replace(" ", "_")
print("ready", pinned, flush=True)
end = time.monotonic() + seconds
x = 0
while time.monotonic() < end:
    for _ in range(20000):
        x += 1
"""


class CpuLoad:
    """A busy-loop subprocess pinned to one CPU; exits by itself after ``seconds``, killed on exit."""

    def __init__(self, cpu: int, seconds: float):
        self.cpu, self.seconds = cpu, seconds
        self.proc: subprocess.Popen | None = None
        self.pinned: list[int] | None = None
        self.detail = ""

    def __enter__(self) -> "CpuLoad":
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _LOAD_CODE, str(self.cpu), f"{self.seconds:.3f}"],
            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
        )
        ready, _, _ = select.select([self.proc.stdout], [], [], 10.0)
        line = self.proc.stdout.readline().split() if ready else []
        if len(line) == 2 and line[0] == "ready" and not line[1].startswith("refused"):
            self.pinned = [int(c) for c in line[1].split(",")]
            self.detail = (f"busy loop pid {self.proc.pid} on CPU {line[1]}, "
                           f"exits by itself after {self.seconds:.1f} s")
        else:
            self.detail = f"busy loop pid {self.proc.pid}, pinning not confirmed: {' '.join(line) or 'no answer'}"
        return self

    def cpu_seconds(self) -> float:
        """CPU time the load process has used so far (0 if it is gone)."""
        return process_cpu_s(self.proc.pid) if self.proc is not None else 0.0

    def __exit__(self, *exc) -> None:
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait(timeout=10)
            self.proc.stdout.close()


def _load_cpu(config: DrillConfig, affinity) -> int:
    allowed = sorted(os.sched_getaffinity(0))
    if config.load_cpu is not None:
        return config.load_cpu
    others = [c for c in allowed if affinity is None or c not in affinity]
    return (others or allowed)[-1]


# --- the plant: a thread of this process, or a process of its own ---------------------------


class ThreadPlant:
    """The plant node on a thread of the runtime's process, over python-can ``virtual``. The
    thread exists before the real-time settings, so it keeps the defaults; it shares the
    runtime's interpreter lock (the comparison the process plant is measured against)."""

    where = "thread"

    def __init__(self, db, scenario: Scenario, config: DrillConfig, Ts: float, horizon_s: float):
        self.channel = config.channel
        self.bus = can.Bus(interface="virtual", channel=config.channel)
        self.node = TimedPlantNode(self.bus, db, scenario=scenario, step_s=_plant_step(config))
        self.twin = twin_of(db, scenario, _plant_step(config))
        self.times = None
        self.pid = os.getpid()
        self._scale = Ts * config.rate_hz
        self._Ts, self._horizon = Ts, horizon_s
        self._clock: WallClock | None = None
        self._start, self._stop = threading.Event(), threading.Event()
        self._errors: list[str] = []
        self._thread = threading.Thread(target=self._loop, name="plant", daemon=True)

    def open_runtime_bus(self) -> can.BusABC:
        return can.Bus(interface="virtual", channel=self.channel)

    def start(self) -> None:
        self._thread.start()

    def go(self, epoch_ns: int) -> None:
        self._clock = WallClock(time_scale=self._scale, epoch_ns=epoch_ns)
        self._start.set()

    def cpu_seconds(self) -> float:
        return 0.0  # inside this process's own

    def finish(self) -> dict:
        self._stop.set()
        self._start.set()
        self._thread.join(timeout=30)
        self.bus.shutdown()
        offset = OFFSET * self._Ts
        timing = self.times.summary(self._Ts, offset, offset / self._scale) if self.times else None
        return {"pid": self.pid, "exchanges": len(self.node.history_t), "plant_time_s": self.node.t,
                "counters": asdict(self.node.counters()), "bus": None, "errors": self._errors,
                "exit_code": None, "alive_after": self._thread.is_alive(), "exchange_timing": timing}

    def _loop(self) -> None:
        """Free-running on the shared epoch; waits on ``stop`` so it never hangs."""
        self._start.wait()
        if self._clock is None:
            return
        try:
            self.times = serve(self.node, self._clock, self._Ts, OFFSET * self._Ts, self._horizon, self._stop,
                               self.twin)
        except Exception as exc:  # reported, never swallowed: the runtime then sees a silent plant
            self._errors.append(f"{type(exc).__name__}: {exc}")


class ProcessPlant:
    """The plant node in a child process (:mod:`fieldloop.timing_plant`), over a unix datagram
    bus in a temporary directory: nothing of the plant runs in the runtime's interpreter."""

    where = "process"

    def __init__(self, scenario: Scenario, config: DrillConfig, Ts: float, horizon_s: float):
        self.directory = Path(tempfile.mkdtemp(prefix="fieldloop-drill-"))
        self.channel = str(self.directory / "bus")
        priority, cpus = plant_settings(config)
        setup = PlantSetup(self.channel, Ts, config.rate_hz, horizon_s, _plant_step(config),
                           tuple((s.time_s, s.delta_kpph) for s in scenario.load_steps), priority, cpus)
        self.child = PlantProcess(setup, self.directory / "plant.stderr")
        self.runtime_bus: UnixDatagramBus | None = None

    @property
    def pid(self) -> int | None:
        return self.child.pid

    def open_runtime_bus(self) -> can.BusABC:
        # The plant's socket is bound and stays: the peer list is read here, once, and never
        # on the cycle thread (a send that finds the peer gone still re-reads it).
        self.runtime_bus = UnixDatagramBus(channel=self.channel, refresh_s=PEERS_FIXED_S)
        self.runtime_bus.refresh_peers()
        return self.runtime_bus

    def start(self) -> None:
        self.child.start()

    def go(self, epoch_ns: int) -> None:
        self.child.go(epoch_ns)

    def cpu_seconds(self) -> float:
        return process_cpu_s(self.child.pid) if self.child.pid is not None else 0.0

    def finish(self) -> dict:
        try:
            report = self.child.finish()
        finally:
            shutil.rmtree(self.directory, ignore_errors=True)
        runtime_side = asdict(self.runtime_bus.counters()) if self.runtime_bus is not None else None
        return dict(report, bus=dict(plant_side=report.get("bus"), runtime_side=runtime_side))


def plant_settings(config: DrillConfig) -> tuple[int | None, tuple[int, ...] | None]:
    """The plant process's SCHED_FIFO priority and CPUs (None: left as it starts).

    The plant stands in for physics, which is never late; a plant process that is (starved by
    other processes, or preempted where the pinned runtime wakes) makes the runtime's inputs
    time out and its loops fall back, and the drill would measure the plant. So with
    ``plant_follows_realtime``: under a SCHED_FIFO runtime the plant runs SCHED_FIFO one priority
    below it (none below 1: then SCHED_OTHER), and with the runtime pinned the plant is pinned to
    the other CPUs, if any."""
    rt = config.realtime
    if not config.plant_follows_realtime:
        return None, None
    # One below; a runtime at the lowest FIFO priority (1) leaves the plant SCHED_OTHER, as an
    # equal priority on a shared CPU could delay the runtime's wake-up behind a plant exchange.
    priority = rt.fifo_priority - 1 if rt.fifo_priority is not None and rt.fifo_priority > 1 else None
    others = sorted(set(os.sched_getaffinity(0)) - set(rt.affinity)) if rt.affinity is not None else []
    return priority, (tuple(others) if others else None)


# --- the drill ----------------------------------------------------------------------------------


@dataclass
class DrillResult:
    report: dict
    log: object  # runtime.record.CycleLog


def run_drill(coeffs, db, config: DrillConfig) -> DrillResult:
    """Run the wall-time drill; return the report (without ``files``) and the cycle log."""
    settings = config.realtime
    settings = RealtimeSettings(  # the drill's gc choice is the runtime's own loop setting
        settings.pm_qos_us, settings.fifo_priority, settings.affinity, settings.timer_slack_ns,
        gc_disable=not config.gc_in_loop,
    )
    policy = OverrunPolicy(config.overrun_policy)
    n = int(config.cycles)
    if n < 1:
        raise ValueError(f"cycles must be >= 1, got {n}")
    Ts = coeffs.Ts
    scale = Ts * config.rate_hz  # loop seconds per wall second
    scenario = Scenario((LoadStep(config.load_step_minute * 60.0, config.load_step_kpph),))

    warm = config.warm_up_cycles
    total = warm + n
    if config.plant_process:
        plant = ProcessPlant(scenario, config, Ts, total * Ts)
    else:
        plant = ThreadPlant(db, scenario, config, Ts, total * Ts)
    runtime_bus = None
    load = None
    plant_report: dict = {}
    try:
        plant.start()  # before the runtime's real-time settings (the plant sets its own: plant_settings)
        runtime_bus = plant.open_runtime_bus()
        runtime = Runtime(runtime_bus, db, {"main": coeffs}, total, timeout_cycles=config.timeout_cycles)
        probe = ThreadProbe(total) if config.probe else None
        load_info = {"enabled": False, "cpu": None, "pinned": None, "detail": "no load"}
        if config.load:
            cpu = _load_cpu(config, settings.affinity)
            load = CpuLoad(cpu, total / config.rate_hz + LOAD_GRACE_S).__enter__()
            load_info = {"enabled": True, "cpu": cpu, "pinned": load.pinned, "detail": load.detail}
        with realtime(settings) as granted:
            epoch = time.monotonic_ns() + int(EPOCH_LEAD_S * 1e9)  # the plant ready before t = 0
            plant.go(epoch)
            clock = WallClock(time_scale=scale, spin_s=config.spin_s, epoch_ns=epoch)
            busy0, self0, load0 = cpu_times(), _self_cpu_s() + plant.cpu_seconds(), _cpu_s(load)
            gc0 = [g["collections"] for g in gc.get_stats()]
            stats = runtime.run(clock, policy=policy, disable_gc=not config.gc_in_loop, probe=probe)
            gc1 = [g["collections"] for g in gc.get_stats()]
            busy1, self1, load1 = cpu_times(), _self_cpu_s() + plant.cpu_seconds(), _cpu_s(load)
    finally:
        if load is not None:
            load.__exit__(None, None, None)
        if runtime_bus is not None:
            runtime_bus.shutdown()
        plant_report = plant.finish()

    log = runtime.log
    window = Window(log, warm)
    rt = runtime.io.counters()
    pl = plant_report.get("counters") or {}
    period_s = 1.0 / config.rate_hz
    report = {
        "format": REPORT_FORMAT,
        "rate_hz": config.rate_hz,
        "period_us": round(1e6 / config.rate_hz, 3),
        "time_scale": scale,
        "cycles_planned": n,
        "cycles": len(window.column("k")),
        "spin_us": round(config.spin_s * 1e6, 3),
        "gc_in_loop": config.gc_in_loop,
        "wall_time_s": round(stats.wall_time_s, 6),
        "plant_time_s": float(log.view("t")[-1]) if log.rows else 0.0,
        "coeffs_sha256": coeffs.sha256,
        "lateness_us": distribution_us(window.column("lateness")),
        "compute_us": distribution_us(window.column("compute"), SHORT_KEYS),
        "io_us": distribution_us(window.column("io"), SHORT_KEYS),
        "cycle_us": distribution_us(window.column("compute") + window.column("io"), SHORT_KEYS),
        "overrun_policy": policy_actions(window, policy.value, n),
        "overruns": overrun_rows(window, runtime.supervisor.events, period_s, probe),
        "warm_up": _warm_up_section(window),
        "realtime": dict(granted.as_dict(), refusals=granted.refusals),
        "load": load_info,
        "plant": _plant_section(plant, plant_report, _plant_step(config)),
        "runtime": {
            "fallback_cycles": int(np.any(window.column("mode") == LoopMode.FALLBACK, axis=1).sum()),
            "integrity_errors": rt.integrity_errors + pl.get("integrity_errors", 0),
            "frames_tx": rt.frames_tx,
            "frames_rx": rt.frames_rx,
            "plant_errors": list(plant_report.get("errors", [])),
            # Collections per generation during the loop (the executor's own collect before
            # the loop included when the gc is disabled in the loop).
            "gc_collections": [b - a for a, b in zip(gc0, gc1)],
        },
        "machine": dict(machine_info(), **machine_load(busy0, busy1, self1 - self0, load1 - load0)),
    }
    return DrillResult(report, log)


def _plant_section(plant, child: dict, step_s: float) -> dict:
    """Where the plant ran, with which RK4 step (plant s), and what it did (``plant`` in the report)."""
    counters = child.get("counters") or {}
    return {
        "where": plant.where, "step_s": step_s, "pid": child.get("pid", plant.pid), "runtime_pid": os.getpid(),
        "interface": "unix" if plant.where == "process" else "virtual", "channel": plant.channel,
        "exchanges": child.get("exchanges", 0), "frames_tx": counters.get("frames_tx", 0),
        "frames_rx": counters.get("frames_rx", 0), "integrity_errors": counters.get("integrity_errors", 0),
        "plant_time_s": child.get("plant_time_s", 0.0), "cpu_s": child.get("cpu_s"),
        "scheduler": child.get("scheduler"), "affinity": child.get("affinity"), "refusals": child.get("refusals", []),
        "queue_datagrams": child.get("queue_datagrams"), "bus": child.get("bus"),
        "exit_code": child.get("exit_code"), "alive_after": bool(child.get("alive_after", False)),
        "exchange_timing": child.get("exchange_timing"),
    }


def _cpu_s(load: "CpuLoad | None") -> float:
    return load.cpu_seconds() if load is not None else 0.0


def _warm_up_section(window: Window) -> dict:
    """The warm-up's cycles (``warm_up`` in the report): planned, executed, their overruns and
    the first cycle's lateness, compute and I/O, us (the runtime's start)."""
    k = window.warm_up_column("k")
    first = {name: round(float(window.warm_up_column(name)[0]) * 1e6, 1) if len(k) else None
             for name in ("lateness", "compute", "io")}
    return {"cycles": window.warm_up, "executed": int(len(k)),
            "overruns": int(window.warm_up_column("overrun").sum()),
            "skipped_deadlines": int(window.warm_up - len(k)), "first_cycle_us": first}


def plot_lateness(log, path: str | Path, title: str) -> None:
    """Histogram of lateness (log-spaced bins, log x, log counts) with p50/p99/p99.9 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    late = np.maximum(log.view("lateness") * 1e6, 0.01)  # us; a spin can land on 0
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if late.size:
        lo, hi = max(late.min(), 0.01), max(late.max(), late.min() * 1.01, 0.02)
        bins = np.geomspace(lo, hi * 1.01, 80)
        ax.hist(late, bins=bins, color="#3060a0")
        for q, style in ((50, "-"), (99, "--"), (99.9, ":")):
            v = float(np.percentile(late, q))
            ax.axvline(v, color="#c03020", linestyle=style, label=f"p{q:g} {v:.1f} us")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("lateness of the wake-up after the deadline, us (log)")
    ax.set_ylabel("cycles (log)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.25)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
