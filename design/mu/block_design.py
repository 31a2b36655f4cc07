"""Loops without integral action, and multi-loop blocks, on Gtilde's (block) diagonal (thesis chapter 4).

:mod:`design.mu.independent` uses this module where :mod:`design.mu.loop_design` (SISO LQG
with integral action) cannot serve:

- **The bound forbids integral action.** An integrator makes ``sigma_max(Htilde(0)) = 1``,
  and the design needs ``sigma_max(Htilde) <= (1 - margin) c_H`` with ``c_H(0) = 1/mu(E(0))``,
  so integral action is possible only when ``mu(E(0)) <= 1 - margin``. Otherwise every
  block's DC closed-loop gain is placed at ``Htilde_b(0) = t I`` with
  ``t = f (1 - margin) c_H(0)``, ``f`` in :data:`DC_FRACTIONS`, which leaves the offset
  ``1 - t`` per unit setpoint step (on Gtilde; the full loop's is in the certificate).
- **A multi-loop block** (``r x r``, ``r > 1``), with or without integral action.

Method: LQG on the block ``g`` (r inputs, r outputs), normalized by column,
``u = diag(s) u_n`` with ``s_j = 1/|g(j w_x) e_j|``; LQR gain ``F`` for ``Q = q C'C`` (plus
``1e-12 I``), ``R = I``; Kalman gain ``L`` for process noise ``q B B' + 1e-9 I``, unit sensor
noise. ``w_x``: with integral action the first grid frequency with ``c_H < 1`` (as the SISO
loops); without, the first with ``c_H >= 1``, because an unstable loop has
``sup |htilde| >= 1`` (``htilde(p) = 1`` at its RHP pole ``p``; maximum modulus), so its
crossover must lie where the interactions allow ``|htilde|`` near 1.

- Without integral action: the observer-based controller with a static Youla parameter
  ``Q0`` on the innovation ``nu = y - C xhat - D u``::

      xhat' = A xhat + B u + L nu,    u = -F xhat + Q0 nu

  Its closed-loop poles are ``eig(A - B F)`` and ``eig(A - L C)`` for every ``Q0``, and every
  closed-loop map is affine in ``Q0`` (the innovation does not depend on it), so the ``Q0``
  with ``Htilde(0) = t I`` is one linear solve of ``r^2`` unknowns, checked afterwards.
  Why these controllers come out unstable: with a stable loop the closed-loop characteristic
  polynomial has a positive constant term, so ``sign(1 + L(0)) = (-1)^m`` with ``m`` the real
  RHP poles of ``gtilde`` and ``k`` together; ``|htilde(0)| < 1`` needs ``1 + L(0) > 0``, so an
  element with an odd number of real RHP poles needs a controller with an odd number of them
  (parity interlacing). That is the thesis's ``(123.2 s + 435)/(s - 72.64)``; the Youla
  parameter produces it where the plant needs it and imposes no structure.
- With integral action (``r > 1``): the LQG of :func:`design.mu.loop_design.lqg_integral`
  with one integral state per output, ``xi' = -y``, ``Q = q diag(C'C, w_I^2 I)``.

Candidates: ``q`` over :data:`~design.mu.loop_design.Q_GRID` times :data:`DC_FRACTIONS` (or
the integral rates ``w_I = w_x (0.1, 0.3, 1)``): :data:`~design.mu.loop_design.CANDIDATES`
per block. Each is discretized (Tustin) and checked in discrete time against the ZOH block:
block loop stable by eigenvalues, ``Ms = max sigma_max(S) <= MS_MAX``, ``sigma_max(Htilde) <=
(1 - margin) c_H`` at every grid frequency. Kept: without integral action the largest ``t``
(least offset), then the widest bandwidth (first grid ``w`` with ``sigma_max(S) >= 1/sqrt 2``),
then the largest slack; with integral action the widest bandwidth, then the slack.

Controllers are ``du = K dy`` (deviation variables), as in :mod:`design.mu.loop_design`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from design.closed_loop import closed_loop_matrix, schur_stable
from design.discretize import discretize
from design.mu.frequency import StateSpace, dc_gain, minimal, setpoint_loop
from design.mu.loop_design import CANDIDATES, MS_MAX, Q_GRID, WI_FACTORS, LoopDesignError
from design.progress import Progress, counting

DC_FRACTIONS = (0.98, 0.85, 0.6)  # t / ((1 - margin) c_H(0)); as many as WI_FACTORS: same work per block
_DC_TOL = 1e-6  # |Htilde(0) - t I| accepted after the Youla solve (it is exact up to rounding)
_ORIGIN_TOL = 1e-9  # |pole| (relative) of a block pole that counts as an integrator


@dataclass(frozen=True, eq=False)
class BlockDesign:
    """One block's continuous controller (``du = K dy``, r x r) and the figures it was chosen by.

    ``dc_target``: the placed ``Htilde(0) = t I`` (None with integral action); ``youla``: ``Q0``
    in normalized units.
    """

    controller: StateSpace
    integral: bool
    q: float
    w_I: float | None
    dc_target: float | None
    youla: np.ndarray | None
    bandwidth: float  # rad/s, sensitivity bandwidth in discrete time
    ms: float
    margin: float  # min over the grid of (c_H - sigma_max(Htilde_b)), discrete
    candidates: int
    feasible: int

    def report(self) -> dict:
        poles = np.linalg.eigvals(self.controller.A) if self.controller.n else np.zeros(0)
        rhp = poles[poles.real > 0]
        return {"size": self.controller.D.shape[0], "integral_action": self.integral, "q": self.q, "w_I": self.w_I,
                "dc_target_htilde0": self.dc_target,
                "design_offset": None if self.dc_target is None else 1.0 - self.dc_target,
                "youla_Q0": None if self.youla is None else self.youla.tolist(),
                "controller_rhp_poles": [[z.real, z.imag] for z in rhp],
                "bandwidth_rad_s": self.bandwidth, "ms": self.ms,
                "min_cH_minus_sigma_max_htilde": self.margin, "order": self.controller.n,
                "candidates": self.candidates, "feasible": self.feasible}


def lqr_kalman(g: StateSpace, q: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F, L)``: the LQR gain (``Q = q C'C``, ``R = I``) and the Kalman gain of the module docstring."""
    n, r = g.B.shape
    P = scipy.linalg.solve_continuous_are(g.A, g.B, q * g.C.T @ g.C + 1e-12 * np.eye(n), np.eye(r))
    S = scipy.linalg.solve_continuous_are(g.A.T, g.C.T, q * g.B @ g.B.T + 1e-9 * np.eye(n), np.eye(g.C.shape[0]))
    return g.B.T @ P, S @ g.C.T


def youla_controller(g: StateSpace, F: np.ndarray, L: np.ndarray, Q0: np.ndarray) -> StateSpace:
    """The observer-based controller with static Youla parameter ``Q0`` (``du = K dy``)."""
    r = g.B.shape[1]
    W = np.linalg.inv(np.eye(r) + Q0 @ g.D)  # u = W (-(F + Q0 C) xhat + Q0 y)
    Bd = g.B - L @ g.D
    return StateSpace(g.A - L @ g.C - Bd @ W @ (F + Q0 @ g.C), L + Bd @ W @ Q0, -W @ (F + Q0 @ g.C), W @ Q0)


def complementary_dc(g: StateSpace, k: StateSpace) -> np.ndarray:
    """``Htilde(0)`` of ``g`` with ``du = K dy`` controller ``k`` (error form ``-K``), continuous."""
    return dc_gain(setpoint_loop(g, StateSpace(k.A, -k.B, k.C, -k.D)))


def placed_youla(g: StateSpace, F: np.ndarray, L: np.ndarray, t: float) -> np.ndarray | None:
    """``Q0`` with ``Htilde(0) = t I`` (affine in ``Q0``: module docstring), or None if none exists."""
    r = g.B.shape[1]
    base = complementary_dc(g, youla_controller(g, F, L, np.zeros((r, r))))
    columns = []
    for k in range(r * r):
        unit = np.zeros(r * r)
        unit[k] = 1.0
        columns.append((complementary_dc(g, youla_controller(g, F, L, unit.reshape(r, r))) - base).ravel())
    M = np.array(columns).T
    if np.linalg.cond(M) > 1e12:
        return None
    Q0 = np.linalg.solve(M, (t * np.eye(r) - base).ravel()).reshape(r, r)
    achieved = complementary_dc(g, youla_controller(g, F, L, Q0))
    return Q0 if np.max(np.abs(achieved - t * np.eye(r))) <= _DC_TOL else None


def lqg_integral_block(g: StateSpace, q: float, w_I: float, L: np.ndarray) -> StateSpace:
    """LQG with one integral state per output (``xi' = -y``), ``du = K dy`` (module docstring)."""
    A, B, C, D = g.A, g.B, g.C, g.D
    n, r = B.shape
    Aa = np.block([[A, np.zeros((n, r))], [-C, np.zeros((r, r))]])
    Ba = np.vstack([B, -D])
    Q = q * scipy.linalg.block_diag(C.T @ C, w_I**2 * np.eye(r))
    P = scipy.linalg.solve_continuous_are(Aa, Ba, Q + 1e-12 * np.eye(n + r), np.eye(r))
    K = Ba.T @ P
    Kx, Ki = K[:, :n], K[:, n:]
    Bd = B - L @ D
    Ak = np.block([[A - L @ C - Bd @ Kx, -Bd @ Ki], [np.zeros((r, n)), np.zeros((r, r))]])
    return StateSpace(Ak, np.vstack([L, -np.eye(r)]), np.hstack([-Kx, -Ki]), np.zeros((r, r)))


def design_block(
    index: int,
    g: StateSpace,
    g_d: StateSpace,
    w: np.ndarray,
    c_h: np.ndarray,
    Ts: float,
    margin: float,
    integral: bool,
    c_h0: float,
    *,
    progress: Progress | None = None,
) -> BlockDesign:
    """Scan the tuning of block ``index`` (module docstring) against the discrete ``c_h`` on ``w``.

    ``g``: the continuous block of Gtilde; ``g_d``: its ZOH at ``Ts``; ``c_h0 = 1/mu(E(0))``.
    ``progress(done, total)``: candidates tried of ``CANDIDATES``.
    """
    r = g.D.shape[0]
    if not integral and _has_origin_pole(g):
        raise LoopDesignError(
            f"block {index}: gtilde has a pole at s = 0, so |htilde(0)| = 1 for every controller, but the interaction "
            f"bound needs sigma_max(Htilde(0)) <= (1 - {margin:g}) c_H(0) = {(1 - margin) * c_h0:.4g} < 1")
    w_x = _normalization_frequency(w, c_h, integral)
    G_x = g.response(np.array([w_x]))[0]
    gains = np.linalg.norm(G_x, axis=0)
    if np.any(gains == 0):
        raise LoopDesignError(f"block {index}: gtilde has an input with no gain at {w_x:g} rad/s")
    scale = np.diag(1.0 / gains)  # u = scale u_n: unit column gains at w_x
    g_n = StateSpace(g.A, g.B @ scale, g.C, g.D @ scale)
    gd_resp = g_d.response(w)
    t_max = (1.0 - margin) * min(c_h0, float(c_h[0]))
    options = WI_FACTORS if integral else DC_FRACTIONS
    best, tried, ok = None, 0, 0
    with counting(progress, CANDIDATES) as step:
        for q in Q_GRID:
            try:
                F, L = lqr_kalman(g_n, q)
            except (np.linalg.LinAlgError, ValueError):
                tried += len(options)
                continue
            for option in options:
                step(tried)
                tried += 1
                made = _candidate(g_n, F, L, q, option, w_x, t_max, integral)
                if made is None:
                    continue
                k_n, Q0, t = made
                k = StateSpace(k_n.A, k_n.B, scale @ k_n.C, scale @ k_n.D)
                figures = _discrete_figures(k, g_d, gd_resp, w, c_h, Ts, margin)
                if figures is None:
                    continue
                ok += 1
                bandwidth, ms, slack = figures
                rank = (bandwidth, slack) if integral else (t, bandwidth, slack)
                if best is None or rank > best[0]:
                    best = (rank, BlockDesign(k, integral, q, option * w_x if integral else None, t, Q0,
                                              bandwidth, ms, slack, 0, 0))
    if best is None:
        kind = "integral action" if integral else f"Htilde(0) = t I, t <= {t_max:.4g}"
        raise LoopDesignError(
            f"block {index} ({r} x {r}): no tuning ({kind}) satisfies sigma_max(Htilde) <= (1 - {margin:g}) c_H with a "
            f"stable loop and Ms <= {MS_MAX:g} ({tried} candidates)")
    d = best[1]
    return BlockDesign(d.controller, d.integral, d.q, d.w_I, d.dc_target, d.youla, d.bandwidth, d.ms, d.margin,
                       tried, ok)


def _candidate(g_n: StateSpace, F: np.ndarray, L: np.ndarray, q: float, option: float, w_x: float,
               t_max: float, integral: bool) -> tuple[StateSpace, np.ndarray | None, float | None] | None:
    """``(controller, Q0, t)`` in normalized units, or None when the candidate cannot be built."""
    try:
        if integral:
            return lqg_integral_block(g_n, q, option * w_x, L), None, None
        t = option * t_max
        Q0 = placed_youla(g_n, F, L, t)
        return None if Q0 is None else (youla_controller(g_n, F, L, Q0), Q0, t)
    except (np.linalg.LinAlgError, ValueError):
        return None


def _normalization_frequency(w: np.ndarray, c_h: np.ndarray, integral: bool) -> float:
    """``w_x`` of the module docstring (the grid's geometric mean when no grid point qualifies)."""
    found = np.nonzero(c_h < 1.0 if integral else c_h >= 1.0)[0]
    return float(w[found[0]]) if found.size else float(np.sqrt(w[0] * w[-1]))


def _has_origin_pole(g: StateSpace) -> bool:
    m = minimal(g)
    if m.n == 0:
        return False
    ev = np.linalg.eigvals(m.A)
    return bool(np.any(np.abs(ev) <= _ORIGIN_TOL * max(1.0, float(np.max(np.abs(ev))))))


def _discrete_figures(k: StateSpace, g_d: StateSpace, gd_resp: np.ndarray, w: np.ndarray, c_h: np.ndarray,
                      Ts: float, margin: float) -> tuple[float, float, float] | None:
    """``(bandwidth, Ms, min(c_H - sigma_max(Htilde)))`` of the discretized block loop, or None if it fails."""
    kd = discretize(k.A, k.B, k.C, k.D, Ts, "tustin")
    ctrl = {"Ak": kd.A, "Bk": kd.B, "Ck": kd.C, "Dk": kd.D}
    rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(g_d.A, g_d.B, g_d.C, ctrl, g_d.D)))))
    if not schur_stable(rho):
        return None
    loop = -gd_resp @ StateSpace(kd.A, kd.B, kd.C, kd.D, Ts).response(w)  # error form K_e = -K
    r = loop.shape[1]
    S = np.linalg.inv(np.eye(r) + loop)
    s_max = np.linalg.norm(S, 2, axis=(1, 2))
    h = np.linalg.norm(loop @ S, 2, axis=(1, 2))
    ms = float(np.max(s_max))
    slack = float(np.min(c_h - h))
    if ms > MS_MAX or np.any(h > (1.0 - margin) * c_h):
        return None
    above = np.nonzero(s_max >= 1.0 / math.sqrt(2.0))[0]
    bandwidth = float(w[above[0]]) if above.size else float(w[-1])
    return bandwidth, ms, slack
