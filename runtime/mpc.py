"""The Laguerre MPC kernel (kind ``laguerre_mpc``): estimator, QP from precomputed matrices, first move.

Per cycle (:meth:`MpcKernel.step`, which does not advance the state):

1. estimator, current form: ``xa(k|k) = xa(k|k-1) + Kf (y - C xa(k|k-1))`` (held with its
   output block relative to ``y0``, which the algebra allows since that block integrates); before the first
   commit (or after a repair) the prior is the plant at rest at the measurement, ``[0; y]``;
2. QP vectors from the file's matrices only: ``f = Psi (xa(k|k) - [0; r])``, bounds
   ``-du_max <= M_du eta <= du_max``, ``u_min - u(k-1) <= M_u eta <= u_max - u(k-1)``; ``H = Omega``
   and ``A = [M_du; M_u]`` were handed to the solver at construction (its factorizations too);
3. solve; the first move ``du(k) = L0 eta`` (the rows of ``M_du`` for instant 0);
4. if the solver did not return OPTIMAL, or the first move breaks ``|du| <= du_max`` or
   ``u_min <= u(k-1) + du <= u_max`` by more than ``1e-3 du_max``, a fallback. With
   ``QpConfig.fallback = "clamped"`` (default) it is first the **shifted previous plan**: the
   plan committed last cycle, ``du_j(k-1+m) = L_j(m)' eta_j``, continues as
   ``du_j(k+m) = L_j(m+1)' eta_j = L_j(m)' (Al_j' eta_j)`` because ``L(m+1) = Al L(m)``, so the
   coefficients ``eta(k|k-1) = S eta(k-1)``, ``S = blockdiag(Al_j')``, represent the rest of
   the old plan exactly. It is applied (its first move ``L0 S eta``, clamped) when it keeps
   every constraint row ``lo <= [M_du; M_u] eta <= hi`` of this cycle (``u(k-1)`` as applied)
   to ``1e-3 du_max``, and for at most ``max(1, last instant)`` cycles in a row (as far ahead
   as the plan's constraints were checked when it was made; it is open loop meanwhile).
   :attr:`shifted_plan` says so. Otherwise (no plan: the first cycle, after a reset, a repair,
   a cycle without a step or a safe move; or the plan infeasible or used up) the **safe
   move**: ``"clamped"`` the unconstrained first move ``-K (xa - [0; r])``, ``"iterate"`` the
   solver's last iterate's first move (what the thesis does with Hildreth at its sweep cap;
   closer to the optimum than an open-loop plan, so it is not preempted), each clamped to the
   rate and absolute limits, or ``"hold"`` (``du = 0``), which is also what a non-finite move
   becomes. :attr:`safe_move` is set for every fallback and counted in :attr:`safe_moves` at
   commit (:attr:`shifted_plans` counts the shifted ones). A clamped unconstrained move is not
   the constrained optimum: on a multivariable plant whose moves saturate in several channels
   at once it can destabilize the loop when it is applied cycle after cycle (docs/mpc.md).

The augmented model is the file's: ``B``'s output rows are ``Cn Bn + Dn``, the sampled output
``y(k) = Cn x(k) + Dn u(k-1)`` (read before this cycle's move is applied), so a plant with a
feedthrough ``Dn`` is predicted exactly; nothing here depends on ``Dn`` separately.

An accepted first move is clamped into the limits exactly (it may exceed them by the
solver's feasibility tolerance), so ``u_raw`` always satisfies them.
``u_raw = u(k-1) + du(k)``, absolute, in the output signals' units. :meth:`commit` then runs
the estimator's time update with the move actually applied, ``u_applied - u(k-1)``, and keeps
``u(k-1) := u_applied``: the kernel always continues from what the plant got, so it is
bumpless by construction whoever drove the plant before.

Cost: three stacked matrix-vector products, ``[f; xa(k|k)] = G [xa(k|k-1); y; r]`` (estimator
and QP vector at once, ``G`` formed at construction), ``[lo; hi] = b0 + T u(k-1)`` (the
bounds) and ``xa(k+1|k) = [A, B] [xa(k|k); du]`` (time update), plus the solve; a failed
solve adds two (the shift and the constraint rows). No numpy array is allocated after
construction except inside the DAQP wrapper (its returned arrays); the per-output limit
checks run on Python floats of the m outputs. Nothing raises in the loop.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.coefficients import CoefficientSet, LaguerreMpcController
from runtime.kernel import ControllerKernel
from runtime.qp import QpConfig, QpSolver, QpStatus, make_solver

_OPTIMAL = int(QpStatus.OPTIMAL)
FEASIBILITY_RTOL = 1e-3  # of du_max: how far a first move may exceed a limit and still be applied (clamped)


class MpcKernel(ControllerKernel):
    """Runs one ``laguerre_mpc`` coefficient set. Not thread-safe: one cycle manager owns it."""

    def __init__(self, coeffs: CoefficientSet, qp: QpConfig | None = None, solver: QpSolver | None = None):
        """``qp``: solver choice, limits and fallback (default DAQP, 1 ms budget, clamped);
        ``solver``: a ready :class:`QpSolver` built on ``Omega`` and ``[M_du; M_u]`` instead
        (benchmarks compare solvers that are not part of the runtime this way)."""
        c = coeffs.controller
        if not isinstance(c, LaguerreMpcController):
            raise TypeError(f"MpcKernel needs a laguerre_mpc coefficient set, got kind {coeffs.kind!r}")
        na, q, m, n_eta = c.A.shape[0], c.C.shape[0], c.B.shape[1], c.n_eta
        s = len(c.instants)
        n = na - q
        self.n_states, self.n_inputs, self.n_outputs = na, q, m
        self._n, self._na, self._n_eta = n, na, n_eta
        self.qp_config = qp or QpConfig()
        self._fallback = self.qp_config.fallback
        A_qp = np.vstack([c.M_du, c.M_u])
        if solver is None:
            solver = make_solver(self.qp_config, c.Omega, A_qp)
        elif solver.H.shape != c.Omega.shape or solver.A.shape != A_qp.shape:
            raise ValueError(f"solver is set up for H {solver.H.shape}, A {solver.A.shape}; this MPC needs "
                             f"{c.Omega.shape}, {A_qp.shape}")
        self.solver = solver
        # [f; xf] = G [xp; y; r]: xf = (I - Kf C) xp + Kf y, f = Psi (xf - [0; r]).
        I_KC = np.eye(na) - c.Kf @ c.C
        self._G = np.ascontiguousarray(np.block([
            [c.Psi @ I_KC, c.Psi @ c.Kf, -c.Psi[:, n:]],
            [I_KC, c.Kf, np.zeros((na, q))],
        ]))
        self._AB = np.ascontiguousarray(np.hstack([c.A, c.B]))  # xp+ = [A, B] [xf; du]
        self._K = np.ascontiguousarray(c.K)
        self._K_r = np.ascontiguousarray(c.K[:, n:])  # K (xf - [0; r]) = K xf - K_r r
        self._L0 = np.ascontiguousarray(c.M_du[:m])  # instant 0 comes first
        self._u0 = np.array(coeffs.u0)
        self._y0 = np.array(coeffs.y0)
        self._u_min, self._u_max, self._du_max = np.array(coeffs.u_min), np.array(coeffs.u_max), np.array(coeffs.du_max)
        tol = FEASIBILITY_RTOL * self._du_max
        self._lim = [(float(d), float(lo), float(hi)) for d, lo, hi in
                     zip(self._du_max + tol, self._u_min - tol, self._u_max + tol)]
        # [lo; hi] = b0 + T u_prev, rows: du lower, u lower, du upper, u upper (instant-major).
        rows = s * m
        eye_s = np.tile(np.eye(m), (s, 1))
        zero = np.zeros((rows, m))
        self._T = np.ascontiguousarray(np.vstack([zero, -eye_s, zero, -eye_s]))
        self._b0 = np.concatenate([np.tile(-self._du_max, s), np.tile(self._u_min, s),
                                   np.tile(self._du_max, s), np.tile(self._u_max, s)])
        self._bounds = np.zeros(4 * rows)
        self._lo, self._hi = self._bounds[: 2 * rows], self._bounds[2 * rows:]
        self._z = np.zeros(na + 2 * q)  # [xp; y; r]; xp = xa(k|k-1) lives here
        self._xp = self._z[:na]
        self._w = np.zeros(n_eta + na + m)  # [f; xf; du_applied]
        self._f, self._xf = self._w[:n_eta], self._w[n_eta: n_eta + na]
        self._xf_du, self._du_applied = self._w[n_eta:], self._w[n_eta + na:]
        self._u_prev = np.array(coeffs.u0)
        # The plan: eta of the last committed cycle, its shift S eta, this step's eta.
        self._S = np.ascontiguousarray(_shift_matrix(c.a, c.N))
        self._A_qp = np.ascontiguousarray(A_qp)
        self._eta_plan = np.zeros(n_eta)
        self._eta_step = np.zeros(n_eta)
        self._eta_shift = np.zeros(n_eta)
        self._plan_ok = self._step_plan_ok = False
        self._shifts = 0  # consecutive committed cycles on the shifted plan
        self._max_shifts = max(1, int(c.instants[-1])) if self._fallback == "clamped" else 0
        self._row_tol = np.concatenate([np.tile(tol, s), np.tile(tol, s)])  # [du rows; u rows], per MV
        self._rows = np.zeros(2 * rows)
        self._row_lo = np.zeros(2 * rows)
        self._row_hi = np.zeros(2 * rows)
        self._row_ok = np.zeros(2 * rows, dtype=bool)
        self._row_ok2 = np.zeros(2 * rows, dtype=bool)
        self.shifted_plan = False
        self.shifted_plans = 0
        self._du = np.zeros(m)
        self._u_raw = np.zeros(m)
        self._tmp_m = np.zeros(m)
        self._bad_m = np.zeros(m, dtype=bool)
        self._initialized = False
        self._stepped = False
        self.safe_move = False
        self.safe_moves = 0
        self.solver_iterations = 0
        self.solver_status = 0
        self.solve_time_s = 0.0

    @property
    def u_prev(self) -> np.ndarray:
        """A read-only view of u(k-1), the last applied output."""
        view = self._u_prev.view()
        view.setflags(write=False)
        return view

    @property
    def state(self) -> np.ndarray:
        """A read-only view of the estimator's prediction xa(k|k-1), its output block
        relative to the operating point ``y0``."""
        view = self._xp.view()
        view.setflags(write=False)
        return view

    @property
    def plan(self) -> np.ndarray | None:
        """A read-only view of the committed plan's Laguerre coefficients ``eta`` (None: no plan)."""
        if not self._plan_ok:
            return None
        view = self._eta_plan.view()
        view.setflags(write=False)
        return view

    def reset(self) -> None:
        """Output ``u0``; the estimator re-initializes from the next measurement; no plan."""
        self._xp.fill(0.0)
        np.copyto(self._u_prev, self._u0)
        self._initialized = self._stepped = self.safe_move = self.shifted_plan = False
        self._plan_ok = self._step_plan_ok = False

    def step(self, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """``u_raw = u(k-1) + du(k)``; returns an internal buffer (module docstring)."""
        na, q, z = self._na, self.n_inputs, self._z
        # About y0: the output block of the estimate is kept relative to the operating point,
        # so the stacked product does not cancel large absolute values (6.3 MPa against 1e-9).
        np.subtract(y, self._y0, out=z[na: na + q])
        np.subtract(r, self._y0, out=z[na + q:])
        if not self._initialized:  # the prior: the plant at rest at this measurement
            z[: self._n] = 0.0
            z[self._n: na] = z[na: na + q]
        np.dot(self._G, z, out=self._w[: self._n_eta + na])
        np.dot(self._T, self._u_prev, out=self._bounds)
        np.add(self._bounds, self._b0, out=self._bounds)
        solver = self.solver
        status = solver.solve(self._f, self._lo, self._hi)
        self.solver_status, self.solver_iterations, self.solve_time_s = status, solver.iterations, solver.solve_time_s
        ok = status == _OPTIMAL
        if ok:
            np.dot(self._L0, solver.x, out=self._du)
            ok = self._within_limits()
        shifted = False
        if ok:
            self._clamp()
            np.copyto(self._eta_step, solver.x)
        elif self._plan_ok and self._shifts < self._max_shifts and self._shifted_plan_feasible():
            shifted = True
            np.copyto(self._eta_step, self._eta_shift)
            np.dot(self._L0, self._eta_step, out=self._du)
            self._clamp()
        else:
            self._safe_move()
        self._step_plan_ok = ok or shifted
        self.safe_move = not ok
        self.shifted_plan = shifted
        self._stepped = True
        np.add(self._u_prev, self._du, out=self._u_raw)
        return self._u_raw

    def _shifted_plan_feasible(self) -> bool:
        """``eta_shift = S eta_plan`` keeps every constraint row of this cycle to tolerance (NaN fails)."""
        np.dot(self._S, self._eta_plan, out=self._eta_shift)
        np.dot(self._A_qp, self._eta_shift, out=self._rows)
        np.subtract(self._lo, self._row_tol, out=self._row_lo)
        np.add(self._hi, self._row_tol, out=self._row_hi)
        np.greater_equal(self._rows, self._row_lo, out=self._row_ok)
        np.less_equal(self._rows, self._row_hi, out=self._row_ok2)
        np.logical_and(self._row_ok, self._row_ok2, out=self._row_ok)
        return bool(self._row_ok.all())

    def _within_limits(self) -> bool:
        """The first move keeps the rate and absolute limits to tolerance (NaN fails)."""
        for (du_lim, u_lo, u_hi), du, u in zip(self._lim, self._du.tolist(), self._u_prev.tolist()):
            if not (abs(du) <= du_lim and u_lo <= u + du <= u_hi):
                return False
        return True

    def _clamp(self) -> None:
        """du into the rate limit, then u(k-1) + du into the absolute limits (those win)."""
        du, u = self._du, self._tmp_m
        np.maximum(du, -self._du_max, out=du)
        np.minimum(du, self._du_max, out=du)
        np.add(self._u_prev, du, out=u)
        np.maximum(u, self._u_min, out=u)
        np.minimum(u, self._u_max, out=u)
        np.subtract(u, self._u_prev, out=du)

    def _safe_move(self) -> None:
        """The configured fallback move, clamped to the limits; hold where it is not finite."""
        du = self._du
        if self._fallback == "hold":
            du.fill(0.0)
            return
        if self._fallback == "iterate":
            np.dot(self._L0, self.solver.x, out=du)
        else:  # -K (xf - [0; r])
            np.dot(self._K, self._xf, out=du)
            np.dot(self._K_r, self._z[self._na + self.n_inputs:], out=self._tmp_m)
            np.subtract(self._tmp_m, du, out=du)
        self._clamp()
        np.isfinite(du, out=self._bad_m)
        np.logical_not(self._bad_m, out=self._bad_m)
        np.copyto(du, 0.0, where=self._bad_m)

    def commit(self, u_applied: np.ndarray) -> None:
        """Time update with the applied move; ``u(k-1) := u_applied`` (non-finite entries: held)."""
        du = self._du_applied
        np.subtract(u_applied, self._u_prev, out=du)
        if not math.isfinite(sum(du.tolist())):
            np.isfinite(du, out=self._bad_m)
            np.logical_not(self._bad_m, out=self._bad_m)
            np.copyto(du, 0.0, where=self._bad_m)
        np.add(self._u_prev, du, out=self._u_prev)
        if not self._stepped:
            self._plan_ok = False  # a sample passed without a plan for it
            return  # no measurement this cycle: nothing to update the estimate with
        np.dot(self._AB, self._xf_du, out=self._xp)
        np.copyto(self._eta_plan, self._eta_step)
        self._plan_ok = self._step_plan_ok
        self._initialized = True
        self._stepped = False
        if self.safe_move:
            self.safe_moves += 1
        if self.shifted_plan:
            self.shifted_plans += 1
            self._shifts += 1
        else:
            self._shifts = 0

    def align(self, u_target: np.ndarray, y: np.ndarray, r: np.ndarray) -> float:
        """Take ``u_target`` as u(k-1) and step; returns ``max |u_raw - u_target|``.

        The estimator state is an estimate of the plant, not a controller memory, so it is
        not moved: the residual is this kernel's own first move from ``u_target``, within
        ``du_max`` (the move it would make next, not a bump).
        """
        np.isfinite(u_target, out=self._bad_m)
        np.copyto(self._u_prev, u_target, where=self._bad_m)
        self.step(y, r)
        np.subtract(self._u_raw, u_target, out=self._tmp_m)
        return max(abs(v) for v in self._tmp_m.tolist())

    def repair(self, poisoned_outputs: np.ndarray) -> bool:
        """Restart a non-finite estimate (from the next measurement) or u(k-1) (to ``u0``).

        Every move depends on the whole estimate, so a non-finite estimate poisons every output.
        """
        poisoned_outputs.fill(False)
        bad_state = not math.isfinite(sum(self._xp.tolist()))
        bad_u = not math.isfinite(sum(self._u_prev.tolist()))
        if not (bad_state or bad_u):
            return False
        self._plan_ok = self._step_plan_ok = False
        if bad_state:
            self._xp.fill(0.0)
            self._initialized = False
            poisoned_outputs.fill(True)
        if bad_u:
            np.isfinite(self._u_prev, out=self._bad_m)
            np.logical_not(self._bad_m, out=self._bad_m)
            np.copyto(self._u_prev, self._u0, where=self._bad_m)
            np.logical_or(poisoned_outputs, self._bad_m, out=poisoned_outputs)
        return True


def _shift_matrix(a, N) -> np.ndarray:
    """``S = blockdiag(Al_j')``: ``eta(k|k-1) = S eta(k-1)`` continues the plan one sample on.
    ``Al`` (N x N) is lower triangular, ``a`` on the diagonal and ``(-a)^(i-j-1) (1 - a^2)`` at
    row ``i > j`` (Wang's Laguerre network, ``L(m+1) = Al L(m)``)."""
    blocks = []
    for pole, n in zip(a, N):
        beta = 1.0 - pole * pole
        Al = np.zeros((n, n))
        for i in range(n):
            Al[i, i] = pole
            for j in range(i):
                Al[i, j] = (-pole) ** (i - j - 1) * beta
        blocks.append(Al.T)
    size = sum(b.shape[0] for b in blocks)
    S = np.zeros((size, size))
    at = 0
    for b in blocks:
        S[at: at + b.shape[0], at: at + b.shape[0]] = b
        at += b.shape[0]
    return S
