"""Independent SISO loop design on Gtilde's diagonal, iterated until the mu condition holds.

Each loop ``i`` is designed on ``gtilde_i`` alone: a continuous LQG controller
with integral action (method choice, the thesis leaves it open; LQG handles stable,
integrating and unstable elements and non-minimum-phase zeros alike):

- the element is normalized to unit gain at the interaction crossover ``w_x`` (the first
  grid frequency where ``c_H < 1``), so one weight range serves every loop;
- LQR on ``(x, xi)`` with ``xi' = e = -y``: ``Q = q diag(c'c, w_I^2)``, ``R = 1``;
- a Kalman filter with input-side process noise ``q b b' + 1e-9 I`` and unit sensor noise;
- the tuning ``(q, w_I)`` is scanned, ``w_I`` in ``w_x * (0.1, 0.3, 1)``, ``q`` over
  ``1e-4 .. 1e8``; each candidate is discretized (Tustin, ``design.discretize``) and checked
  in discrete time against the ZOH plant: the SISO loop is stable (eigenvalues), the
  sensitivity peak is at most ``MS_MAX`` and ``|htilde_i(e^jwTs)| <= (1 - margin) c_H(w)`` at
  every grid frequency. Among the candidates that pass, the one with the widest sensitivity
  bandwidth (first grid ``w`` where ``|s_i| >= 1/sqrt(2)``) is kept, ties going to the larger
  slack ``min(c_H - |htilde_i|)``.

Because ``c_H`` depends on the plant only, the loops are independent: the iteration is a
search per loop, and detuning one loop never invalidates another.

Used when the interaction bound allows integral action (``mu(E(0)) <= 1 - margin``, see
:mod:`design.mu.independent`); loops without it and multi-loop blocks are designed by
:mod:`design.mu.block_design`.

Controllers are returned as ``du = K(s) dy`` (``Ak, Bk, Ck, Dk``, deviation variables), the
input convention of :func:`design.lti_emit.lti_document`; the error-form controller is
``K_e = -K``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from design.closed_loop import closed_loop_matrix, schur_stable
from design.discretize import discretize
from design.mu.blocks import LoopBlocks
from design.mu.frequency import StateSpace
from design.progress import Progress, counting

MS_MAX = 2.0  # sensitivity peak bound: gain margin >= 2, phase margin >= 29 deg
Q_GRID = tuple(10.0**k for k in np.arange(-4.0, 8.01, 0.5))
WI_FACTORS = (0.1, 0.3, 1.0)
CANDIDATES = len(Q_GRID) * len(WI_FACTORS)  # tunings scanned per loop


class LoopDesignError(ValueError):
    """No tuning of a loop satisfies the mu condition; names the loop."""


@dataclass(frozen=True, eq=False)
class LoopDesign:
    """One loop's continuous controller (``du = K dy``) and the figures it was chosen by."""

    controller: StateSpace
    q: float
    w_I: float
    bandwidth: float  # rad/s, sensitivity bandwidth in discrete time
    ms: float  # sensitivity peak
    margin: float  # min over the grid of (c_H - |htilde_i|), discrete
    candidates: int
    feasible: int

    def report(self) -> dict:
        return {"size": 1, "integral_action": True, "q": self.q, "w_I": self.w_I,
                "bandwidth_rad_s": self.bandwidth, "ms": self.ms,
                "min_cH_minus_abs_htilde": self.margin, "order": self.controller.n,
                "candidates": self.candidates, "feasible": self.feasible}


def kalman_gain(g: StateSpace, q: float) -> np.ndarray:
    """Steady-state Kalman gain of ``g`` with process noise ``q b b' + 1e-9 I``, unit sensor noise."""
    n = g.A.shape[0]
    S = scipy.linalg.solve_continuous_are(g.A.T, g.C.T, q * g.B @ g.B.T + 1e-9 * np.eye(n), np.eye(1))
    return S @ g.C.T


def lqg_integral(g: StateSpace, q: float, w_I: float, L: np.ndarray | None = None) -> StateSpace:
    """The LQG controller with integral action for SISO ``g`` (module docstring), ``du = K dy``.

    ``L``: the Kalman gain if already computed (:func:`kalman_gain` of the same ``q``).
    """
    A, b, c, d = g.A, g.B, g.C, g.D
    n = A.shape[0]
    Aa = np.block([[A, np.zeros((n, 1))], [-c, np.zeros((1, 1))]])
    Ba = np.vstack([b, -d])
    Q = q * scipy.linalg.block_diag(c.T @ c, np.array([[w_I**2]]))
    P = scipy.linalg.solve_continuous_are(Aa, Ba, Q + 1e-12 * np.eye(n + 1), np.eye(1))
    K = Ba.T @ P
    Kx, Ki = K[:, :n], K[:, n:]
    L = kalman_gain(g, q) if L is None else L
    bd = b - L @ d
    Ak = np.block([[A - L @ c - bd @ Kx, -bd @ Ki], [np.zeros((1, n)), np.zeros((1, 1))]])
    Bk = np.vstack([L, -np.ones((1, 1))])
    Ck = np.hstack([-Kx, -Ki])
    return StateSpace(Ak, Bk, Ck, np.zeros((1, 1)))


def design_loop(
    index: int,
    g: StateSpace,
    g_d: StateSpace,
    w: np.ndarray,
    c_h: np.ndarray,
    Ts: float,
    margin: float = 0.05,
    *,
    progress: Progress | None = None,
) -> LoopDesign:
    """Scan the tuning of loop ``index`` (module docstring) against the discrete ``c_h`` on ``w``.

    ``g``: the continuous element ``gtilde_i``; ``g_d``: its ZOH discretization at ``Ts``.
    ``progress(done, total)``: candidates tried of ``CANDIDATES``.
    """
    crossing = np.nonzero(c_h < 1.0)[0]
    w_x = float(w[crossing[0]]) if crossing.size else float(np.sqrt(w[0] * w[-1]))
    gain = abs(complex(g.response(np.array([w_x]))[0, 0, 0]))
    if gain == 0:
        raise LoopDesignError(f"loop {index}: gtilde has no gain at the crossover {w_x:g} rad/s")
    scale = 1.0 / gain  # u = scale * u_normalized: unit gain at w_x
    g_n = StateSpace(g.A, g.B * scale, g.C, g.D * scale)
    gd_resp = g_d.response(w)[:, 0, 0]
    best, tried, ok = None, 0, 0
    with counting(progress, CANDIDATES) as step:
        for q in Q_GRID:
            try:
                L = kalman_gain(g_n, q)
            except (np.linalg.LinAlgError, ValueError):
                tried += len(WI_FACTORS)
                continue
            for factor in WI_FACTORS:
                step(tried)  # the candidates finished so far
                tried += 1
                try:
                    k_n = lqg_integral(g_n, q, factor * w_x, L)
                except (np.linalg.LinAlgError, ValueError):
                    continue
                k = StateSpace(k_n.A, k_n.B, k_n.C * scale, k_n.D * scale)
                figures = _discrete_figures(k, g_d, gd_resp, w, c_h, Ts, margin)
                if figures is None:
                    continue
                ok += 1
                bandwidth, ms, slack = figures
                # Widest bandwidth (a grid frequency, so ties happen); among those the largest slack.
                if best is None or (bandwidth, slack) > (best[0], best[2]):
                    best = (bandwidth, ms, slack, q, factor * w_x, k)
    if best is None:
        raise LoopDesignError(
            f"loop {index}: no tuning satisfies |htilde| <= (1 - {margin:g}) c_H with a stable loop and "
            f"Ms <= {MS_MAX:g} ({tried} candidates)")
    bandwidth, ms, slack, q, w_I, k = best
    return LoopDesign(k, q, w_I, bandwidth, ms, slack, tried, ok)


def _discrete_figures(k: StateSpace, g_d: StateSpace, gd_resp: np.ndarray, w: np.ndarray, c_h: np.ndarray,
                      Ts: float, margin: float):
    """``(bandwidth, Ms, min(c_H - |htilde|))`` of the discretized loop, or None if it fails."""
    kd = discretize(k.A, k.B, k.C, k.D, Ts, "tustin")
    kd_ss = StateSpace(kd.A, kd.B, kd.C, kd.D, Ts)
    ctrl = {"Ak": kd.A, "Bk": kd.B, "Ck": kd.C, "Dk": kd.D}
    rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(g_d.A, g_d.B, g_d.C, ctrl, g_d.D)))))
    if not schur_stable(rho):
        return None
    loop = -gd_resp * kd_ss.response(w)[:, 0, 0]  # K_e = -K
    s = 1.0 / (1.0 + loop)
    h = loop * s
    ms = float(np.max(np.abs(s)))
    slack = float(np.min(c_h - np.abs(h)))
    if ms > MS_MAX or np.any(np.abs(h) > (1.0 - margin) * c_h):
        return None
    above = np.nonzero(np.abs(s) >= 1.0 / math.sqrt(2.0))[0]
    bandwidth = float(w[above[0]]) if above.size else float(w[-1])
    return bandwidth, ms, slack


def block_diagonal(loops: list[StateSpace], blocks: LoopBlocks | None = None) -> dict:
    """``Ak, Bk, Ck, Dk`` of the decentralized controller: block b reads and drives the loops
    ``blocks.groups[b]`` (default: loop i alone, input i and output i)."""
    blocks = blocks or LoopBlocks.singletons(len(loops))
    p = blocks.p
    Ak = scipy.linalg.block_diag(*[k.A for k in loops])
    n = Ak.shape[0]
    Bk, Ck, Dk = np.zeros((n, p)), np.zeros((p, n)), np.zeros((p, p))
    for (a, b), k, g in zip(loop_states(loops), loops, blocks.groups):
        Bk[a:b, list(g)] = k.B
        Ck[list(g), a:b] = k.C
        Dk[np.ix_(g, g)] = k.D
    return {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}


def loop_states(loops: list[StateSpace]) -> list[tuple[int, int]]:
    """Half-open state ranges of each loop (or block) in :func:`block_diagonal`."""
    out, start = [], 0
    for k in loops:
        out.append((start, start + k.n))
        start += k.n
    return out
