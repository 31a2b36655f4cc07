"""Virtual-time speed of the multi-boiler HIL, and what it spends its time on.

Run ``python -m bench.multi_boiler_speed [--quick] [--repeat R] [--top K]``.

The job is the fuel-economy thesis scenario's (``fieldloop.fuel_strategies.run_strategy``): the
multi-boiler plant node (61 states, RK4 at 0.5 s, six sensor, five feedback frames and a
heartbeat per 6 s exchange, seven sensor frames with the off-gas one), the python-can ``virtual`` bus (a fresh channel per run), the
runtime's CanIO, one Supervisor and the executor in virtual time, a 100 kpph header load step
at minute 2, for both cases: the PI baseline (13 loops, one LTI kernel) and the PI set without
the CO loops next to the Laguerre MPC (an LTI kernel and an MPC kernel with DAQP). Speed is
plant seconds simulated per wall second (the executor's loop, without the setup). Full mode:
60-minute runs R times (best and median); quick: 15 minutes once.

Where the time goes, two ways, in the same process:

1. **cProfile** of one run per case (quick: 10 min; full: 60 min). Self time is grouped by
   where the code lives (plant model and RK4, plant node glue, cantools, fieldloop codec and
   E2E, python-can, supervisor, fault detection, LTI kernel, MPC kernel, QP solver, CAN
   adapter, executor and log); builtins, numpy's Python layer and the standard library are
   charged to their callers in proportion. cProfile adds a fixed cost per Python call, so it
   inflates call-heavy parts: read the shares, not the seconds.
2. **The unprofiled run itself**, split where it happened (so another process's load moves
   every part alike): the plant node's ``advance_to`` (timed around each call by
   ``run_strategy``: RK4, outputs, truth history, its frames out and the actuator frames in),
   ``Supervisor.update`` and CanIO's read + write (the executor's own ``compute`` and ``io``
   columns), and the rest (executor, clock, cycle log). Then each kernel's ``step`` +
   ``commit`` timed alone on the run's measurements, against ``Supervisor.update``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time

import can
import cantools
import numpy as np

from bench.machine import command_line, header_lines, warm_up
from bench.profile_split import BUS_AND_RUNTIME, categorizer
from bench.profile_split import attribute as _attribute
from fieldloop.fuel_scenario import thesis_scenario
from fieldloop.fuel_strategies import StrategyRun, load_controllers, run_strategy, strategy
from runtime.kernels import make_kernel
from simplant.multi_boiler_node import load_multi_boiler_database

CASES = {"baseline (PI, 13 loops)": "pi", "PI without CO loops + Laguerre MPC": "mpc"}
DEFAULT_REPEAT = 3
NOISE_NOTE = (
    "Figures are noisy single-machine measurements (a shared 2 vCPU guest): repeated runs move the "
    "wall time by 10-30 %; the plant figures are exact and identical on every run."
)

# Where a profiled function belongs (bench/profile_split.py); None: charge it to its callers.
CATEGORIES = (
    ("/simplant/multi_boiler.py", "plant model + RK4"),
    ("/simplant/boiler_header.py", "plant model + RK4"),
    ("/simplant/integrate.py", "plant model + RK4"),
    ("/simplant/model.py", "plant model + RK4"),
    ("/simplant/", "plant node (bus glue, burners, truth history)"),
    ("/runtime/mpc.py", "MPC kernel (estimator, QP vectors, limits)"),
    ("/runtime/qp/", "QP solver (DAQP and its wrapper)"),
    ("daqp", "QP solver (DAQP and its wrapper)"),
    *BUS_AND_RUNTIME,
    ("/fieldloop_cli/", "scenario setup and truth arrays"),
)
_by_file = categorizer(CATEGORIES)


def attribute(stats: pstats.Stats) -> dict[str, float]:
    """Self time per category of this benchmark (bench/profile_split.py)."""
    return _attribute(stats, category)


def category(func: tuple) -> str | None:
    """By file, and DAQP's C functions (file "~") as the QP solver."""
    if func[0] == "~" and "daqp" in func[2]:
        return "QP solver (DAQP and its wrapper)"
    return _by_file(func)


def run(db, controllers, minutes: float, profile: bool = False) -> tuple[StrategyRun, pstats.Stats | None]:
    which = strategy("mpc" if "mpc" in controllers else "pi")
    scenario = thesis_scenario(minutes)
    if not profile:
        return run_strategy(which, db, scenario, controllers), None
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        result = run_strategy(which, db, scenario, controllers)
    finally:
        profiler.disable()
    return result, pstats.Stats(profiler)


def _best_per_call(fn, n: int, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        times.append(time.perf_counter() - t0)
    return min(times) / n


def run_split(case: StrategyRun) -> list[dict]:
    """Where one unprofiled run's wall time went, measured in that run: the plant node's
    ``advance_to`` (RK4, outputs, its frames in and out), ``Supervisor.update`` and CanIO's
    read + write (the executor's ``compute`` and ``io`` columns), and the rest (executor,
    clock, cycle log)."""
    wall = case.wall_time_s
    parts = [
        ("plant node advance_to (RK4, outputs, its 13 frames out and the actuator frames in)", case.plant_wall_s),
        ("Supervisor.update (detection, every kernel, limits)", float(case.log.view("compute").sum())),
        ("CanIO read + write (runtime's frames in and out, codecs, E2E)", float(case.log.view("io").sum())),
    ]
    rows = [{"part": label, "seconds": sec, "us_per_cycle": sec / case.log.rows * 1e6, "share": sec / wall}
            for label, sec in parts]
    rest = wall - sum(r["seconds"] for r in rows)
    rows.append({"part": "rest (executor, clock, cycle log)", "seconds": rest,
                 "us_per_cycle": rest / case.log.rows * 1e6, "share": rest / wall})
    return rows


def kernel_costs(controllers, case: StrategyRun, repeat: int = 3) -> list[dict]:
    """Each kernel's ``step`` + ``commit`` per cycle, timed alone on the run's own measurements."""
    y, r, u = case.log.view("y"), case.log.view("setpoint"), case.log.view("u")
    n = min(case.log.rows, 300)
    rows = []
    for name, coeffs in controllers.items():
        kernel = make_kernel(coeffs)
        ins = [case.inputs.index(b.signal) for b in coeffs.inputs]
        outs = [case.outputs.index(b.signal) for b in coeffs.outputs]
        ys, rs, us = (np.ascontiguousarray(a) for a in (y[:, ins], r[:, ins], u[:, outs]))

        def steps(count, kernel=kernel, ys=ys, rs=rs, us=us):
            for k in range(count):
                kernel.step(ys[k], rs[k])
                kernel.commit(us[k])

        per = _best_per_call(steps, n, repeat)
        rows.append({"kernel": f"{name}: {coeffs.kind} ({len(ins)} in, {len(outs)} out)", "us_per_cycle": per * 1e6,
                     "share_of_update": per * case.log.rows / max(float(case.log.view("compute").sum()), 1e-12)})
    return rows


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.multi_boiler_speed", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="15-minute runs once, 10-minute profiles (CI)")
    parser.add_argument("--repeat", type=int, help=f"60-minute runs per case, best and median (default {DEFAULT_REPEAT})")
    parser.add_argument("--top", type=int, default=8, help="profile entries listed per case (default 8)")
    args = parser.parse_args(argv)
    if args.repeat is None:
        args.repeat = 1 if args.quick else DEFAULT_REPEAT
    if args.repeat < 1 or args.top < 1:
        parser.error("--repeat and --top must be >= 1")
    return args


def _print_table(out, head: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(head) + " |", file=out)
    print("|" + "---|" * len(head), file=out)
    for row in rows:
        print("| " + " | ".join(row) + " |", file=out)


def main(argv=None, out=None) -> dict:
    """Run the benchmark, print the report, return its tables."""
    out = out or sys.stdout
    args = parse_args(argv)
    for line in header_lines("HIL virtual-time speed: multi-boiler plant (fuel-economy cases) over a python-can "
                             "virtual bus, one process",
                             command_line("bench.multi_boiler_speed", argv),
                             f"python-can {can.__version__}, cantools {cantools.__version__}"):
        print(line, file=out)
    print(NOISE_NOTE, file=out)
    db = load_multi_boiler_database()
    cases = {label: load_controllers(db, strategy(name)) for label, name in CASES.items()}
    mpc = cases["PI without CO loops + Laguerre MPC"]
    minutes = 15.0 if args.quick else 60.0
    warm_up(0.1 if args.quick else 0.5)
    run(db, mpc, 5.0)  # untimed: first-call costs (imports, cantools caches, DAQP)
    speed, best_runs = [], {}
    for label, controllers in cases.items():
        runs = [run(db, controllers, minutes)[0] for _ in range(args.repeat)]
        walls = [r.wall_time_s for r in runs]
        plant_s = float(runs[0].t[-1])
        best_runs[label] = min(runs, key=lambda r: r.wall_time_s)
        speed.append({"case": label, "runs": len(runs), "cycles": runs[0].log.rows, "plant_s": plant_s,
                      "wall_best_s": min(walls), "wall_median_s": statistics.median(walls),
                      "x_best": plant_s / min(walls), "x_median": plant_s / statistics.median(walls)})
    print(file=out)
    _print_table(out, ["case", "runs", "cycles", "plant s", "wall s best", "wall s median", "x real time best",
                       "x real time median"],
                 [[r["case"], str(r["runs"]), str(r["cycles"]), f"{r['plant_s']:.0f}", f"{r['wall_best_s']:.3f}",
                   f"{r['wall_median_s']:.3f}", f"{r['x_best']:,.0f}", f"{r['x_median']:,.0f}"] for r in speed])

    profile_minutes = 10.0 if args.quick else 60.0
    profiles = {}
    for label, controllers in cases.items():
        _, stats = run(db, controllers, profile_minutes, profile=True)
        total = sum(v[2] for v in stats.stats.values())
        shares = sorted(attribute(stats).items(), key=lambda kv: kv[1], reverse=True)
        profiles[label] = {"total_s": total, "parts": [{"part": k, "seconds": v, "share": v / total} for k, v in shares]}
        print(file=out)
        print(f"cProfile, {label}, one {profile_minutes:g}-min run: {total:.3f} s of profiled self time "
              f"(builtins, numpy, stdlib charged to callers)", file=out)
        print(file=out)
        _print_table(out, ["part", "s", "share"],
                     [[p["part"], f"{p['seconds']:.3f}", f"{100 * p['share']:.1f} %"]
                      for p in profiles[label]["parts"][: args.top]])
        top = profiles[label]["parts"][0]
        print(f"dominant: {top['part']} ({100 * top['share']:.0f} % of the profiled time)", file=out)

    split, kernels = {}, {}
    for label, controllers in cases.items():
        best = best_runs[label]
        split[label] = run_split(best)
        kernels[label] = kernel_costs(controllers, best)
        print(file=out)
        print(f"split of the best {minutes:g}-min run itself, {label} ({best.wall_time_s:.3f} s, no profiler):",
              file=out)
        print(file=out)
        _print_table(out, ["part", "us per cycle", "s", "share"],
                     [[p["part"], f"{p['us_per_cycle']:.1f}", f"{p['seconds']:.3f}", f"{100 * p['share']:.1f} %"]
                      for p in split[label]])
        print("kernels alone (step + commit on the run's measurements): " + "; ".join(
            f"{k['kernel']} {k['us_per_cycle']:.1f} us a cycle ({100 * k['share_of_update']:.0f} % of "
            f"Supervisor.update)" for k in kernels[label]), file=out)
    return {"speed": speed, "profiles": profiles, "split": split, "kernels": kernels, "minutes": minutes}


if __name__ == "__main__":
    main()
