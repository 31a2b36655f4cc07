"""Virtual-time speed of the boiler HIL in one process, and what it spends its time on.

Run ``python -m bench.hil_speed [--quick] [--repeat R]``.

The job is the main one (``fieldloop hil``): ``fieldloop.boiler.run_hil`` with the shipped PI
baseline, the python-can ``virtual`` bus (a fresh channel per run), virtual time, a 30 kpph
header load step at minute 10. Speed is plant seconds simulated per wall second (``x real
time``, the plant time of the run over ``HilReport.wall_time_s``, the executor's loop without
the setup). Full mode: the 60-minute run R times (best and median) and a 6-hour run once;
quick mode: the 60-minute run once.

Where the time goes, two ways, both in the same run:

1. **cProfile** of one run (60 min; quick: 10 min). Self time is grouped by where the code lives
   (plant model and RK4, plant node glue, cantools, fieldloop codec and E2E, python-can, the
   runtime's supervisor, fault detection, controller kernel, CAN adapter, executor and cycle
   log); time in builtins, numpy's Python layer and the standard library (``copy``, ``queue``,
   ``threading``) is charged to whoever called it, in proportion. cProfile adds a fixed cost per Python call, so it inflates call-heavy parts:
   read the shares, not the seconds.
2. **Components in isolation, no profiler**: each part's per-call cost timed alone and
   multiplied by the number of calls the run makes (counted from the run itself): the plant
   node's 6-s exchange on a null bus (its RK4 steps, outputs, truth history and three encodes),
   ``Supervisor.update``, the runtime's three encodes, the three protected decodes, python-can
   virtual build + send + recv and empty-queue polls, the cycle-log row. What they do not cover
   (the CAN adapter's glue and value dicts) is the remainder, against the best unprofiled
   wall time (best against best: both least disturbed by other load).
   A part timed alone runs with warm caches and branch predictors, so these costs are lower
   bounds and the remainder also holds what interleaving the parts costs.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
import uuid

import can
import cantools
import numpy as np

from bench.controller_step import boiler_pi, measurements_for
from bench.machine import command_line, header_lines, warm_up
from bench.profile_split import BUS_AND_RUNTIME, categorizer
from bench.profile_split import attribute as _attribute
from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from protocol.codec import MessageCodec, Receiver
from protocol.database import load_database
from runtime.runtime import Runtime
from simplant.node import LoadStep, PlantNode, Scenario

TARGET = 10_000.0  # x real time: the boiler HIL in virtual time, on the main job's bus
DEFAULT_REPEAT = 5
NOISE_NOTE = (
    "Figures are noisy single-machine measurements (a shared 2 vCPU guest): repeated runs move the "
    "wall time by 10-30 %; the plant figures are exact and identical on every run."
)

# Where a profiled function belongs (bench/profile_split.py); None: charge it to its callers.
CATEGORIES = (
    ("/simplant/integrate.py", "plant model + RK4"),
    ("/simplant/boiler_header.py", "plant model + RK4"),
    ("/simplant/model.py", "plant model + RK4"),
    ("/simplant/", "plant node (bus glue, scenario, truth history)"),
    *BUS_AND_RUNTIME,
    ("/fieldloop_cli/", "HIL setup and report"),
)
_category = categorizer(CATEGORIES)


def attribute(stats: pstats.Stats) -> dict[str, float]:
    """Self time per category of this benchmark (bench/profile_split.py)."""
    return _attribute(stats, _category)


def _short(func: tuple) -> str:
    filename, line, name = func
    if filename == "~":
        return name
    parts = filename.replace("\\", "/").split("/")
    for anchor in ("site-packages", "main", "python3.11"):
        if anchor in parts:
            parts = parts[parts.index(anchor) + 1:]
            break
    return f"{'/'.join(parts[-2:])}:{line}({name})"


def top_entries(stats: pstats.Stats, k: int) -> list[dict]:
    total = sum(v[2] for v in stats.stats.values())
    items = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:k]
    return [{"function": _short(f), "calls": v[1], "tottime_s": v[2], "cumtime_s": v[3],
             "share": v[2] / total} for f, v in items]


def structural(stats: pstats.Stats) -> list[dict]:
    """Inclusive time of the functions that split a cycle into its parts."""
    wanted = {
        ("node.py", "advance_to"): "plant: PlantNode.advance_to (poll actuators, RK4, send sensors)",
        ("integrate.py", "rk4_step"): "  of which RK4 steps (integrate.rk4_step)",
        ("integrate.py", "rk4_step_floats"): "  of which RK4 steps (integrate.rk4_step_floats)",
        ("node.py", "_poll_actuators"): "  of which actuator frames in (recv, check, decode)",
        ("node.py", "_send_sensors"): "  of which sensor, feedback and heartbeat frames out (encode, send)",
        ("executor.py", "_cycle"): "runtime: Executor._cycle",
        ("can_io.py", "read"): "  of which CanIO.read (recv, check, decode)",
        ("supervisor.py", "update"): "  of which Supervisor.update",
        ("detection.py", "inputs"): "    of which FaultDetector.inputs",
        ("supervisor.py", "_run_controllers"): "    of which Supervisor._run_controllers",
        ("supervisor.py", "_compose"): "    of which Supervisor._compose",
        ("can_io.py", "write"): "  of which CanIO.write (3 encodes, 3 sends)",
    }
    run_total = next((v[3] for f, v in stats.stats.items() if f[2] == "run" and f[0].endswith("executor.py")), None)
    rows = []
    for (file_end, name), label in wanted.items():
        hit = next(((f, v) for f, v in stats.stats.items() if f[0].endswith(file_end) and f[2] == name), None)
        if hit is None:
            continue
        _, v = hit
        rows.append({"part": label, "calls": v[1], "cumtime_s": v[3],
                     "share": v[3] / run_total if run_total else float("nan")})
    return rows


def hil_run(coeffs, db, minutes: float, profile: bool = False, interface: str = "virtual"):
    """One main-job run of ``minutes`` on ``interface`` ("inproc": the main job's bus)."""
    bus = BusConfig(interface, f"bench-hil-{uuid.uuid4().hex[:8]}")
    config = HilConfig(minutes=minutes)
    if not profile:
        report, log = run_hil(coeffs, db, bus, config)
        return report, None
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        report, log = run_hil(coeffs, db, bus, config)
    finally:
        profiler.disable()
    return report, pstats.Stats(profiler)


def _per_call(fn, n: int, repeat: int = 3) -> float:
    fn(n)
    return min(_timed(fn, n) for _ in range(repeat)) / n


def _timed(fn, n: int) -> float:
    t0 = time.perf_counter()
    fn(n)
    return time.perf_counter() - t0


class _NullBus:
    """Stands in for a python-can bus: sends vanish, nothing arrives (to time a node without I/O)."""

    def send(self, msg) -> None:
        pass

    def recv(self, timeout=None):
        return None


def components(coeffs, db, report, wall_s: float, repeat: int = 5) -> list[dict]:
    """Isolated per-call costs times the run's call counts, as shares of ``wall_s``."""
    cycles = report.cycles
    Ts = coeffs.Ts
    node = PlantNode(_NullBus(), db, scenario=Scenario((LoadStep(600.0, 30.0),)))
    state = {"k": 1}

    def plant_exchange(n):  # one 6 s advance: RK4 steps, outputs, sensor + feedback + heartbeat encodes
        k0 = state["k"]
        for k in range(k0, k0 + n):
            node.advance_to(k * Ts)
        state["k"] = k0 + n

    # A supervisor and a cycle log as every runtime builds them (the null bus is never read).
    runtime = Runtime(_NullBus(), db, {"main": coeffs}, 2000)
    rio, sup, log = runtime.io_map, runtime.supervisor, runtime.log
    (y,) = measurements_for(coeffs, rio, [np.zeros(len(coeffs.inputs))])
    p, m = len(rio.inputs), len(rio.outputs)
    ok, no, fb_ok = np.ones(p, dtype=bool), np.zeros(p, dtype=bool), np.ones(m, dtype=bool)

    def update(n):  # the feedback echoes the applied output, as the plant's does
        for k in range(n):
            sup.update(k, y, ok, no, no, sup.u, fb_ok)

    actuators = MessageCodec(db, "BoilerActuators")
    status, heartbeat = MessageCodec(db, "RuntimeStatus"), MessageCodec(db, "Heartbeat_Runtime")
    a_vals = {"FeedwaterFlow": 55.27, "FiringRate": 0.4, "SprayFlow": 2.1425}
    st_vals = {"CycleCounter": 7, "Loop1Mode": 2, "Loop2Mode": 2, "Loop3Mode": 2,
               "Loop1Faults": 0, "Loop2Faults": 0, "Loop3Faults": 0}

    def encodes(n):  # the runtime's three encodes of a cycle
        for k in range(n):
            actuators.encode(a_vals, k)
            status.encode(st_vals, k)
            heartbeat.encode({"NodeState": 5})

    sensors = MessageCodec(db, "BoilerSensors")
    s_vals = {"DrumLevel": 1.0, "HeaderPressure": 6.306, "SteamTemp": 500.0, "HeaderLoad": 438.75}
    feedback = MessageCodec(db, "BoilerActuatorFeedback")
    f_vals = {"FeedwaterFlowFb": 55.27, "FiringRateFb": 0.4, "SprayFlowFb": 2.1425}
    s_rx = Receiver(MessageCodec(db, "BoilerSensors"), timeout_cycles=1_000_000)
    f_rx = Receiver(MessageCodec(db, "BoilerActuatorFeedback"), timeout_cycles=1_000_000)
    a_rx = Receiver(MessageCodec(db, "BoilerActuators"), timeout_cycles=1_000_000)
    s_frames = [sensors.encode(s_vals, k) for k in range(16)]
    f_frames = [feedback.encode(f_vals, k) for k in range(16)]
    a_frames = [actuators.encode(a_vals, k) for k in range(16)]
    count = {"k": 0}

    def decodes(n):  # one cycle's three protected decodes (sensors and feedback at the runtime,
        k0 = count["k"]  # actuators at the plant)
        count["k"] += n
        for k in range(k0, k0 + n):
            s_rx.receive(s_frames[k & 15])
            f_rx.receive(f_frames[k & 15])
            a_rx.receive(a_frames[k & 15])

    channel = f"bench-hil-c-{uuid.uuid4().hex[:8]}"
    tx, rx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)

    def bus(n):  # one frame: build, send, receive
        for _ in range(n):
            tx.send(can.Message(arbitration_id=0x100, data=s_frames[0], is_extended_id=False))
            rx.recv(timeout=0.0)

    def empty_polls(n):  # each node drains its queue until recv returns None: 2 empty polls a cycle
        for _ in range(n):
            rx.recv(timeout=0.0)
            rx.recv(timeout=0.0)

    modes, faults, u = np.zeros(m, dtype=np.int8), np.zeros(m, dtype=np.int64), np.zeros(m)

    def log_rows(n):  # Executor._cycle's record of one cycle
        for k in range(n):
            r = k % 2000
            log.k[r] = k
            log.t[r] = 6.0 * k
            log.lateness[r] = 0.0
            log.compute[r] = 1e-5
            log.io[r] = 1e-5
            log.y[r] = y
            log.setpoint[r] = y
            log.input_valid[r] = ok
            log.input_integrity[r] = no
            log.u[r] = u
            log.mode[r] = modes
            log.faults[r] = faults

    frames = report.frames_tx + report.frames_rx  # runtime tx + runtime rx = every frame sent once
    n = min(cycles, 600)
    try:
        parts = [
            ("plant node exchange without a bus (RK4 steps, outputs, 3 encodes)", cycles, "cycles",
             _per_call(plant_exchange, n, repeat)),
            ("Supervisor.update", cycles, "cycles", _per_call(update, n, repeat)),
            ("runtime encodes (3 a cycle)", cycles, "cycles", _per_call(encodes, n, repeat)),
            ("protected decodes (3 a cycle)", cycles, "cycles", _per_call(decodes, n, repeat)),
            ("virtual bus build + send + recv", frames, "frames", _per_call(bus, min(frames, 3000), repeat)),
            ("virtual bus empty polls (2 a cycle)", cycles, "cycles", _per_call(empty_polls, n, repeat)),
            ("cycle log row", cycles, "cycles", _per_call(log_rows, n, repeat)),
        ]
    finally:
        tx.shutdown()
        rx.shutdown()
    rows = [{"part": name, "calls": calls, "unit": unit, "us_per_call": per * 1e6, "seconds": per * calls,
             "share": per * calls / wall_s} for name, calls, unit, per in parts]
    rest = wall_s - sum(r["seconds"] for r in rows)
    rows.append({"part": "remainder (adapter glue, value dicts; parts run interleaved are slower than alone)",
                 "calls": None, "unit": "", "us_per_call": None, "seconds": rest, "share": rest / wall_s})
    return rows


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.hil_speed", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one 60-minute run, a 10-minute profile (CI)")
    parser.add_argument("--repeat", type=int, help=f"60-minute runs, best and median kept (default {DEFAULT_REPEAT})")
    parser.add_argument("--top", type=int, default=15, help="profile entries listed (default 15)")
    args = parser.parse_args(argv)
    args.repeat = args.repeat or (1 if args.quick else DEFAULT_REPEAT)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    return args


def _speed_row(label: str, reports: list) -> dict:
    walls = [r.wall_time_s for r in reports]
    plant = reports[0].plant_time_s
    best, median = min(walls), statistics.median(walls)
    return {"run": label, "runs": len(reports), "cycles": reports[0].cycles, "plant_s": plant,
            "wall_best_s": best, "wall_median_s": median, "x_best": plant / best, "x_median": plant / median,
            "frames": reports[0].frames_tx + reports[0].frames_rx}


def main(argv=None, out=None) -> dict:
    """Run the benchmark, print the report, return its tables."""
    out = out or sys.stdout
    args = parse_args(argv)
    for line in header_lines("HIL virtual-time speed: boiler + PI baseline, one process, on the main job's in-process "
                             "bus and on python-can's virtual bus",
                             command_line("bench.hil_speed", argv),
                             f"python-can {can.__version__}, cantools {cantools.__version__}"):
        print(line, file=out)
    db = load_database()
    coeffs = boiler_pi(db)
    warm_up(0.1 if args.quick else 0.5)
    hil_run(coeffs, db, 10.0)  # untimed: first-call costs (imports, cantools caches)
    # The main job's bus (inproc) first, then python-can's virtual, which the profile below splits.
    speed = [_speed_row("60 min, inproc", [hil_run(coeffs, db, 60.0, interface="inproc")[0]
                                           for _ in range(args.repeat)]),
             _speed_row("60 min, virtual", [hil_run(coeffs, db, 60.0)[0] for _ in range(args.repeat)])]
    if not args.quick:
        speed.append(_speed_row("6 h, inproc", [hil_run(coeffs, db, 360.0, interface="inproc")[0]]))
    figures = hil_run(coeffs, db, 60.0)[0]
    print(file=out)
    print("| run | runs | cycles | frames | plant s | wall s best | wall s median | x real time best | "
          "x real time median |", file=out)
    print("|---|---|---|---|---|---|---|---|---|", file=out)
    for r in speed:
        print(f"| {r['run']} | {r['runs']} | {r['cycles']} | {r['frames']} | {r['plant_s']:.0f} | "
              f"{r['wall_best_s']:.3f} | {r['wall_median_s']:.3f} | {r['x_best']:,.0f} | {r['x_median']:,.0f} |",
              file=out)
    print(file=out)
    loops = ", ".join(f"{lp.name} IAE {lp.iae:.5g}" for lp in figures.loops)
    print(f"plant figures of the 60-min run (exact, identical every run): {loops}", file=out)
    for r in speed:
        verdict = "meets" if r["x_median"] >= TARGET else "misses"
        print(f"target: {r['run']}: {r['x_median']:,.0f}x real time (median); {verdict} the "
              f"{TARGET:,.0f}x target", file=out)
    print("Only the single boiler + header HIL is measured here (the multi-boiler plant: bench.multi_boiler_speed).",
          file=out)

    minutes = 10.0 if args.quick else 60.0
    report, stats = hil_run(coeffs, db, minutes, profile=True)
    total = sum(v[2] for v in stats.stats.values())
    print(file=out)
    print(f"cProfile of one {minutes:g}-min run: {total:.3f} s of profiled self time "
          f"(unprofiled runs take {speed[1]['wall_median_s'] * minutes / 60.0:.3f} s: the profiler's "
          f"per-call cost inflates call-heavy code)", file=out)
    print(file=out)
    cats = sorted(attribute(stats).items(), key=lambda kv: kv[1], reverse=True)
    print("| part (self time, builtins/numpy/stdlib charged to callers) | s | share |", file=out)
    print("|---|---|---|", file=out)
    for name, seconds in cats:
        print(f"| {name} | {seconds:.3f} | {100 * seconds / total:.1f} % |", file=out)
    print(file=out)
    struct = structural(stats)
    print("| part (inclusive time) | calls | s | share of the executor's run |", file=out)
    print("|---|---|---|---|", file=out)
    for r in struct:
        print(f"| {r['part']} | {r['calls']} | {r['cumtime_s']:.3f} | {100 * r['share']:.1f} % |", file=out)
    print(file=out)
    top = top_entries(stats, args.top)
    print(f"| top {args.top} by self time | calls | tottime s | cumtime s | share |", file=out)
    print("|---|---|---|---|---|", file=out)
    for r in top:
        print(f"| {r['function']} | {r['calls']} | {r['tottime_s']:.3f} | {r['cumtime_s']:.3f} | "
              f"{100 * r['share']:.1f} % |", file=out)

    wall = speed[1]["wall_best_s"]  # the components are those of the virtual-bus run
    comp = components(coeffs, db, figures, wall)
    print(file=out)
    print(f"Components in isolation (no profiler; best of 5), times the call counts of the 60-min run, as "
          f"shares of its best wall time ({wall:.3f} s):", file=out)
    print(file=out)
    print("| part | calls | per | us per call | s | share of the run's wall time |", file=out)
    print("|---|---|---|---|---|---|", file=out)
    for r in comp:
        calls = "" if r["calls"] is None else str(r["calls"])
        per = "" if r["us_per_call"] is None else f"{r['us_per_call']:.2f}"
        print(f"| {r['part']} | {calls} | {r['unit']} | {per} | {r['seconds']:.3f} | {100 * r['share']:.1f} % |",
              file=out)
    print(file=out)
    print(NOISE_NOTE, file=out)
    return {"speed": speed, "categories": cats, "structural": struct, "top": top, "components": comp}


if __name__ == "__main__":
    main()
