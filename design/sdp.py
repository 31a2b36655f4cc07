"""Solving a cvxpy problem with a fallback solver, and what the solve reports; shared by the
LMI syntheses (design/lmi) and the mu tools (design/mu)."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp

SOLVED = ("optimal", "optimal_inaccurate")


@dataclass(frozen=True)
class SolveInfo:
    status: str
    solver: str
    solve_time_s: float  # the whole problem.solve() call, cvxpy compilation included
    attempts: tuple[str, ...] = field(default_factory=tuple)
    stats: dict = field(default_factory=dict)  # see problem_stats()


def problem_stats(problem: cp.Problem) -> dict:
    """Size and time split of a solved problem: free scalar variables, summed LMI dimension,
    cvxpy compile seconds and the solver's own seconds (None when not reported)."""
    variables = 0
    for v in problem.variables():
        k = v.shape[0] if v.ndim == 2 else 0
        variables += k * (k + 1) // 2 if v.attributes.get("symmetric") and v.ndim == 2 else int(v.size)
    lmi_dim = sum(c.args[0].shape[0] for c in problem.constraints if isinstance(c, cp.constraints.PSD))
    stats = problem.solver_stats
    return {
        "variables": variables,
        "lmi_dim": lmi_dim,
        "compile_s": getattr(problem, "compilation_time", None),
        "solver_s": getattr(stats, "solve_time", None) if stats is not None else None,
    }


def solve(problem: cp.Problem, solver: str = "CLARABEL", fallback: str | None = "SCS") -> SolveInfo:
    """Solve with ``solver``; on failure or an unsolved status, retry with ``fallback``."""
    attempts = []
    t0 = time.perf_counter()
    for name in (solver, fallback):
        if name is None:
            continue
        try:
            # An inaccurate solve is recorded (solver_status) and judged by the independent
            # checks, so cvxpy's warning about it is silenced here.
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                problem.solve(solver=name)
        except cp.error.SolverError as exc:
            attempts.append(f"{name}: {exc}")
            continue
        attempts.append(f"{name}: {problem.status}")
        if problem.status in SOLVED or problem.status in ("infeasible", "infeasible_inaccurate"):
            return SolveInfo(problem.status, name, time.perf_counter() - t0, tuple(attempts), problem_stats(problem))
    return SolveInfo(problem.status or "solver_error", attempts[-1].split(":")[0], time.perf_counter() - t0, tuple(attempts))
