"""DAQP (dual active-set, Arnstrom et al.), the default MPC solver: warm-started, iteration-capped.

One ``daqp.Model`` is set up at construction with ``H`` and ``A`` (DAQP factorizes ``H``
there, once); each solve only updates ``f`` and the bounds, and DAQP starts from the previous
active set, which in receding-horizon use is usually the next one too (about one iteration).

The iteration limit comes from the cycle budget: ``iteration_limit = budget_s /
SECONDS_PER_ITERATION``, or is given directly. ``SECONDS_PER_ITERATION = 1 us`` is a nominal
figure from this project's 2-vCPU machine (docs/mpc.md: DAQP's own solve time per iteration
of a cold solve, median 0.35 us at 6 variables / 20 constraint rows and 0.75 us at 20 / 40,
up to 3 us on a loaded machine). It bounds the solver's iterations, i.e. its work, not the
wall time of the call: the Python wrapper adds a few microseconds per call. At the limit
DAQP stops and the kernel applies its safe move.

The call path, from the wrapper's source (daqp 0.11, ``daqp.Model``, Cython): ``update(f=...,
bupper=..., blower=...)`` keeps a typed memoryview of each array it is given (no copy when it
is already contiguous float64) and refreshes DAQP's internal form of the vectors in C;
``solve()`` runs the warm-started solve in the workspace allocated at ``setup`` and returns a
copy of the solution and of the multipliers plus an info dict. Those returned objects are the
one allocation in the MPC cycle (freed the cycle after); the arrays are taken as :attr:`x` and
:attr:`multipliers` as they are, not copied again. Calling DAQP's C functions directly (ctypes on the module's exported
symbols) would skip the dict and the copies but depends on the layout of DAQP's workspace
struct, which is not a published interface: a version change would corrupt memory silently.

Soft rows use DAQP's own soft constraints (``sense`` 8, weights by ``Model.soft_weights``,
daqp 0.11): the QP keeps its variables and rows (no slack variables, no larger ``H``), and
DAQP's dual active set bounds a soft row's multiplier by its weight. DAQP's penalty on a
violation ``v`` of soft row ``i`` is ``w_i v + v^2 / (2 rho_i)``: the linear part is the exact
penalty, the quadratic part (``rho`` = :data:`SOFT_RHO`, signal units squared per cost unit)
only keeps the slack's direction regular; at 0.1 signal units it adds 5e-7 cost units.
Measured against an explicit-slack formulation (Clarabel) on random QPs with infeasible soft
rows: solutions agree to 2e-10 relative; a ``rho`` of 1e9 made DAQP cycle.
"""

from __future__ import annotations

import daqp
import numpy as np

from runtime.qp.base import QpSetupError, QpSolver, QpStatus

SECONDS_PER_ITERATION = 1e-6
DEFAULT_BUDGET_S = 1e-3
_INF = 1e30  # DAQP's infinity
SOFT_RHO = 1e4  # reciprocal quadratic weight of a soft row's violation (module docstring)
_SOFT_SENSE = 8  # DAQP: soft constraint
_EXIT = {1: int(QpStatus.OPTIMAL), 2: int(QpStatus.OPTIMAL), -1: int(QpStatus.INFEASIBLE),
         -4: int(QpStatus.ITERATION_LIMIT)}
_NUMERICAL = int(QpStatus.NUMERICAL)


def iteration_limit_for_budget(budget_s: float) -> int:
    """The DAQP iteration cap that fits ``budget_s`` seconds of solver time (at least 1)."""
    if not budget_s > 0:
        raise QpSetupError(f"budget_s must be > 0 s, got {budget_s!r}")
    return max(1, int(budget_s / SECONDS_PER_ITERATION))


class DaqpSolver(QpSolver):
    """DAQP behind :class:`~runtime.qp.base.QpSolver`; ``primal_tol`` is its feasibility tolerance."""

    name = "daqp"

    def __init__(self, H, A, iteration_limit: int | None = None, budget_s: float | None = None,
                 primal_tol: float = 1e-9, soft_weight=None):
        super().__init__(H, A, soft_weight)
        if iteration_limit is None:
            iteration_limit = iteration_limit_for_budget(DEFAULT_BUDGET_S if budget_s is None else budget_s)
        if isinstance(iteration_limit, bool) or not isinstance(iteration_limit, int) or iteration_limit < 1:
            raise QpSetupError(f"iteration_limit must be an integer >= 1, got {iteration_limit!r}")
        self.iteration_limit, self.primal_tol = iteration_limit, primal_tol
        self._model = daqp.Model()
        r = self.n_constraints
        # DAQP wants writable buffers; it gets its own copies (the solver keeps H, A read-only).
        soft = self.soft_weight > 0
        sense = np.where(soft, _SOFT_SENSE, 0).astype(np.int32)
        flag, _ = self._model.setup(np.array(self.H), np.zeros(self.n), np.array(self.A), np.full(r, _INF),
                                    np.full(r, -_INF), sense)
        if flag < 0:
            raise QpSetupError(f"DAQP setup failed (exit flag {flag})")
        if soft.any():
            rho = np.where(soft, SOFT_RHO, 1e-6)  # hard rows: DAQP's default, unused
            w = np.array(self.soft_weight)
            self._model.soft_weights(rho_l=rho, rho_u=rho.copy(), w_l=w, w_u=w.copy())
        self._model.settings = {"iter_limit": iteration_limit, "primal_tol": primal_tol}
        self._update, self._solve_model = self._model.update, self._model.solve
        self.exit_flag = 0
        self.multipliers = np.zeros(r)

    def _solve(self, f, lo, hi) -> int:
        self._update(f=f, bupper=hi, blower=lo)
        self.x, _, flag, info = self._solve_model()
        self.exit_flag = flag
        self.iterations = info["iterations"]
        self.multipliers = info["lam"]
        return _EXIT.get(flag, _NUMERICAL)
