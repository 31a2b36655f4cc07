"""How LMI synthesis time grows with the number of subsystems.

Run ``python -m bench.lmi_scaling [--quick] [--sizes 2,4,8,16] [--repeat R]``.

The plant: a chain of N coupled inverted pendula, the digest's two-pendulum case (docs/lmi.md,
section 3c) extended to N. Subsystem i (0-based) has the states ``(x_i1, x_i2)`` (angle and
rate, plant states ``2i`` and ``2i + 1``), one input and one output::

    A_i = [[0, 1], [1, 0]],   B_i = [0; 1],   C_i = [1, 0].

Neighbours i and i + 1 are joined by a spring of stiffness e in [0, 1]; subsystem i feels

    h_i = [0; sum over neighbours j of (x_j1 - x_i1)] e,

(the end pendula have one neighbour, the inner ones two). So ``G = I_2N`` and ``H_i`` is the
``1 x 2N`` row with ``-(number of neighbours)`` at ``x_i1`` and ``+1`` at each neighbour's
``x_j1``: ``h_i' h_i = e^2 (H_i x)^2 <= alpha_i^2 (H_i x)^2`` for every ``e <= alpha_i``, so
``alpha_i >= 1`` certifies the full spring. For N = 2 this is exactly the case of
tests/design/test_lmi_synthesis.py (``H_1 = [-1, 0, 1, 0]``, ``H_2 = [1, 0, -1, 0]``). The
synthesis sees the decoupled ``A = blockdiag(A_i)``; the coupled plant at e = 1
(``A + G [H_1; 0; H_2; 0; ...]``, i.e. row ``2i + 1`` gets ``H_i``) is passed as ``nominal``
for the independent eigenvalue check. Partition: subsystem i owns states (2i, 2i+1), input i
and output i.

For each N, ``static_state_feedback`` and ``dynamic_output_feedback`` are run with the
controller region ``PoleRegion.from_angle(a_min=0.5, w_nmax=6.3, theta=pi/4)``; each is timed
R times (``time.perf_counter`` around the whole call: building the cvxpy problem, cvxpy's
compilation, Clarabel, controller recovery and the numpy checks) and the best wall time is kept.
One untimed run of each method at the smallest size comes first, so imports and first-call
caches do not land in the baseline. Recorded per row: status, solver, wall s, ``solve s``
(``result.solve_time_s``: the ``problem.solve()`` call, cvxpy compilation included), and, read
from ``result.problem`` (``design.sdp.problem_stats``), the split of that into cvxpy
compilation and Clarabel's own solve time, the number of free scalar decision variables
(a symmetric k x k block counts k(k+1)/2) and the summed dimension of the LMIs; then the
smallest alpha_i and the closed-loop largest real part (decoupled plant, and the coupled
nominal plant). The ratio column is time(N) / time(previous N) (per doubling for the default
sizes), the exponent ``log(ratio) / log(N / previous N)`` (log2 of the ratio for doublings);
the smallest N is the baseline, from the same run. Times are noisy single-machine measurements.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
import time
import warnings
from dataclasses import dataclass

import numpy as np

from bench.machine import machine as _machine
from design.lmi.common import NominalPlant, Partition, SynthesisError
from design.lmi.dof import dynamic_output_feedback
from design.lmi.regions import PoleRegion
from design.lmi.static_sf import static_state_feedback

DEFAULT_SIZES = (2, 4, 8, 16)
QUICK_SIZES = (2, 4)
DEFAULT_REPEAT = 3
REGION = PoleRegion.from_angle(a_min=0.5, w_nmax=6.3, theta=math.pi / 4)
METHODS = ("static-sf", "dof")


@dataclass(frozen=True)
class Chain:
    """The N-pendulum chain in the form the syntheses take."""

    N: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    G: np.ndarray
    H: tuple[np.ndarray, ...]
    partition: Partition
    nominal: NominalPlant


def pendulum_chain(N: int) -> Chain:
    """N inverted pendula in a line, neighbours coupled by a spring (module docstring)."""
    if N < 1:
        raise ValueError(f"N must be >= 1, got {N}")
    n = 2 * N
    A = np.kron(np.eye(N), np.array([[0.0, 1.0], [1.0, 0.0]]))
    B = np.kron(np.eye(N), np.array([[0.0], [1.0]]))
    C = np.kron(np.eye(N), np.array([[1.0, 0.0]]))
    H = []
    for i in range(N):
        neighbours = [j for j in (i - 1, i + 1) if 0 <= j < N]
        h = np.zeros((1, n))
        h[0, 2 * i] = -len(neighbours)
        for j in neighbours:
            h[0, 2 * j] = 1.0
        H.append(h)
    coupling = np.zeros((n, n))
    for i, h in enumerate(H):
        coupling[2 * i + 1] = h[0]  # G = I: h_i enters the rate equation of pendulum i, e = 1
    partition = Partition(
        tuple((2 * i, 2 * i + 1) for i in range(N)), tuple((i,) for i in range(N)), tuple((i,) for i in range(N))
    )
    return Chain(N, A, B, C, np.eye(n), tuple(H), partition, NominalPlant(A + coupling, B, C))


def _run(method: str, plant: Chain):
    if method == "static-sf":
        return static_state_feedback(plant.A, plant.B, plant.G, plant.H, plant.partition, REGION, nominal=plant.nominal)
    if method == "dof":
        return dynamic_output_feedback(
            plant.A, plant.B, plant.C, plant.G, plant.H, plant.partition, REGION, nominal=plant.nominal
        )
    raise ValueError(f"unknown method {method!r}")


def measure(method: str, plant: Chain, repeat: int) -> dict:
    """Best-of-``repeat`` wall time of one synthesis, with the figures of that best run."""
    best = None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        try:
            result, error = _run(method, plant), None
        except SynthesisError as exc:  # includes SynthesisCheckError: the result was refused
            result, error = None, exc
        wall = time.perf_counter() - t0
        if best is None or wall < best["wall_s"]:
            best = {"wall_s": wall, "result": result, "error": error}
    r = best["result"]
    row = {"N": plant.N, "states": plant.A.shape[0], "method": method, "wall_s": best["wall_s"]}
    if r is None:
        row.update(status=f"refused: {best['error']}", solver="", solve_s=None, min_alpha=None,
                   max_real=None, nominal_max_real=None)
    else:
        alphas = [a for a in r.alpha if a is not None]
        row.update(
            status=r.status, solver=r.solver, solve_s=r.solve_time_s,
            min_alpha=min(alphas) if alphas else None,
            max_real=r.checks.get("closed_loop_max_real"),
            nominal_max_real=r.checks.get("nominal_closed_loop_max_real"),
        )
    stats = r.problem if r is not None else {}
    row.update(variables=stats.get("variables"), lmi_dim=stats.get("lmi_dim"),
               compile_s=stats.get("compile_s"), clarabel_s=stats.get("solver_s"))
    return row


def add_growth(rows: list[dict]) -> list[dict]:
    """Ratio to the previous size of the same method, and the empirical exponent."""
    previous: dict[str, dict] = {}
    for row in rows:
        prev = previous.get(row["method"])
        if prev is None:
            row["ratio"] = row["exponent"] = None
        else:
            row["ratio"] = row["wall_s"] / prev["wall_s"]
            row["exponent"] = math.log(row["ratio"]) / math.log(row["N"] / prev["N"])
        previous[row["method"]] = row
    return rows


def machine() -> dict:
    """bench.machine's description plus the solver versions this benchmark depends on."""
    import cvxpy

    try:
        import clarabel

        clarabel_version = getattr(clarabel, "__version__", "?")
    except ImportError:
        clarabel_version = "not installed"
    info = _machine()
    info["software"] = (f"Python {info['python']}, numpy {info['numpy']}, cvxpy {cvxpy.__version__}, "
                        f"clarabel {clarabel_version}")
    return info


def _f(x, fmt):
    return "n/a" if x is None else format(x, fmt)


def format_table(rows: list[dict]) -> str:
    """The result table as Markdown (also readable as plain text)."""
    head = ("| N | states | method | status | wall s | ratio | exponent | solve s | compile s | clarabel s "
            "| vars | LMI dim | min alpha | max Re (decoupled / coupled) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['N']} | {r['states']} | {r['method']} | {r['status']} | {r['wall_s']:.3f} "
            f"| {_f(r['ratio'], '.2f') if r['ratio'] is not None else 'baseline'} | {_f(r['exponent'], '.2f')} "
            f"| {_f(r['solve_s'], '.3f')} | {_f(r['compile_s'], '.3f')} | {_f(r['clarabel_s'], '.3f')} "
            f"| {_f(r['variables'], 'd')} | {_f(r['lmi_dim'], 'd')} | {_f(r['min_alpha'], '.4f')} "
            f"| {_f(r['max_real'], '.3f')} / {_f(r['nominal_max_real'], '.3f')} |"
        )
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.lmi_scaling", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"sizes {','.join(map(str, QUICK_SIZES))}, repeat 1")
    parser.add_argument("--sizes", help=f"comma-separated N (default {','.join(map(str, DEFAULT_SIZES))})")
    parser.add_argument("--repeat", type=int, help=f"best of R runs (default {DEFAULT_REPEAT}; quick 1)")
    args = parser.parse_args(argv)
    if args.sizes:
        try:
            args.sizes = tuple(int(s) for s in args.sizes.split(",") if s.strip())
        except ValueError:
            parser.error(f"--sizes: comma-separated integers expected, got {args.sizes!r}")
        if not args.sizes or min(args.sizes) < 1 or list(args.sizes) != sorted(set(args.sizes)):
            parser.error("--sizes: increasing positive integers expected")
    else:
        args.sizes = QUICK_SIZES if args.quick else DEFAULT_SIZES
    if args.repeat is None:
        args.repeat = 1 if args.quick else DEFAULT_REPEAT
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    return args


def main(argv=None, out=None) -> list[dict]:
    """Run the benchmark, print the report, return the rows (one per size and method)."""
    out = out or sys.stdout
    args = parse_args(argv)
    info = machine()
    given = sys.argv[1:] if argv is None else list(argv)
    command = " ".join(["python -m bench.lmi_scaling", *given])
    print(f"LMI synthesis scaling: chain of N coupled inverted pendula, region {REGION.as_dict()}", file=out)
    print(f"command: {command}", file=out)
    print(f"date: {_dt.datetime.now().astimezone().isoformat(timespec='seconds')}", file=out)
    cores = f"{info['physical_cores']} physical core(s), " if info["physical_cores"] else ""
    print(f"machine: {info['cpu']}, {cores}{info['logical_cpus']} logical CPU(s) ({info['usable_cpus']} usable)",
          file=out)
    print(f"software: {info['software']}", file=out)
    print(f"sizes {','.join(map(str, args.sizes))}, best of {args.repeat}; one untimed warm-up run per method "
          f"at N={args.sizes[0]}", file=out, flush=True)

    rows = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        warm = pendulum_chain(args.sizes[0])
        for method in METHODS:
            measure(method, warm, 1)
        for N in args.sizes:
            plant = pendulum_chain(N)
            for method in METHODS:
                row = measure(method, plant, args.repeat)
                rows.append(row)
                print(f"  N={N:<3d} {method:<9s} {row['status']}  {row['wall_s']:.3f} s", file=out, flush=True)
    rows.sort(key=lambda r: (METHODS.index(r["method"]), r["N"]))
    add_growth(rows)
    print(file=out)
    print(format_table(rows), file=out)
    print(file=out)
    print("wall s: whole call, best of R; ratio: wall(N) / wall(previous N) of the same method, the smallest N "
          "is the baseline; exponent: log(ratio) / log(N / previous N). solve s: result.solve_time_s (the "
          "problem.solve() call: compile s + clarabel s + cvxpy's unpacking). vars: free scalar decision "
          "variables; LMI dim: summed size of the LMI blocks. max Re: closed-loop largest real part on the "
          "decoupled plant / the coupled plant at e = 1.", file=out)
    print("Figures are noisy single-machine measurements: compare ratios within one run, not absolute seconds "
          "across machines.", file=out)
    distinct = sorted({str(w.message).split(".")[0] for w in caught if issubclass(w.category, UserWarning)})
    for message in distinct:
        print(f"cvxpy warned (during the runs): {message}.", file=out)
    return rows


if __name__ == "__main__":
    main()
