"""``fieldloop drill timing``: how close the real runtime runs to its deadlines in wall time.

The drill runs the same code as ``fieldloop hil --clock wall``: :class:`runtime.runtime.Runtime`
(the executor on a :class:`runtime.clock.WallClock`: absolute deadlines on ``time.monotonic_ns``,
optional final spin; the supervisor and the CAN adapter) on a python-can ``virtual`` bus,
against the boiler plant node (:mod:`simplant.node`) on its own thread and clock
(:meth:`~simplant.plant_node.PlantBusNode.run_wall`), both clocks on one epoch, the plant
sampling half a period before each runtime deadline.
Plant time is scaled so that one controller period (Ts = 6 s for ``examples/boiler_pi.json``)
takes ``1 / rate`` wall seconds. The scenario is the main job's: a 30 kpph header load step at
plant minute 10.

The real-time settings (:mod:`runtime.realtime`) apply to the runtime's thread only: the plant
thread is created before them and stays SCHED_OTHER, unpinned, with the default timer slack.
PM QoS is system-wide, the garbage collector per process.

The JSON report (``--json`` prints it; always written to ``OUT/drill.json``) has the keys of
:data:`REPORT_KEYS`; times in microseconds:

- ``format`` ("fieldloop.drill.timing/1"), ``rate_hz``, ``period_us``, ``time_scale``,
  ``cycles_planned``, ``cycles`` (executed), ``spin_us``, ``gc_in_loop``, ``wall_time_s``,
  ``plant_time_s``, ``coeffs_sha256``
- ``lateness_us``: ``p50``, ``p99``, ``p99_9``, ``max``, ``mean``, ``min`` (wake-up after the
  deadline, per executed cycle)
- ``compute_us``, ``io_us``, ``cycle_us`` (compute + I/O): ``p50``, ``p99``, ``max``
- ``overrun_policy``: ``policy``, ``overruns``, ``ran_late`` (overruns followed by an immediate
  late cycle), ``skipped_after`` (overruns after which deadlines were dropped),
  ``skipped_deadlines``
- ``realtime``: per setting (``pm_qos``, ``scheduler``, ``affinity``, ``timer_slack``, ``gc``)
  ``requested``, ``granted``, ``value`` (read back), ``detail``; ``refusals`` lists what was
  asked for and not granted
- ``load``: ``enabled``, ``cpu``, ``pinned``, ``detail``
- ``runtime``: ``fallback_cycles``, ``integrity_errors``, ``frames_tx``, ``frames_rx``,
  ``plant_errors``, ``gc_collections`` (per generation, during the loop)
- ``machine``: ``cpu_model``, ``cpus``, ``kernel``, ``python``; and, as % of all CPUs during
  the loop, ``busy_pct`` (everything), ``own_pct`` (this process: runtime and plant threads),
  ``load_pct`` (the ``--load`` child), ``other_pct`` (the rest: other processes, the "idle
  machine" check), ``steal_pct`` (the hypervisor ran something else)
- ``files``: ``report_json``, ``histogram_png``, ``cycles_csv``
"""

from __future__ import annotations

import gc
import json
import os
import platform
import resource
import select
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import click
import numpy as np

from fieldloop.shipped import find_file
from runtime.clock import WallClock
from runtime.executor import OverrunPolicy
from runtime.modes import LoopMode
from runtime.realtime import RealtimeSettings, realtime
from runtime.runtime import Runtime
from simplant.node import LoadStep, PlantNode, Scenario

REPORT_FORMAT = "fieldloop.drill.timing/1"
REPORT_KEYS = (
    "format", "rate_hz", "period_us", "time_scale", "cycles_planned", "cycles", "spin_us",
    "gc_in_loop", "wall_time_s", "plant_time_s", "coeffs_sha256", "lateness_us", "compute_us",
    "io_us", "cycle_us", "overrun_policy", "realtime", "load", "runtime", "machine", "files",
)
PERCENTILE_KEYS = ("p50", "p99", "p99_9", "max", "mean", "min")
QUICK_CYCLES = 300
DEFAULT_COEFFS = "examples/boiler_pi.json"
LOAD_GRACE_S = 2.0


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
    plant_step_s: float = 0.5
    timeout_cycles: int = 3
    channel: str = "fieldloop-drill"
    realtime: RealtimeSettings = field(default_factory=RealtimeSettings)  # gc_disable: see gc_in_loop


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


def _self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def distribution_us(values_s: np.ndarray, keys=PERCENTILE_KEYS) -> dict:
    """Percentiles of a column of seconds, in us (numpy's linear interpolation)."""
    v = np.asarray(values_s, dtype=float) * 1e6
    if v.size == 0:
        return {k: None for k in keys}
    table = {"p50": lambda: np.percentile(v, 50), "p99": lambda: np.percentile(v, 99),
             "p99_9": lambda: np.percentile(v, 99.9), "max": v.max, "mean": v.mean, "min": v.min}
    return {k: round(float(table[k]()), 3) for k in keys}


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
        try:
            with open(f"/proc/{self.proc.pid}/stat", encoding="ascii") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError, AttributeError):
            return 0.0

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
    wall_s = n / config.rate_hz
    scenario = Scenario((LoadStep(config.load_step_minute * 60.0, config.load_step_kpph),))

    plant_bus = can.Bus(interface="virtual", channel=config.channel)
    runtime_bus = can.Bus(interface="virtual", channel=config.channel)
    load = None
    try:
        plant = PlantNode(plant_bus, db, scenario=scenario, step_s=config.plant_step_s)
        runtime = Runtime(runtime_bus, db, {"main": coeffs}, n, timeout_cycles=config.timeout_cycles)
        load_info = {"enabled": False, "cpu": None, "pinned": None, "detail": "no load"}
        if config.load:
            cpu = _load_cpu(config, settings.affinity)
            load = CpuLoad(cpu, wall_s + LOAD_GRACE_S).__enter__()
            load_info = {"enabled": True, "cpu": cpu, "pinned": load.pinned, "detail": load.detail}

        # The plant thread exists before the real-time settings, so it keeps the defaults.
        start, stop = threading.Event(), threading.Event()
        shared: dict = {}
        plant_errors: list[str] = []
        thread = threading.Thread(
            target=_plant_loop, args=(plant, shared, Ts, 0.5 * Ts, n * Ts, start, stop, plant_errors),
            name="plant", daemon=True,
        )
        thread.start()
        try:
            with realtime(settings) as granted:
                epoch = time.monotonic_ns() + 100_000_000  # both threads ready before t = 0
                shared["clock"] = WallClock(time_scale=scale, epoch_ns=epoch)
                plant.advance_to(0.0)
                start.set()
                clock = WallClock(time_scale=scale, spin_s=config.spin_s, epoch_ns=epoch)
                busy0, self0, load0 = cpu_times(), _self_cpu_s(), load.cpu_seconds() if load else 0.0
                gc0 = [g["collections"] for g in gc.get_stats()]
                stats = runtime.run(clock, policy=policy, disable_gc=not config.gc_in_loop)
                gc1 = [g["collections"] for g in gc.get_stats()]
                busy1, self1, load1 = cpu_times(), _self_cpu_s(), load.cpu_seconds() if load else 0.0
        finally:
            stop.set()
            start.set()
            thread.join(timeout=30)
    finally:
        if load is not None:
            load.__exit__(None, None, None)
        plant_bus.shutdown()
        runtime_bus.shutdown()

    log = runtime.log
    rt, pl = runtime.io.counters(), plant.counters()
    report = {
        "format": REPORT_FORMAT,
        "rate_hz": config.rate_hz,
        "period_us": round(1e6 / config.rate_hz, 3),
        "time_scale": scale,
        "cycles_planned": n,
        "cycles": stats.cycles,
        "spin_us": round(config.spin_s * 1e6, 3),
        "gc_in_loop": config.gc_in_loop,
        "wall_time_s": round(stats.wall_time_s, 6),
        "plant_time_s": float(log.view("t")[-1]) if log.rows else 0.0,
        "coeffs_sha256": coeffs.sha256,
        "lateness_us": distribution_us(log.view("lateness")),
        "compute_us": distribution_us(log.view("compute"), ("p50", "p99", "max")),
        "io_us": distribution_us(log.view("io"), ("p50", "p99", "max")),
        "cycle_us": distribution_us(log.view("compute") + log.view("io"), ("p50", "p99", "max")),
        "overrun_policy": _policy_actions(log, stats, policy.value),
        "realtime": dict(granted.as_dict(), refusals=granted.refusals),
        "load": load_info,
        "runtime": {
            "fallback_cycles": int(np.any(log.view("mode") == LoopMode.FALLBACK, axis=1).sum()),
            "integrity_errors": rt.integrity_errors + pl.integrity_errors,
            "frames_tx": rt.frames_tx,
            "frames_rx": rt.frames_rx,
            "plant_errors": plant_errors,
            # Collections per generation during the loop (the executor's own collect before
            # the loop included when the gc is disabled in the loop).
            "gc_collections": [b - a for a, b in zip(gc0, gc1)],
        },
        "machine": dict(machine_info(), **machine_load(busy0, busy1, self1 - self0, load1 - load0)),
    }
    return DrillResult(report, log)


def _plant_loop(plant, shared, period, offset, horizon, start, stop, errors) -> None:
    """The plant's own free-running loop on the shared epoch; waits on ``stop`` so it never hangs."""
    start.wait()
    clock = shared.get("clock")
    if clock is None:
        return
    try:
        plant.run_wall(clock, period, offset, horizon, stop)
    except Exception as exc:  # reported, never swallowed: the runtime then sees a silent plant
        errors.append(f"{type(exc).__name__}: {exc}")


def _policy_actions(log, stats, policy: str) -> dict:
    """What the overrun policy did, from the log: after each overrun, did the next executed
    cycle run at once (``late``) or were deadlines dropped (``skip``)."""
    k = log.view("k")
    ran_late = skipped_after = 0
    for r in np.flatnonzero(log.view("overrun")):
        if r + 1 < log.rows:
            if k[r + 1] == k[r] + 1:
                ran_late += 1
            else:
                skipped_after += 1
    return {"policy": policy, "overruns": stats.overruns, "ran_late": ran_late,
            "skipped_after": skipped_after, "skipped_deadlines": stats.skipped_deadlines}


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


# --- command line -------------------------------------------------------------------------------


@click.group()
def drill() -> None:
    """Drills of the runtime on this machine (timing)."""


@drill.command("timing")
@click.option("--coeffs", "coeffs_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help=f"Coefficient file [default: {DEFAULT_COEFFS}].")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0, min_open=True, max=10000), default=100.0,
              show_default=True, help="Cycles per wall second (one controller period Ts maps to 1/rate s).")
@click.option("--seconds", type=click.FloatRange(min=0, min_open=True, max=3600), default=30.0, show_default=True,
              help="Wall seconds to run (cycles = rate x seconds).")
@click.option("--spin", "spin_s", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Final busy-wait before each deadline, s (e.g. 0.0002).")
@click.option("--fifo", "fifo_priority", type=click.IntRange(1, 99), default=None,
              help="Run the runtime thread under SCHED_FIFO at this priority (refusal is reported).")
@click.option("--pm-qos/--no-pm-qos", default=False, show_default=True,
              help="Hold /dev/cpu_dma_latency at 0 us for the run (no deep idle states).")
@click.option("--affinity", "affinity_cpu", type=click.IntRange(min=0), default=None,
              help="Pin the runtime thread to this CPU.")
@click.option("--timer-slack", "timer_slack_ns", type=click.IntRange(min=1), default=None,
              help="Timer slack of the runtime thread, ns (default 50000; ignored under SCHED_FIFO).")
@click.option("--gc-in-loop", is_flag=True,
              help="Leave the garbage collector enabled inside the loop (default: collected before, "
                   "disabled during, as the runtime does in wall time).")
@click.option("--load", is_flag=True,
              help="Busy-loop subprocess pinned to the other CPU for the run (+2 s, then killed).")
@click.option("--overrun", "overrun_policy", type=click.Choice(["skip", "late"]), default="skip",
              show_default=True, help="What a cycle that misses the next deadline does.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("drill-out"),
              show_default=True, help="Directory for drill.json, lateness.png and cycles.csv.")
@click.option("--json", "as_json", is_flag=True, help="Print the JSON report instead of the table.")
@click.option("--quick", is_flag=True, help=f"{QUICK_CYCLES} cycles whatever --seconds says (CI).")
@click.option("--bench", "bench_file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Run the bench file's processes (CAN server, plant, runtime) instead, at --rate for --seconds, "
                   "and report the runtime process's lateness (the real-time options apply to the in-process drill).")
def timing(coeffs_path, rate_hz, seconds, spin_s, fifo_priority, pm_qos, affinity_cpu, timer_slack_ns,
           gc_in_loop, load, overrun_policy, out_dir, as_json, quick, bench_file) -> None:
    """Run the real runtime in wall time and report its cycle lateness.

    Lateness distribution (p50, p99, p99.9, max), overruns and what the overrun policy did,
    compute and I/O time per cycle, the real-time settings actually granted, a PNG histogram
    and a JSON report. Techniques: absolute deadlines (always), --spin, --pm-qos, --fifo,
    --affinity, --timer-slack, garbage-collector control (--gc-in-loop to switch it off).

    With `--bench bench.toml` the drill runs that bench's separate processes instead and reports
    the runtime process's own cycle records.
    """
    if bench_file is not None:
        cycles = QUICK_CYCLES if quick else max(1, int(round(rate_hz * seconds)))
        _bench_timing(bench_file, rate_hz, cycles, out_dir, as_json)
        return
    from protocol.coefficients import CoefficientError, load_coefficients
    from protocol.database import load_database

    db = load_database()
    path = coeffs_path or find_file(DEFAULT_COEFFS)
    try:
        coeffs = load_coefficients(path, db=db)
    except CoefficientError as exc:
        raise click.ClickException(f"{path}: {exc}") from exc
    if spin_s * rate_hz >= 1.0:
        raise click.BadParameter(f"a spin of {spin_s:g} s is a whole period at {rate_hz:g} Hz", param_hint="--spin")
    cycles = QUICK_CYCLES if quick else max(1, int(round(rate_hz * seconds)))
    settings = RealtimeSettings(
        pm_qos_us=0 if pm_qos else None, fifo_priority=fifo_priority,
        affinity=(affinity_cpu,) if affinity_cpu is not None else None, timer_slack_ns=timer_slack_ns,
    )
    config = DrillConfig(rate_hz=rate_hz, cycles=cycles, spin_s=spin_s, overrun_policy=overrun_policy,
                         gc_in_loop=gc_in_loop, load=load, realtime=settings)
    result = run_drill(coeffs, db, config)
    report = result.report
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"report_json": str(out_dir / "drill.json"), "histogram_png": str(out_dir / "lateness.png"),
             "cycles_csv": str(out_dir / "cycles.csv")}
    report["files"] = files
    result.log.write_csv(files["cycles_csv"])
    plot_lateness(result.log, files["histogram_png"], _title(report))
    Path(files["report_json"]).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    for line in report["realtime"]["refusals"]:
        click.echo(f"warning: not granted: {line}", err=True)
    for line in report["runtime"]["plant_errors"]:
        click.echo(f"warning: plant thread failed: {line}", err=True)
    if as_json:
        click.echo(json.dumps(report))
    else:
        _print_report(report)


def _bench_timing(bench_file: Path, rate_hz: float, cycles: int, out_dir: Path, as_json: bool) -> None:
    """The timing drill on a process bench: the runtime's lateness from its own cycles.csv."""
    import dataclasses
    import csv

    import numpy as np

    from fieldloop_cli.orchestrate import load_bench_file, run_process_bench

    try:
        spec = load_bench_file(bench_file)
    except (OSError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    spec = dataclasses.replace(spec, rate_hz=rate_hz, minutes=(cycles - 1) * spec.Ts / 60.0)
    report = run_process_bench(spec, out_dir)
    with open(out_dir / "cycles.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise click.ClickException(f"the runtime wrote no cycles; see {out_dir}/runtime.log")
    columns = {name: np.array([float(r[key]) for r in rows]) * 1e6
               for name, key in (("lateness_us", "lateness_s"), ("compute_us", "compute_s"), ("io_us", "io_s"))}
    summary = {
        "bench": str(bench_file), "rate_hz": rate_hz, "cycles": len(rows), "overruns": report.get("overruns"),
        "skipped_deadlines": report.get("skipped_deadlines"), "cleanup": report["cleanup"],
        **{name: {q: float(np.percentile(v, p)) for q, p in (("p50", 50), ("p99", 99), ("p99_9", 99.9))}
           | {"max": float(v.max())} for name, v in columns.items()},
    }
    (out_dir / "drill.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if as_json:
        click.echo(json.dumps(summary))
        return
    click.echo(f"timing drill on the process bench {bench_file} at {rate_hz:g} Hz: {len(rows)} cycles, "
               f"{summary['overruns']} overruns ({summary['skipped_deadlines']} deadlines skipped)")
    for name in ("lateness_us", "compute_us", "io_us"):
        d = summary[name]
        click.echo(f"  {name[:-3]:<9} p50 {d['p50']:8.0f} us  p99 {d['p99']:8.0f} us  p99.9 {d['p99_9']:8.0f} us  "
                   f"max {d['max']:8.0f} us")
    click.echo(f"  cleanup: {summary['cleanup']}; wrote {out_dir / 'drill.json'}")


def _settings_text(report: dict) -> str:
    rt = report["realtime"]
    parts = [f"spin {report['spin_us']:g} us"]
    for key in ("pm_qos", "scheduler", "affinity", "timer_slack"):
        o = rt[key]
        if o["requested"] is None:
            continue
        parts.append(f"{key} {o['value']}" + ("" if o["granted"] else " (REFUSED)"))
    parts.append("gc enabled in loop" if report["gc_in_loop"] else "gc disabled in loop")
    if report["load"]["enabled"]:
        parts.append(f"load on CPU {report['load']['cpu']}")
    return ", ".join(parts)


def _title(report: dict) -> str:
    return (f"fieldloop drill timing: {report['rate_hz']:g} Hz, {report['cycles']} cycles\n"
            f"{_settings_text(report)}")


def _print_report(report: dict) -> None:
    L, c, i, t = report["lateness_us"], report["compute_us"], report["io_us"], report["cycle_us"]
    op = report["overrun_policy"]
    click.echo(f"drill timing: {report['rate_hz']:g} Hz (period {report['period_us']:g} us), "
               f"{report['cycles']} of {report['cycles_planned']} cycles, wall {report['wall_time_s']:.2f} s")
    click.echo(f"settings: {_settings_text(report)}")
    for key, o in report["realtime"].items():
        if key != "refusals" and o["requested"] is not None:
            click.echo(f"  {key:<12} {'granted' if o['granted'] else 'NOT granted'}: {o['detail']}")
    if report["load"]["enabled"]:
        click.echo(f"  load         {report['load']['detail']}")
    click.echo("")
    click.echo(f"{'us':<10} {'p50':>9} {'p99':>9} {'p99.9':>9} {'max':>9}")
    click.echo(f"{'lateness':<10} {L['p50']:>9.1f} {L['p99']:>9.1f} {L['p99_9']:>9.1f} {L['max']:>9.1f}")
    for name, d in (("compute", c), ("io", i), ("cycle", t)):
        click.echo(f"{name:<10} {d['p50']:>9.1f} {d['p99']:>9.1f} {'':>9} {d['max']:>9.1f}")
    click.echo("")
    action = (f"ran {op['ran_late']} late at once, skipped ahead {op['skipped_after']} times"
              if op["policy"] == "late" else f"skipped ahead {op['skipped_after']} times")
    click.echo(f"overruns {op['overruns']} (policy {op['policy']}: {action}, "
               f"{op['skipped_deadlines']} deadlines skipped)")
    r = report["runtime"]
    click.echo(f"fallback cycles {r['fallback_cycles']}   integrity errors {r['integrity_errors']}   "
               f"frames tx {r['frames_tx']} rx {r['frames_rx']}")
    f = report["files"]
    click.echo(f"wrote {f['report_json']}, {f['histogram_png']} and {f['cycles_csv']}")


if __name__ == "__main__":  # python -m fieldloop_cli.drill timing ... (before it is registered)
    drill(prog_name="fieldloop drill")
