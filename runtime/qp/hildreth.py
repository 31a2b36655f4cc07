"""Hildreth's quadratic programming procedure, as in the thesis (after L. Wang 2009, ``QPhild``).

The two-sided constraints become one-sided, ``M x <= b`` with ``M = [A; -A]``,
``b = [hi; -lo]``. If the unconstrained optimum ``x_u = -H^-1 f`` satisfies them, it is the
answer (no sweep). Otherwise the dual ``min_{lambda >= 0} 1/2 lambda' P lambda + lambda' K``,
``P = M H^-1 M'``, ``K = b - M x_u``, is solved by Gauss-Seidel coordinate sweeps
``lambda_i = max(0, -(K_i + sum_{j != i} P_ij lambda_j) / P_ii)`` from ``lambda = 0``, until
the squared change of ``lambda`` over a sweep is below ``tolerance`` (the thesis's
``10e-8``, i.e. 1e-7) or ``max_sweeps`` sweeps are done (the thesis: 38). Then
``x = x_u - H^-1 M' lambda``.

What numpy does here: ``H^-1``, ``P`` and ``H^-1 M'`` are formed once at construction; the
unconstrained check, the dual vector, the convergence measure and the recovery are vector
operations; inside a sweep the gradient ``g = K + P lambda`` is kept up to date by one
vectorized column update per coordinate that moves. The coordinate decisions themselves are
sequential (that is Gauss-Seidel), so they stay a Python loop: about 1 us per coordinate
here, which is why this solver is the thesis-faithful reference and DAQP the default.
A sweep cap reached is ``ITERATION_LIMIT``; the kernel then applies its safe move.

Soft rows (exact penalty ``w v``, :mod:`runtime.qp.base`): the dual of the penalty is a box,
``0 <= lambda_i <= w_i``, so a coordinate step is clipped at ``w_i`` as well as at 0; nothing
else changes. (DAQP adds a negligible quadratic term, ``runtime.qp.daqp_solver.SOFT_RHO``.)
"""

from __future__ import annotations

import numpy as np

from runtime.qp.base import QpSetupError, QpSolver, QpStatus

THESIS_SWEEPS = 38
THESIS_TOLERANCE = 1e-7
_OPTIMAL, _LIMIT = int(QpStatus.OPTIMAL), int(QpStatus.ITERATION_LIMIT)


class HildrethSolver(QpSolver):
    """Hildreth's procedure behind :class:`~runtime.qp.base.QpSolver` (module docstring)."""

    name = "hildreth"

    def __init__(self, H, A, max_sweeps: int = THESIS_SWEEPS, tolerance: float = THESIS_TOLERANCE,
                 soft_weight=None):
        super().__init__(H, A, soft_weight)
        if isinstance(max_sweeps, bool) or not isinstance(max_sweeps, int) or max_sweeps < 1:
            raise QpSetupError(f"max_sweeps must be an integer >= 1, got {max_sweeps!r}")
        if not (isinstance(tolerance, (int, float)) and tolerance > 0):
            raise QpSetupError(f"tolerance must be a number > 0, got {tolerance!r}")
        self.max_sweeps, self.tolerance = max_sweeps, float(tolerance)
        r = self.n_constraints
        M = np.vstack([self.A, -self.A])
        # Imported at set-up, never per cycle: scipy costs a third of a second at start-up, and
        # only a Hildreth run needs it (a cycle log names QP statuses, which loads this package).
        import scipy.linalg

        H_inv = scipy.linalg.cho_solve(scipy.linalg.cho_factor(self.H), np.eye(self.n))
        self._M = M
        self._H_inv = H_inv
        self._G = np.ascontiguousarray(H_inv @ M.T)  # x = x_u - G lambda
        P = M @ self._G
        self._P = np.ascontiguousarray(0.5 * (P + P.T))
        d = np.diag(self._P)
        # A zero constraint row has P_ii = 0: its multiplier cannot move (it stays 0).
        live = d > 1e-14 * max(float(d.max()), 1e-300)
        self._coords = [int(i) for i in np.flatnonzero(live)]
        self._inv_d = [1.0 / float(d[i]) for i in self._coords]
        self._cols = [self._P[i] for i in self._coords]  # P symmetric: row i is column i
        cap = np.concatenate([self.soft_weight, self.soft_weight])  # one-sided rows: [upper; lower]
        self._caps = [float(cap[i]) if cap[i] > 0 else float("inf") for i in self._coords]
        self._xu = np.zeros(self.n)
        self._b = np.zeros(2 * r)
        self._K = np.zeros(2 * r)
        self._g = np.zeros(2 * r)
        self._lam = np.zeros(2 * r)
        self._lam_prev = np.zeros(2 * r)
        self._tmp = np.zeros(2 * r)
        self._dx = np.zeros(self.n)
        self.multipliers = self._lam  # one-sided: [upper rows; lower rows]
        self.converged = False

    def _solve(self, f, lo, hi) -> int:
        r = self.n_constraints
        np.dot(self._H_inv, f, out=self._xu)
        np.negative(self._xu, out=self._xu)
        self._b[:r] = hi
        np.negative(lo, out=self._b[r:])
        np.dot(self._M, self._xu, out=self._tmp)
        np.subtract(self._b, self._tmp, out=self._K)
        self._lam.fill(0.0)
        if self._K.min() >= 0.0:  # the unconstrained optimum is feasible
            np.copyto(self.x, self._xu)
            self.iterations = 0
            self.converged = True
            return _OPTIMAL
        g, lam, tmp = self._g, self._lam, self._tmp
        np.copyto(g, self._K)
        coords, inv_d, cols, caps = self._coords, self._inv_d, self._cols, self._caps
        sweeps, converged = 0, False
        while sweeps < self.max_sweeps:
            sweeps += 1
            np.copyto(self._lam_prev, lam)
            for k, i in enumerate(coords):
                old = lam.item(i)
                new = old - g.item(i) * inv_d[k]
                if new < 0.0:
                    new = 0.0
                elif new > caps[k]:
                    new = caps[k]
                if new != old:
                    lam[i] = new
                    np.multiply(cols[k], new - old, out=tmp)
                    np.add(g, tmp, out=g)
            np.subtract(lam, self._lam_prev, out=tmp)
            if float(np.dot(tmp, tmp)) < self.tolerance:
                converged = True
                break
        np.dot(self._G, lam, out=self._dx)
        np.subtract(self._xu, self._dx, out=self.x)
        self.iterations = sweeps
        self.converged = converged
        return _OPTIMAL if converged else _LIMIT
