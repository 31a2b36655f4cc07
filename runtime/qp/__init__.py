"""QP solvers for the MPC kernel behind one interface (:class:`QpSolver`), chosen by :class:`QpConfig`.

``base`` (the interface, statuses, timing), ``daqp_solver`` (DAQP, the default),
``hildreth`` (the thesis's procedure). Solvers used only for comparison (OSQP, quadprog)
live with the benchmark (``bench/mpc_qp.py``), not in the runtime.
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.qp.base import QpSetupError, QpSolver, QpStatus
from runtime.qp.daqp_solver import DaqpSolver
from runtime.qp.hildreth import THESIS_SWEEPS, THESIS_TOLERANCE, HildrethSolver

SOLVERS = ("daqp", "hildreth")
FALLBACKS = ("clamped", "hold", "iterate")


@dataclass(frozen=True)
class QpConfig:
    """Which solver, its limits, and the MPC kernel's safe move when a solve fails.

    DAQP: ``iteration_limit``, else one from ``budget_s`` (seconds of solver time per cycle;
    None: 1 ms). Hildreth: ``max_sweeps``, ``tolerance``. ``fallback``: ``"clamped"`` (the
    unconstrained first move clamped to the limits), ``"hold"`` (no move) or ``"iterate"``
    (the solver's last iterate's first move, clamped: what the thesis does with Hildreth at
    its sweep cap). Every fallback is flagged and counted by the kernel.
    """

    solver: str = "daqp"
    budget_s: float | None = None
    iteration_limit: int | None = None
    max_sweeps: int = THESIS_SWEEPS
    tolerance: float = THESIS_TOLERANCE
    fallback: str = "clamped"

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise QpSetupError(f"unknown QP solver {self.solver!r}; known: {', '.join(SOLVERS)}")
        if self.fallback not in FALLBACKS:
            raise QpSetupError(f"unknown fallback {self.fallback!r}; known: {', '.join(FALLBACKS)}")


def make_solver(config: QpConfig, H, A, soft_weight=None) -> QpSolver:
    """The configured solver for ``min 1/2 x'Hx + f'x, lo <= A x <= hi``; ``soft_weight``: per
    row, 0 hard, > 0 the exact-penalty weight of a soft row (:mod:`runtime.qp.base`)."""
    if config.solver == "daqp":
        return DaqpSolver(H, A, iteration_limit=config.iteration_limit, budget_s=config.budget_s,
                          soft_weight=soft_weight)
    return HildrethSolver(H, A, max_sweeps=config.max_sweeps, tolerance=config.tolerance, soft_weight=soft_weight)


__all__ = ["FALLBACKS", "DaqpSolver", "HildrethSolver", "QpConfig", "QpSetupError", "QpSolver", "QpStatus", "SOLVERS", "make_solver"]
