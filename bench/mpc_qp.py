"""Per-cycle Laguerre MPC time with DAQP, Hildreth, OSQP (warm) and quadprog on the same QPs.

Run ``python -m bench.mpc_qp [--quick] [--cycles N] [--repeat R]``.

Cases: the linearized boiler with an MPC on 1 input (firing rate -> header pressure) and on 2
inputs (feedwater, firing rate -> drum level, header pressure), each with N = 3, 6, 10
Laguerre terms per input (a = 0.7, Np = 100, rate and input limits at instants 0..9: 20 two-sided
constraint rows per input). Tuning: output weights 1e4 on
the header (1/MPa^2) and 100 on the level (1/m^2), R = 0.3 on firing and 1e-3 on feedwater,
CO-boiler limits on firing (0.25..1, 0.016 per 6 s sample), feedwater 0..120 kg/s at 5 kg/s
per sample, so that the rate limits are active through a load transient.

The QP sequence: a reference closed loop (DAQP) of the linearized plant (ZOH, Ts = 6 s)
through a 100 kpph header-load square wave (on at cycle 10, off 100 cycles later, on again
100 cycles after that, ...; quick mode: one step and its removal); every cycle's
measurement and applied input are recorded. Each solver then replays that sequence in its
own ``MpcKernel``, committing the *reference* applied inputs, so every solver sees exactly the
same estimator states and the same QPs. Timed: ``step`` (estimator measurement update, QP
vectors, solve, first move, limit check) plus ``commit`` (estimator time update), per cycle,
with ``time.perf_counter_ns``; median and p99 over all cycles of all repeats, and again over
the *constrained* cycles only (those in which DAQP's solution has an active constraint; in the
others the unconstrained optimum is feasible and every solver's work is small).

Solvers: ``daqp`` (runtime default, warm start from the previous active set), ``hildreth``
(thesis: 38 sweeps, tolerance 1e-7 on the squared multiplier change), ``osqp`` (warm-started
ADMM, eps_abs = eps_rel = 1e-6, no polishing; setup once, only q, l, u updated), ``quadprog``
(Goldfarb-Idnani, H's inverse Cholesky factor precomputed, ``factorized=True``; no warm start
exists). OSQP and quadprog are comparison-only adapters defined here, not runtime solvers.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import osqp
import quadprog
import scipy.linalg
import scipy.sparse as sp
from scipy.signal import cont2discrete

from bench.machine import command_line, header_lines, warm_up
from design.laguerre import MpcTuning, design_laguerre_mpc
from design.plants.boiler_mpc import boiler_mpc_plant
from design.plants.boiler_mpc import CVS, MVS, boiler_mpc_fields
from design.laguerre.emit import mpc_document
from design.linearize import linearize
from protocol.coefficients import parse_coefficients, seal
from runtime.mpc import COMPILED_STEP, MpcKernel
from runtime.qp import DaqpSolver, HildrethSolver, QpSolver, QpStatus
from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader

TS = 6.0
TERMS = (3, 6, 10)
SOLVERS = ("daqp", "hildreth", "osqp", "quadprog")
PERIOD = 200  # cycles of the load square wave (20 min at Ts = 6 s)
CASES = {
    1: dict(mvs=["firing_rate"], cvs=["header_pressure"], R=(0.3,), q=(1e4,),
            u_min=[0.25], u_max=[1.0], du_max=[0.016]),
    2: dict(mvs=["feedwater_flow", "firing_rate"], cvs=["drum_level", "header_pressure"], R=(1e-3, 0.3), q=(100.0, 1e4),
            u_min=[0.0, 0.25], u_max=[120.0, 1.0], du_max=[5.0, 0.016]),
}


class OsqpSolver(QpSolver):
    """OSQP, warm-started, behind the runtime's QP interface (comparison only)."""

    name = "osqp"

    def __init__(self, H, A, eps: float = 1e-6):
        super().__init__(H, A)
        self._solver = osqp.OSQP()
        r = self.n_constraints
        self._solver.setup(P=sp.csc_matrix(np.triu(self.H)), q=np.zeros(self.n), A=sp.csc_matrix(self.A),
                           l=np.full(r, -1e30), u=np.full(r, 1e30), eps_abs=eps, eps_rel=eps,
                           polishing=False, warm_starting=True, verbose=False, max_iter=4000)

    def _solve(self, f, lo, hi) -> int:
        self._solver.update(q=f, l=lo, u=hi)
        result = self._solver.solve(raise_error=False)
        self.iterations = int(result.info.iter)
        if result.info.status not in ("solved", "solved inaccurate"):
            return QpStatus.INFEASIBLE if "infeasible" in result.info.status else QpStatus.ITERATION_LIMIT
        np.copyto(self.x, result.x)
        return QpStatus.OPTIMAL


class QuadprogSolver(QpSolver):
    """quadprog (Goldfarb-Idnani dual active set), H's factor precomputed (comparison only)."""

    name = "quadprog"

    def __init__(self, H, A):
        super().__init__(H, A)
        R = scipy.linalg.cholesky(self.H, lower=False)  # H = R' R
        self._R_inv = scipy.linalg.solve_triangular(R, np.eye(self.n))
        self._C = np.ascontiguousarray(np.vstack([-self.A, self.A]).T)  # C' x >= b
        self._b = np.zeros(2 * self.n_constraints)
        self._a = np.zeros(self.n)

    def _solve(self, f, lo, hi) -> int:
        r = self.n_constraints
        np.negative(hi, out=self._b[:r])
        self._b[r:] = lo
        np.negative(f, out=self._a)
        try:
            x, _, _, iterations, _, _ = quadprog.solve_qp(self._R_inv, self._a, self._C, self._b, 0, True)
        except ValueError:  # "constraints are inconsistent, no solution"
            return QpStatus.INFEASIBLE
        self.iterations = int(iterations[0])
        np.copyto(self.x, x)
        return QpStatus.OPTIMAL


def make(name: str, H, A) -> QpSolver:
    if name == "daqp":
        return DaqpSolver(H, A)
    if name == "hildreth":
        return HildrethSolver(H, A)
    if name == "osqp":
        return OsqpSolver(H, A)
    return QuadprogSolver(H, A)


def coefficient_set(inputs: int, N: int):
    """The MPC of the case, through the coefficient file path the runtime uses."""
    case, model = CASES[inputs], BoilerHeader()
    tuning = MpcTuning(a=(0.7,), N=(N,), Np=100, R=case["R"], q_weights=case["q"])
    design = design_laguerre_mpc(boiler_mpc_plant(case["mvs"], case["cvs"], TS, model), tuning)
    fields = boiler_mpc_fields(model, case["mvs"], case["cvs"], TS, case["u_min"], case["u_max"], case["du_max"])
    return parse_coefficients(seal(mpc_document(design, TS, fields)))


def load_on(k: int, cycles: int) -> bool:
    """The 100 kpph header-load square wave: on from cycle 10 for PERIOD/2 cycles, every PERIOD."""
    period = PERIOD if cycles >= 2 * PERIOD else max(4, cycles // 2)
    return k >= 10 and ((k - 10) % period) < period // 2


def reference_sequence(coeffs, cycles: int):
    """(measurements, applied inputs) per cycle of the DAQP closed loop on the linearized boiler."""
    model = BoilerHeader()
    lin = linearize(model)
    Ad, BEd, Cd, DEd, _ = cont2discrete((lin.A, np.hstack([lin.B, lin.E]), lin.C, np.hstack([lin.D, lin.F])), TS, "zoh")
    point = model.operating_point()
    iu = [MVS.index(b.name) for b in coeffs.outputs]
    iy = [CVS.index(b.name) for b in coeffs.inputs]
    u0, y0 = np.array(point.u), np.array(point.y)
    kernel = MpcKernel(coeffs)
    r = np.array(coeffs.setpoints)
    x, u = np.zeros(11), u0.copy()
    ys, us = [], []
    for k in range(cycles):
        y = y0 + Cd @ x + DEd[:, :3] @ (u - u0)
        u[iu] = kernel.step(y[iy], r)
        kernel.commit(u[iu])
        load = 100.0 * KPPH_TO_KG_S if load_on(k, cycles) else 0.0
        x = Ad @ x + BEd[:, :3] @ (u - u0) + BEd[:, 3] * load
        ys.append(y[iy].copy())
        us.append(u[iu].copy())
    return np.array(ys), np.array(us)


def replay(coeffs, solver_name: str, ys, us, repeat: int) -> dict:
    """Time step + commit per cycle; first moves, statuses and iterations of the first pass."""
    c = coeffs.controller
    kernel = MpcKernel(coeffs, solver=make(solver_name, c.Omega, np.vstack([c.M_du, c.M_u])))
    r = np.array(coeffs.setpoints)
    times, qp_times = [], []
    moves = np.zeros_like(us)
    statuses = np.zeros(len(ys), dtype=int)
    iterations = np.zeros(len(ys), dtype=int)
    active = np.zeros(len(ys), dtype=bool)
    safe = 0
    for rep in range(repeat):
        kernel.reset()
        for k in range(len(ys)):
            t0 = time.perf_counter_ns()
            u = kernel.step(ys[k], r)
            kernel.commit(us[k])
            t1 = time.perf_counter_ns()
            times.append(t1 - t0)
            qp_times.append(kernel.solve_time_s * 1e9)
            if rep == 0:
                moves[k] = u - (us[k - 1] if k else coeffs.u0)
                statuses[k], iterations[k] = kernel.solver_status, kernel.solver_iterations
                active[k] = solver_name == "daqp" and bool(np.any(kernel.solver.multipliers != 0))
                safe += kernel.safe_move
    return {"times_ns": np.array(times), "qp_ns": np.array(qp_times), "moves": moves, "statuses": statuses,
            "iterations": iterations, "safe_moves": safe, "active": active}


def measure(cycles: int, repeat: int, terms=TERMS) -> list[dict]:
    rows = []
    for inputs in (1, 2):
        for N in terms:
            coeffs = coefficient_set(inputs, N)
            ys, us = reference_sequence(coeffs, cycles)
            results = {name: replay(coeffs, name, ys, us, repeat) for name in SOLVERS}
            base = results["daqp"]
            base_median = float(np.median(base["times_ns"]))
            base_p99 = float(np.percentile(base["times_ns"], 99))
            rate_limited = int(np.sum(np.max(np.abs(np.diff(np.vstack([coeffs.u0, us]), axis=0)) / coeffs.du_max,
                                             axis=1) > 1 - 1e-6))
            active = int(base["active"].sum())
            mask = np.tile(base["active"], repeat)
            base_c = float(np.median(base["times_ns"][mask])) if mask.any() else float("nan")
            for name in SOLVERS:
                res = results[name]
                median, p99 = float(np.median(res["times_ns"])), float(np.percentile(res["times_ns"], 99))
                con = res["times_ns"][mask]
                con_median = float(np.median(con)) if con.size else float("nan")
                con_p99 = float(np.percentile(con, 99)) if con.size else float("nan")
                capped = res["statuses"] == QpStatus.ITERATION_LIMIT
                move_diff = float(np.max(np.abs(res["moves"] - base["moves"]) / coeffs.du_max))
                rows.append({
                    "inputs": inputs, "N": N, "n_eta": coeffs.controller.n_eta,
                    "constraints": 2 * coeffs.controller.M_du.shape[0], "solver": name, "cycles": len(ys),
                    "rate_limited_cycles": rate_limited, "active_cycles": active,
                    "median_us": median / 1e3, "p99_us": p99 / 1e3,
                    "qp_median_us": float(np.median(res["qp_ns"])) / 1e3,
                    "ratio_median": median / base_median, "ratio_p99": p99 / base_p99,
                    "constrained_median_us": con_median / 1e3, "constrained_p99_us": con_p99 / 1e3,
                    "constrained_ratio": con_median / base_c,
                    "constrained_qp_median_us": float(np.median(res["qp_ns"][mask])) / 1e3 if con.size else float("nan"),
                    "capped_fraction": float(np.mean(capped)),
                    "capped_of_constrained": float(np.mean(capped[base["active"]])) if base["active"].any() else 0.0,
                    "safe_moves": int(res["safe_moves"]), "max_iterations": int(res["iterations"].max()),
                    "max_move_diff": move_diff,
                })
    return rows


def format_table(rows: list[dict]) -> str:
    lines = ["| inputs | N per input | n_eta | constraint rows | solver | median us | p99 us | median / DAQP | "
             "constrained: median us | p99 us | median / DAQP | QP only median us | cap hit, all (constrained) | "
             "safe moves | max iterations | max first-move diff to DAQP (du_max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['inputs']} | {r['N']} | {r['n_eta']} | {r['constraints']} | {r['solver']} | {r['median_us']:.1f} | "
            f"{r['p99_us']:.1f} | {r['ratio_median']:.2f} | {r['constrained_median_us']:.1f} | "
            f"{r['constrained_p99_us']:.1f} | {r['constrained_ratio']:.2f} | {r['constrained_qp_median_us']:.1f} | "
            f"{r['capped_fraction']:.1%} ({r['capped_of_constrained']:.0%}) | {r['safe_moves']} | "
            f"{r['max_iterations']} | {r['max_move_diff']:.1e} |")
    return "\n".join(lines)


def sequence_args(prog: str, description: str, argv, repeat: tuple[int, int]):
    """``--quick`` (40 cycles, N = 3 and 6), ``--cycles N`` (default 600), ``--repeat R``
    (``repeat``: the quick and the full default) for a bench over this module's QP sequences."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--quick", action="store_true", help=f"40 cycles, N = 3 and 6, {repeat[0]} pass(es) (CI)")
    parser.add_argument("--cycles", type=int, help="cycles in the QP sequence (default 600)")
    parser.add_argument("--repeat", type=int, help=f"timed passes over the sequence (default {repeat[1]})")
    args = parser.parse_args(argv)
    args.cycles = args.cycles or (40 if args.quick else 600)
    args.repeat = args.repeat or repeat[0 if args.quick else 1]
    if args.cycles < 12 or args.repeat < 1:
        parser.error("--cycles must be >= 12 (the load step is at cycle 10) and --repeat >= 1")
    return args


def parse_args(argv):
    return sequence_args("python -m bench.mpc_qp", __doc__.split("\n")[0], argv, (1, 3))


def main(argv=None, out=None) -> list[dict]:
    out = out or sys.stdout
    args = parse_args(argv)
    from importlib import metadata

    versions = ", ".join(f"{p} {metadata.version(p)}" for p in ("daqp", "osqp", "quadprog"))
    for line in header_lines("Laguerre MPC per cycle: DAQP, Hildreth, OSQP (warm), quadprog on the same QPs",
                             command_line("bench.mpc_qp", argv), versions):
        print(line, file=out)
    arithmetic = "C (runtime._mpc_step)" if COMPILED_STEP is not None else "numpy (runtime._mpc_step is not built)"
    print(f"{args.cycles} cycles per sequence (100 kpph header-load square wave from cycle 10), {args.repeat} "
          f"timed pass(es); kernel arithmetic: {arithmetic}; noisy single-machine measurements: compare ratios within "
          "one run", file=out)
    warm_up(0.1 if args.quick else 0.5)
    rows = measure(args.cycles, args.repeat, TERMS[:2] if args.quick else TERMS)
    print(file=out)
    print(format_table(rows), file=out)
    print(file=out)
    print("median / p99 us: MpcKernel.step + commit per cycle (estimator, QP vectors, solve, first move, "
          "limit check, time update), over all cycles and over the constrained ones (DAQP's solution has an active "
          "constraint); QP only: the solver call alone, constrained cycles; ratios: this solver over DAQP, same "
          "run; cap hit: cycles ending in ITERATION_LIMIT (Hildreth: its 38-sweep cap), of all cycles and of the "
          "constrained ones; safe moves: cycles the kernel "
          "fell back (clamped unconstrained move); max first-move diff: largest |du - du_DAQP| over the "
          "sequence, in units of the rate limit.", file=out)
    for inputs in (1, 2):
        sel = [r for r in rows if r["inputs"] == inputs]
        for r in sel:
            if r["solver"] == "daqp":
                print(f"{inputs} input(s), N = {r['N']}: constraints active (DAQP multipliers) in {r['active_cycles']} "
                      f"of {r['cycles']} cycles, the applied move on its rate limit in {r['rate_limited_cycles']}", file=out)
    return rows


if __name__ == "__main__":  # pragma: no cover
    main()
