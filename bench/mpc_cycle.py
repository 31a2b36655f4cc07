"""The Laguerre MPC cycle (``MpcKernel.step`` + ``commit``) against the bare warm DAQP solve of the same QPs.

Run ``python -m bench.mpc_cycle [--quick] [--cycles N] [--repeat R]``.

Target: ``step + commit <= 1.5 t_daqp + 5 us``, ``t_daqp`` the bare warm solve, both medians of
the same run. Cases and QP sequence: those of ``bench/mpc_qp.py`` (the linearized boiler, MPC on
1 and 2 inputs, N = 3, 6, 10 Laguerre terms per input, a 100 kpph header-load square wave; the
kernel replays the reference closed loop's measurements and applied inputs, so every variant
sees the same estimator states and QPs).

Timed per cycle with ``time.perf_counter_ns``, the variants interleaved pass by pass (so a slow
patch of the shared machine hits all of them), medians over all cycles of all passes:

- ``bare DAQP``: a ``daqp.Model`` set up as the kernel's solver is (same H, A, iteration limit,
  feasibility tolerance), fed this run's recorded ``f``, ``lo``, ``hi`` in sequence (so it warm
  starts from the same previous active sets): ``update(f=..., bupper=..., blower=...)`` +
  ``solve()``, nothing else;
- ``kernel, C``: ``MpcKernel`` with its arithmetic in C (``runtime/_mpc_step.c``; skipped with a
  note when that module is not built);
- ``kernel, numpy``: the same kernel on :class:`runtime.mpc.NumpyStep` (the pure Python path).

Every variant is checked first: the recorded QPs are the ones the kernel solves (the first moves
of the kernel variants agree to 1e-9 du_max), and the bare solves return the kernel's solutions.
"""

from __future__ import annotations

import sys
import time

import daqp
import numpy as np

from bench.machine import command_line, header_lines, warm_up
from bench.mpc_qp import coefficient_set, reference_sequence, sequence_args
from runtime.mpc import COMPILED_STEP, MpcKernel, NumpyStep

TERMS = (3, 6, 10)
TARGET_FACTOR, TARGET_OFFSET_US = 1.5, 5.0
_INF = 1e30  # DAQP's infinity


def record_qps(kernel: MpcKernel, coeffs, ys, us):
    """Replay once: every cycle's ``(f, lo, hi)``, solution and first move (applied ``us`` committed)."""
    r = np.array(coeffs.setpoints)
    kernel.reset()
    qps, xs, moves = [], [], []
    for k in range(len(ys)):
        u = kernel.step(ys[k], r)
        moves.append(u - kernel.u_prev)
        qps.append((kernel._f.copy(), kernel._lo.copy(), kernel._hi.copy()))
        xs.append(np.array(kernel.solver.x))
        kernel.commit(us[k])
    return qps, np.array(xs), np.array(moves)


def bare_model(kernel: MpcKernel) -> daqp.Model:
    """A DAQP model set up exactly like the kernel's solver (its H, A and settings)."""
    solver = kernel.solver
    model = daqp.Model()
    rows = solver.n_constraints
    flag, _ = model.setup(np.array(solver.H), np.zeros(solver.n), np.array(solver.A), np.full(rows, _INF),
                          np.full(rows, -_INF))
    if flag < 0:
        raise RuntimeError(f"DAQP setup failed (exit flag {flag})")
    model.settings = {"iter_limit": solver.iteration_limit, "primal_tol": solver.primal_tol}
    return model


def time_bare(model: daqp.Model, qps) -> tuple[np.ndarray, np.ndarray]:
    """Per-cycle ns of update + solve over the sequence, and the solutions."""
    update, solve = model.update, model.solve
    times = np.zeros(len(qps), dtype=np.int64)
    xs = []
    clock = time.perf_counter_ns
    for k, (f, lo, hi) in enumerate(qps):
        t0 = clock()
        update(f=f, bupper=hi, blower=lo)
        x, _, _, _ = solve()
        times[k] = clock() - t0
        xs.append(x)
    return times, np.array(xs)


def time_kernel(kernel: MpcKernel, coeffs, ys, us) -> np.ndarray:
    """Per-cycle ns of step + commit over the sequence (the reference's applied inputs committed)."""
    r = np.array(coeffs.setpoints)
    step, commit = kernel.step, kernel.commit
    times = np.zeros(len(ys), dtype=np.int64)
    clock = time.perf_counter_ns
    kernel.reset()
    for k in range(len(ys)):
        y, u = ys[k], us[k]
        t0 = clock()
        step(y, r)
        commit(u)
        times[k] = clock() - t0
    return times


def measure_case(inputs: int, N: int, cycles: int, repeat: int) -> dict:
    coeffs = coefficient_set(inputs, N)
    ys, us = reference_sequence(coeffs, cycles)
    kernels = {"numpy": MpcKernel(coeffs, arithmetic=NumpyStep)}
    if COMPILED_STEP is not None:
        kernels["C"] = MpcKernel(coeffs, arithmetic=COMPILED_STEP)
    qps, xs, moves = record_qps(kernels["numpy"], coeffs, ys, us)
    move_diff = 0.0
    for kernel in kernels.values():
        _, _, m = record_qps(kernel, coeffs, ys, us)
        move_diff = max(move_diff, float(np.max(np.abs(m - moves) / coeffs.du_max)))
    model = bare_model(kernels["numpy"])
    _, bare_xs = time_bare(model, qps)
    x_diff = float(np.max(np.abs(bare_xs - xs)) / max(1.0, float(np.max(np.abs(xs)))))
    times = {"daqp": []} | {name: [] for name in kernels}
    for _ in range(repeat):
        times["daqp"].append(time_bare(model, qps)[0])
        for name, kernel in kernels.items():
            times[name].append(time_kernel(kernel, coeffs, ys, us))
    med = {name: float(np.median(np.concatenate(t))) / 1e3 for name, t in times.items()}
    p99 = {name: float(np.percentile(np.concatenate(t), 99)) / 1e3 for name, t in times.items()}
    target = TARGET_FACTOR * med["daqp"] + TARGET_OFFSET_US
    row = {"inputs": inputs, "N": N, "n_eta": coeffs.controller.n_eta, "constraints": 2 * coeffs.controller.M_du.shape[0],
           "cycles": len(ys), "daqp_us": med["daqp"], "daqp_p99_us": p99["daqp"], "target_us": target,
           "max_move_diff": move_diff, "bare_x_diff": x_diff}
    for name in ("C", "numpy"):
        row[f"{name}_us"] = med.get(name, float("nan"))
        row[f"{name}_p99_us"] = p99.get(name, float("nan"))
        row[f"{name}_over_daqp"] = med[name] / med["daqp"] if name in med else float("nan")
        row[f"{name}_over_target"] = med[name] / target if name in med else float("nan")
    return row


def measure(cycles: int, repeat: int, terms=TERMS) -> list[dict]:
    return [measure_case(inputs, N, cycles, repeat) for inputs in (1, 2) for N in terms]


def format_table(rows: list[dict]) -> str:
    lines = ["| inputs | N per input | n_eta | constraint rows | bare DAQP median us (p99) | target 1.5 t_daqp + 5 us | "
             "kernel C median us (p99) | C / DAQP | C / target | kernel numpy median us (p99) | numpy / DAQP | "
             "numpy / target |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['inputs']} | {r['N']} | {r['n_eta']} | {r['constraints']} | {r['daqp_us']:.2f} ({r['daqp_p99_us']:.1f}) | "
            f"{r['target_us']:.2f} | {r['C_us']:.2f} ({r['C_p99_us']:.1f}) | {r['C_over_daqp']:.2f} | "
            f"{r['C_over_target']:.2f} | {r['numpy_us']:.2f} ({r['numpy_p99_us']:.1f}) | {r['numpy_over_daqp']:.2f} | "
            f"{r['numpy_over_target']:.2f} |")
    return "\n".join(lines)


def parse_args(argv):
    return sequence_args("python -m bench.mpc_cycle", __doc__.split("\n")[0], argv, (2, 5))


def main(argv=None, out=None) -> list[dict]:
    out = out or sys.stdout
    args = parse_args(argv)
    from importlib import metadata

    for line in header_lines("Laguerre MPC cycle (step + commit) against the bare warm DAQP solve of the same QPs",
                             command_line("bench.mpc_cycle", argv), f"daqp {metadata.version('daqp')}"):
        print(line, file=out)
    arithmetic = "C (runtime._mpc_step) and numpy" if COMPILED_STEP is not None else \
        "numpy only (runtime._mpc_step is not built: the C columns are nan)"
    print(f"{args.cycles} cycles per sequence, {args.repeat} interleaved timed pass(es); kernel arithmetic: {arithmetic}; "
          "noisy single-machine measurements: compare ratios within one run", file=out)
    warm_up(0.1 if args.quick else 0.5)
    rows = measure(args.cycles, args.repeat, TERMS[:2] if args.quick else TERMS)
    print(file=out)
    print(format_table(rows), file=out)
    print(file=out)
    print("bare DAQP: daqp.Model update(f, bupper, blower) + solve() on the recorded QPs, warm; kernel: "
          "MpcKernel.step + commit (estimator, QP vectors, bounds, the same solve through runtime.qp.DaqpSolver, "
          "first move, limit checks, clamp, time update); medians (p99) over all cycles of all passes; "
          "'/ target' below 1 meets step + commit <= 1.5 t_daqp + 5 us.", file=out)
    worst = max(max(r["max_move_diff"] for r in rows), 0.0)
    print(f"checks: the C and numpy kernels' first moves agree to {worst:.1e} du_max; bare solves reproduce the kernel's "
          f"solutions to {max(r['bare_x_diff'] for r in rows):.1e} (relative)", file=out)
    return rows


if __name__ == "__main__":  # pragma: no cover
    main()
