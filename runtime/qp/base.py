"""The QP seam: one small interface, the base class does the timing and the bookkeeping.

Every solver solves the same problem, with ``H`` and ``A`` fixed at construction and only
the vectors changing from cycle to cycle::

    minimize 1/2 x' H x + f' x   subject to   lo <= A x <= hi

``H`` symmetric positive definite (n x n), ``A`` r x n. Rows may be **soft**
(``soft_weight[i] > 0``): row ``i`` may be violated by ``v >= 0`` at a cost ``soft_weight[i] v``
(an exact penalty: when the hard problem is feasible and every weight exceeds the magnitude of
its row's multiplier there, the soft solution is the hard one), so soft rows never make the
problem infeasible; hard rows have weight 0. :meth:`QpSolver.solve` returns a
:class:`QpStatus` as an int and leaves the solution in :attr:`QpSolver.x` (an array owned by
the solver: a persistent buffer, or for DAQP the fresh array its wrapper returns per call, so
read it after each solve rather than holding on to it), the iteration count in
:attr:`~QpSolver.iterations` and the wall time of the call in :attr:`~QpSolver.solve_time_s`.
It never raises: an exception inside a backend, a non-finite solution or an unknown exit code
is ``NUMERICAL``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from enum import IntEnum
from math import isfinite
from time import perf_counter_ns

import numpy as np


class QpStatus(IntEnum):
    """Solve outcomes; only OPTIMAL may be applied."""

    OPTIMAL = 1
    ITERATION_LIMIT = 2  # iteration or sweep cap reached before convergence
    INFEASIBLE = 3
    NUMERICAL = 4  # anything else: backend error, non-finite result, unknown exit code


_OPTIMAL, _NUMERICAL = int(QpStatus.OPTIMAL), int(QpStatus.NUMERICAL)
_LAST = max(int(s) for s in QpStatus)  # len() of an enum costs a metaclass call per solve


class QpSetupError(ValueError):
    """The fixed QP data were rejected at construction (never raised by :meth:`QpSolver.solve`)."""


class QpSolver(ABC):
    """One QP structure (fixed ``H``, ``A``), solved again and again for new ``f``, ``lo``, ``hi``."""

    name: str = "qp"

    def __init__(self, H, A, soft_weight=None):
        """``soft_weight``: one number >= 0 per row of ``A`` (0: hard; module docstring), None: all hard."""
        H = np.array(H, dtype=float)
        A = np.array(A, dtype=float)
        if H.ndim != 2 or H.shape[0] != H.shape[1] or H.shape[0] == 0:
            raise QpSetupError(f"H must be a non-empty square matrix, got shape {H.shape}")
        if A.ndim != 2 or A.shape[1] != H.shape[0]:
            raise QpSetupError(f"A must have {H.shape[0]} columns, got shape {A.shape}")
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(A))):
            raise QpSetupError("H and A must be finite")
        if np.max(np.abs(H - H.T)) > 1e-9 * np.max(np.abs(H)):
            raise QpSetupError("H must be symmetric")
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            raise QpSetupError("H must be positive definite") from None
        w = np.zeros(A.shape[0]) if soft_weight is None else np.array(soft_weight, dtype=float)
        if w.shape != (A.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise QpSetupError(f"soft_weight must be {A.shape[0]} finite numbers >= 0 (one per row of A)")
        H.setflags(write=False)
        A.setflags(write=False)
        w.setflags(write=False)
        self.H, self.A, self.soft_weight = H, A, w
        self.n, self.n_constraints = H.shape[0], A.shape[0]
        self.x = np.zeros(self.n)
        self.status = 0
        self.iterations = 0
        self.solve_time_s = 0.0
        self.calls = 0
        self.status_counts = np.zeros(len(QpStatus) + 1, dtype=np.int64)  # indexed by status

    def solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
        """Solve for this cycle's vectors; returns the status (see the module docstring)."""
        start = perf_counter_ns()
        try:
            status = int(self._solve(f, lo, hi))
        except Exception:  # a backend failure is a status in the loop, never an exception
            status = _NUMERICAL
        if status == _OPTIMAL:
            if not isfinite(sum(self.x.tolist())):  # one pass over n floats
                status = _NUMERICAL
        elif not 1 <= status <= _LAST:
            status = _NUMERICAL
        self.solve_time_s = (perf_counter_ns() - start) * 1e-9
        self.status = status
        self.calls += 1
        self.status_counts[status] += 1
        return status

    @abstractmethod
    def _solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
        """Write the solution into ``self.x`` and ``self.iterations``; return a QpStatus."""
