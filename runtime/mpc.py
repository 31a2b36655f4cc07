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

**Output bands** (the file's optional ``output_constraints``, :class:`protocol.coefficients.OutputBands`):
soft rows ``y_min - y0 - P_y xa(k|k) <= M_y eta <= y_max - y0 - P_y xa(k|k)`` after the hard
ones, each with a slack at the exact-penalty ``weight`` per signal unit (the solver's soft
rows, :mod:`runtime.qp.base`): a band a disturbance has made unreachable costs violation, never
a refused QP. Their bounds depend on the estimate, so ``pre`` computes them (``P_y xf`` into
the tail of ``w``, subtracted from the band rows of ``[lo; hi]``). The fallbacks check the
hard rows only: a shifted plan that leaves a band is still applied (the band is soft in the
QP too); its violation is reported like the QP's. Per cycle :attr:`band_active` marks the band
rows at or beyond a bound for the plan applied (QP or shifted; none for a safe move, which has
no plan) and :attr:`band_slack` their predicted violation in signal units; at commit
:attr:`band_active_cycles` counts, per band output, the cycles any of its rows was active and
:attr:`band_slack_max` keeps its largest violation.

An accepted first move is clamped into the limits exactly (it may exceed them by the
solver's feasibility tolerance), so ``u_raw`` always satisfies them.
``u_raw = u(k-1) + du(k)``, absolute, in the output signals' units. :meth:`commit` then runs
the estimator's time update with the move actually applied, ``u_applied - u(k-1)``, and keeps
``u(k-1) := u_applied``: the kernel always continues from what the plant got, so it is
bumpless by construction whoever drove the plant before.

Cost: the arithmetic around the QP runs in C (``runtime/_mpc_step.c``, bound to this kernel's
own numpy buffers) when that module is built, otherwise as the same three operations in numpy
(:class:`NumpyStep`): ``pre`` (``[f; xf(k|k)] = G [xa(k|k-1); y - y0; r - y0]``, estimator and QP
vector in one product, ``G`` formed at construction, and ``[lo; hi] = T u(k-1) + b0``),
``accept`` (the first move ``L0 eta``, its limit check and clamp, ``u_raw``) and ``commit``
(``xa(k+1|k) = [A, B] [xf(k|k); du]``); the fallbacks (rare) stay in numpy. No numpy array is
allocated after construction except inside the DAQP wrapper (its returned arrays). Nothing
raises in the loop.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.coefficients import CoefficientSet, LaguerreMpcController
from runtime.kernel import ControllerKernel
from runtime.qp import QpConfig, QpSolver, QpStatus, make_solver

try:
    from runtime._mpc_step import MAX_DIM as C_STEP_MAX_DIM  # the largest size the C step accepts
    from runtime._mpc_step import MpcStep as COMPILED_STEP
except ImportError:  # a tree built without the MPC step (setup.py does not declare it): numpy
    COMPILED_STEP, C_STEP_MAX_DIM = None, 0

_OPTIMAL = int(QpStatus.OPTIMAL)
FEASIBILITY_RTOL = 1e-3  # of du_max: how far a first move may exceed a limit and still be applied (clamped)
BAND_ACTIVE_RTOL = 1e-6  # of the band's width: a band row this close to a bound counts as active


def clamp(du: np.ndarray, u_prev: np.ndarray, du_max: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
          scratch: np.ndarray) -> None:
    """``du`` into the rate limit, then ``u_prev + du`` into the absolute limits (those win), in place."""
    np.maximum(du, -du_max, out=du)
    np.minimum(du, du_max, out=du)
    np.add(u_prev, du, out=scratch)
    np.maximum(scratch, u_min, out=scratch)
    np.minimum(scratch, u_max, out=scratch)
    np.subtract(scratch, u_prev, out=du)


class NumpyStep:
    """The kernel's per-cycle arithmetic around the QP in numpy: the reference for, and the
    stand-in of, ``runtime._mpc_step.MpcStep`` (same constructor, same three operations, on the
    same buffers, held not copied; the C top comment lists the equations)."""

    def __init__(self, n, q, m, n_eta, bound_rows, band_rows, G, T, b0, AB, L0, y0, limits, P_y, z, w, bounds,
                 u_prev, du, u_raw, eta):
        na = n + q
        self._n, self._na = n, na
        self._G, self._T, self._b0, self._AB, self._L0, self._y0, self._P_y = G, T, b0, AB, L0, y0, P_y
        du_lim, u_lo, u_hi, self._du_max, self._u_min, self._u_max = (limits[i * m: (i + 1) * m] for i in range(6))
        self._lim = list(zip(du_lim.tolist(), u_lo.tolist(), u_hi.tolist()))
        self._z, self._xp, self._zy, self._zr = z, z[:na], z[na: na + q], z[na + q:]
        self._fx, self._xf_du, self._du_applied = w[: n_eta + na], w[n_eta: n_eta + na + m], w[n_eta + na: n_eta + na + m]
        self._xf, self._p = w[n_eta: n_eta + na], w[n_eta + na + m:]
        half = bound_rows // 2
        self._band_lo, self._band_hi = bounds[half - band_rows: half], bounds[bound_rows - band_rows:]
        self._bounds, self._u_prev, self._du, self._u_raw = bounds, u_prev, du, u_raw
        self._eta_step, self._eta_plan = eta[:n_eta], eta[n_eta:]
        self._bad = np.zeros(m, dtype=bool)

    def pre(self, y: np.ndarray, r: np.ndarray, initialized: bool) -> None:
        """``z = [xp; y - y0; r - y0]`` (``xp = [0; y - y0]`` if not initialized), ``[f; xf] = G z``,
        ``[lo; hi] = T u_prev + b0``, then the band rows of both less ``p = P_y xf``."""
        # About y0: the output block of the estimate is kept relative to the operating point,
        # so the stacked product does not cancel large absolute values (6.3 MPa against 1e-9).
        np.subtract(y, self._y0, out=self._zy)
        np.subtract(r, self._y0, out=self._zr)
        if not initialized:  # the prior: the plant at rest at this measurement
            self._z[: self._n] = 0.0
            self._z[self._n: self._na] = self._zy
        np.dot(self._G, self._z, out=self._fx)
        np.dot(self._T, self._u_prev, out=self._bounds)
        np.add(self._bounds, self._b0, out=self._bounds)
        if self._p.size:
            np.dot(self._P_y, self._xf, out=self._p)
            np.subtract(self._band_lo, self._p, out=self._band_lo)
            np.subtract(self._band_hi, self._p, out=self._band_hi)

    def accept(self, x: np.ndarray) -> bool:
        """``du = L0 x``; if it keeps the rate and absolute limits to tolerance (NaN fails):
        clamp it, ``u_raw = u_prev + du``, ``eta_step = x``, True. Else False, ``du`` unclamped."""
        du = self._du
        np.copyto(self._eta_step, x)
        np.dot(self._L0, x, out=du)
        for (du_lim, u_lo, u_hi), d, u in zip(self._lim, du.tolist(), self._u_prev.tolist()):  # m floats
            if not (abs(d) <= du_lim and u_lo <= u + d <= u_hi):
                return False
        clamp(du, self._u_prev, self._du_max, self._u_min, self._u_max, self._u_raw)
        np.add(self._u_prev, du, out=self._u_raw)
        return True

    def commit(self, u_applied: np.ndarray, stepped: bool) -> None:
        """``u_prev := u_applied`` (non-finite entries held); if ``stepped`` the time update
        ``xp = [A, B] [xf; du_applied]`` and ``eta_plan = eta_step``."""
        du = self._du_applied
        np.subtract(u_applied, self._u_prev, out=du)
        if not math.isfinite(sum(du.tolist())):
            np.isfinite(du, out=self._bad)
            np.logical_not(self._bad, out=self._bad)
            np.copyto(du, 0.0, where=self._bad)
        np.add(self._u_prev, du, out=self._u_prev)
        if stepped:
            np.dot(self._AB, self._xf_du, out=self._xp)
            np.copyto(self._eta_plan, self._eta_step)


#: The arithmetic kernels use unless told otherwise: the compiled one when it is built.
DEFAULT_STEP = COMPILED_STEP or NumpyStep


class MpcKernel(ControllerKernel):
    """Runs one ``laguerre_mpc`` coefficient set. Not thread-safe: one cycle manager owns it."""

    def __init__(self, coeffs: CoefficientSet, qp: QpConfig | None = None, solver: QpSolver | None = None,
                 arithmetic: type | None = None):
        """``qp``: solver choice, limits and fallback (default DAQP, 1 ms budget, clamped);
        ``solver``: a ready :class:`QpSolver` built on ``Omega`` and ``[M_du; M_u]`` instead
        (benchmarks compare solvers that are not part of the runtime this way); ``arithmetic``:
        the per-cycle arithmetic around the QP, :data:`DEFAULT_STEP` (C if built) or :class:`NumpyStep`."""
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
        bands = c.bands
        nbr = 0 if bands is None else bands.n_rows
        M_y = np.zeros((0, n_eta)) if bands is None else bands.M_y
        A_hard = np.vstack([c.M_du, c.M_u])
        A_qp = np.vstack([A_hard, M_y])
        nbo = 0 if bands is None else len(bands.outputs)
        band_weight = np.zeros(0) if bands is None else np.tile(bands.weight, len(bands.instants))
        soft_weight = np.concatenate([np.zeros(A_hard.shape[0]), band_weight])
        if solver is None:
            solver = make_solver(self.qp_config, c.Omega, A_qp, soft_weight)
        elif (solver.H.shape != c.Omega.shape or solver.A.shape != A_qp.shape
              or not np.array_equal(solver.soft_weight, soft_weight)):
            raise ValueError(f"solver is set up for H {solver.H.shape}, A {solver.A.shape} and its soft rows; this "
                             f"MPC needs {c.Omega.shape}, {A_qp.shape} with the band rows soft")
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
        # [du_max + tol; u_min - tol; u_max + tol] (the acceptance check), [du_max; u_min; u_max] (the clamp).
        self._limits = np.concatenate([self._du_max + tol, self._u_min - tol, self._u_max + tol,
                                       self._du_max, self._u_min, self._u_max])
        # [lo; hi] = b0 + T u_prev (less P_y xf on the band rows), rows: du lower, u lower, band
        # lower, du upper, u upper, band upper (each instant-major).
        rows = s * m
        eye_s = np.tile(np.eye(m), (s, 1))
        zero, zero_band = np.zeros((rows, m)), np.zeros((nbr, m))
        self._T = np.ascontiguousarray(np.vstack([zero, -eye_s, zero_band, zero, -eye_s, zero_band]))
        band_lo = band_hi = np.zeros(0)
        if bands is not None:
            y0_band = self._y0[list(bands.outputs)]
            band_lo = np.tile(bands.y_min - y0_band, len(bands.instants))
            band_hi = np.tile(bands.y_max - y0_band, len(bands.instants))
        self._b0 = np.concatenate([np.tile(-self._du_max, s), np.tile(self._u_min, s), band_lo,
                                   np.tile(self._du_max, s), np.tile(self._u_max, s), band_hi])
        half = 2 * rows + nbr
        self._bounds = np.zeros(2 * half)
        self._lo, self._hi = self._bounds[:half], self._bounds[half:]
        self._P_y = np.ascontiguousarray(np.zeros((0, na)) if bands is None else bands.P_y)
        self._z = np.zeros(na + 2 * q)  # [xp; y - y0; r - y0]; xp = xa(k|k-1) lives here
        self._xp = self._z[:na]
        self._r_dev = self._z[na + q:]
        self._w = np.zeros(n_eta + na + m + nbr)  # [f; xf; du_applied; P_y xf]
        self._f, self._xf = self._w[:n_eta], self._w[n_eta: n_eta + na]
        self._u_prev = np.array(coeffs.u0)
        self._du = np.zeros(m)
        self._u_raw = np.zeros(m)
        # The plan: eta of this step and of the last committed cycle, and its shift S eta_plan.
        self._eta = np.zeros(2 * n_eta)
        self._eta_step, self._eta_plan = self._eta[:n_eta], self._eta[n_eta:]
        if arithmetic is None:
            # The C step bounds every size at C_STEP_MAX_DIM; a larger file (the loader allows
            # more bound rows) runs the same arithmetic in numpy.
            sizes = (n, q, m, n_eta, 2 * half)
            arithmetic = DEFAULT_STEP if max(sizes) <= C_STEP_MAX_DIM else NumpyStep
        # Holds views of the buffers above (not copies): numpy and C see the same state.
        self._arith = arithmetic(n, q, m, n_eta, 2 * half, nbr, self._G, self._T, self._b0, self._AB, self._L0,
                                 self._y0, self._limits, self._P_y, self._z, self._w, self._bounds, self._u_prev,
                                 self._du, self._u_raw, self._eta)
        self._pre, self._accept, self._commit = self._arith.pre, self._arith.accept, self._arith.commit
        self._S = np.ascontiguousarray(_shift_matrix(c.a, c.N))
        self._A_hard = np.ascontiguousarray(A_hard)  # the shifted plan is checked on these rows only
        self._hard_lo, self._hard_hi = self._lo[: 2 * rows], self._hi[: 2 * rows]
        self._eta_shift = np.zeros(n_eta)
        self._init_bands(bands, M_y, nbr, nbo)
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
        self._tmp_m = np.zeros(m)
        self._bad_m = np.zeros(m, dtype=bool)
        self._initialized = False
        self._stepped = False
        self.safe_move = False
        self.safe_moves = 0
        self.solver_iterations = 0
        self.solver_status = 0
        self.solve_time_s = 0.0

    def _init_bands(self, bands, M_y: np.ndarray, nbr: int, nbo: int) -> None:
        """Buffers of the band activity (module docstring); all empty without bands."""
        self.band_names = () if bands is None else bands.names
        self._M_y = np.ascontiguousarray(M_y)
        self._band_lo_b, self._band_hi_b = self._lo[self._lo.size - nbr:], self._hi[self._hi.size - nbr:]
        width = np.zeros(0) if bands is None else np.tile(bands.y_max - bands.y_min, len(bands.instants))
        self._band_tol = BAND_ACTIVE_RTOL * width
        self._band_val = np.zeros(nbr)
        self._band_gap = np.zeros(nbr)
        self._band_gap2 = np.zeros(nbr)
        self.band_active = np.zeros(nbr, dtype=bool)  # this cycle, per band row
        self.band_slack = np.zeros(nbr)  # this cycle's predicted violation per row, signal units
        self._band_rows_by_output = self.band_active.reshape(-1, nbo) if nbo else self.band_active
        self._slack_by_output = self.band_slack.reshape(-1, nbo) if nbo else self.band_slack
        self._band_any = np.zeros(nbo, dtype=bool)
        self._slack_worst = np.zeros(nbo)
        self.band_active_cycles = np.zeros(nbo, dtype=np.int64)  # per band output, committed cycles
        self.band_slack_max = np.zeros(nbo)  # per band output, largest predicted violation so far

    def _band_activity(self, planned: bool) -> None:
        """``band_active`` and ``band_slack`` for the plan ``eta_step`` (none without a plan)."""
        if not planned:
            self.band_active.fill(False)
            self.band_slack.fill(0.0)
            return
        val, gap, gap2 = self._band_val, self._band_gap, self._band_gap2
        np.dot(self._M_y, self._eta_step, out=val)
        np.subtract(val, self._band_lo_b, out=gap)  # >= 0 inside
        np.subtract(self._band_hi_b, val, out=gap2)
        np.minimum(gap, gap2, out=gap)  # the nearer bound's margin, < 0 outside
        np.less_equal(gap, self._band_tol, out=self.band_active)
        np.negative(gap, out=gap)
        np.maximum(gap, 0.0, out=self.band_slack)

    @property
    def compiled(self) -> bool:
        """True when the per-cycle arithmetic runs in C (``runtime._mpc_step``)."""
        return COMPILED_STEP is not None and isinstance(self._arith, COMPILED_STEP)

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
        self._pre(y, r, self._initialized)
        solver = self.solver
        status = solver.solve(self._f, self._lo, self._hi)
        self.solver_status, self.solver_iterations, self.solve_time_s = status, solver.iterations, solver.solve_time_s
        self._stepped = True
        if status == _OPTIMAL and self._accept(solver.x):
            self._step_plan_ok = True
            self.safe_move = self.shifted_plan = False
        else:
            self._fallback_move()
            np.add(self._u_prev, self._du, out=self._u_raw)
        if self._band_val.size:
            self._band_activity(self._step_plan_ok)
        return self._u_raw

    def _fallback_move(self) -> None:
        """The shifted previous plan if it is there, allowed and feasible, else the safe move."""
        shifted = self._plan_ok and self._shifts < self._max_shifts and self._shifted_plan_feasible()
        if shifted:
            np.copyto(self._eta_step, self._eta_shift)
            np.dot(self._L0, self._eta_step, out=self._du)
            self._clamp()
        else:
            self._safe_move()
        self._step_plan_ok = shifted
        self.safe_move = True
        self.shifted_plan = shifted

    def _shifted_plan_feasible(self) -> bool:
        """``eta_shift = S eta_plan`` keeps every hard constraint row of this cycle to tolerance
        (NaN fails); band rows are soft and do not refuse it (module docstring)."""
        np.dot(self._S, self._eta_plan, out=self._eta_shift)
        np.dot(self._A_hard, self._eta_shift, out=self._rows)
        np.subtract(self._hard_lo, self._row_tol, out=self._row_lo)
        np.add(self._hard_hi, self._row_tol, out=self._row_hi)
        np.greater_equal(self._rows, self._row_lo, out=self._row_ok)
        np.less_equal(self._rows, self._row_hi, out=self._row_ok2)
        np.logical_and(self._row_ok, self._row_ok2, out=self._row_ok)
        return bool(self._row_ok.all())

    def _clamp(self) -> None:
        clamp(self._du, self._u_prev, self._du_max, self._u_min, self._u_max, self._tmp_m)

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
            np.dot(self._K_r, self._r_dev, out=self._tmp_m)
            np.subtract(self._tmp_m, du, out=du)
        self._clamp()
        np.isfinite(du, out=self._bad_m)
        np.logical_not(self._bad_m, out=self._bad_m)
        np.copyto(du, 0.0, where=self._bad_m)

    def commit(self, u_applied: np.ndarray) -> None:
        """Time update with the applied move; ``u(k-1) := u_applied`` (non-finite entries: held)."""
        stepped = self._stepped
        self._commit(u_applied, stepped)
        if not stepped:
            self._plan_ok = False  # a sample passed without a plan for it
            return  # no measurement this cycle: nothing to update the estimate with
        self._plan_ok = self._step_plan_ok
        self._initialized = True
        self._stepped = False
        if self.safe_move:
            self.safe_moves += 1
        if self._band_any.size:
            np.any(self._band_rows_by_output, axis=0, out=self._band_any)
            np.add(self.band_active_cycles, self._band_any, out=self.band_active_cycles)
            np.max(self._slack_by_output, axis=0, out=self._slack_worst)
            np.maximum(self.band_slack_max, self._slack_worst, out=self.band_slack_max)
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
