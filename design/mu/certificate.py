"""The certificate of a decentralized discrete controller: the mu condition in the z-domain.

Everything is evaluated on the unit circle, ``z = exp(j w Ts)``, ``0 < w <= pi/Ts``, for the
system that actually runs: the ZOH-discretized plant ``G_d`` and Gtilde's ZOH elements with
the discrete controller loops ``k_i(z)`` (error form, ``u_i = k_i e_i``, ``e = r - y``):

- ``htilde_i = gtilde_i k_i / (1 + gtilde_i k_i)``; ``E_d = (G_d - Gtilde_d) Gtilde_d^-1``;
  ``c_H = 1 / mu(E_d)`` (:mod:`design.mu.interaction`);
- the margin ``min_w (c_H - max_i |htilde_i|)``, which must be positive;
- DIC: ``mu(E(0)) < 1`` (continuous plant, as the limit w -> 0+);
- per loop ``f``, the loop-failure statement: with loop f opened (its output frozen) the
  remaining loops satisfy ``max_{i != f} |htilde_i| < c_H`` of the remaining relative error
  (E without row and column f), with its margin;
- the preconditions of the theorem, checked: each SISO loop stable, ``G_d`` and
  ``Gtilde_d`` with equal unstable-pole counts (also for each remaining set after a
  failure), and as the final independent check the eigenvalues of the full discrete closed
  loop (plant with the block-diagonal controller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from design.closed_loop import closed_loop_matrix, schur_stable
from design.discretize import discretize
from design.mu.frequency import StateSpace, log_grid, unstable_count
from design.mu.loop_design import block_diagonal
from design.mu.interaction import W0, loop_failure_bound, relative_error, steady_state_dic, steady_state_frequency
from design.mu.bounds import mu_bounds_grid
from design.mu.structure import Structure
from design.progress import Progress, stages


class CertificateError(ValueError):
    """A controller or plant the certificate cannot be computed for."""


def zoh(sys: StateSpace, Ts: float) -> StateSpace:
    d = discretize(sys.A, sys.B, sys.C, sys.D, Ts, "zoh", balance=False)
    return StateSpace(d.A, d.B, d.C, d.D, Ts)


def discrete_grid(Ts: float, w_min: float, points: int) -> np.ndarray:
    """Log grid from ``w_min`` to the Nyquist frequency ``pi/Ts``."""
    return log_grid(w_min, math.pi / Ts, points)


def loops_from_controller(A, B, C, D, states: list[tuple[int, int]], Ts: float) -> list[StateSpace]:
    """The SISO error-form loops of a block-diagonal discrete controller (coefficient-file form).

    Loop ``i`` owns states ``states[i]``, input i and output i; any coupling outside those
    blocks is an error (the controller would not be decentralized).
    """
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    p = D.shape[0]
    if len(states) != p:
        raise CertificateError(f"loop_states: expected {p} ranges, got {len(states)}")
    mask_A = np.zeros_like(A, bool)
    mask_B, mask_C, mask_D = np.zeros_like(B, bool), np.zeros_like(C, bool), np.eye(p, dtype=bool)
    for i, (a, b) in enumerate(states):
        mask_A[a:b, a:b] = True
        mask_B[a:b, i] = True
        mask_C[i, a:b] = True
    for name, M, mask in (("A", A, mask_A), ("B", B, mask_B), ("C", C, mask_C), ("D", D, mask_D)):
        if np.any(M[~mask] != 0):
            raise CertificateError(f"$.controller.{name}: entries outside the loops' blocks: not decentralized")
    return [StateSpace(A[a:b, a:b], B[a:b, [i]], C[[i], a:b], D[[i], [i]].reshape(1, 1), Ts)
            for i, (a, b) in enumerate(states)]


@dataclass(frozen=True, eq=False)
class Certificate:
    """The certificate's figures (module docstring); ``w`` in rad/s."""

    w: np.ndarray
    Ts: float
    c_h: np.ndarray
    h: np.ndarray  # (K, p) |htilde_i|
    margin: float
    w_at_margin: float
    dic: dict
    failure: tuple[dict, ...]
    loops_stable: tuple[bool, ...]
    unstable_counts: dict
    closed_loop_spectral_radius: float
    mu_gap_max: float

    @property
    def holds(self) -> bool:
        return (self.margin > 0 and all(self.loops_stable) and schur_stable(self.closed_loop_spectral_radius)
                and self.unstable_counts["plant"] == self.unstable_counts["approximation"])

    def report(self) -> dict:
        return {
            "condition": "sigma_max(Htilde(e^jwTs)) <= c_H(w) = 1/mu(E_d(e^jwTs)) at every grid frequency",
            "holds": self.holds,
            "grid": {"w_min": float(self.w[0]), "w_max": float(self.w[-1]), "points": int(len(self.w)),
                     "spacing": "log", "Ts": self.Ts, "z": "exp(j w Ts)"},
            "min_cH_minus_sigma_max_Htilde": self.margin,
            "w_at_min": self.w_at_margin,
            "min_cH": float(self.c_h.min()),
            "mu_bound_gap_max": self.mu_gap_max,
            "dic": self.dic,
            "loop_failure": list(self.failure),
            "loops_stable": list(self.loops_stable),
            "unstable_poles": self.unstable_counts,
            "closed_loop_spectral_radius": self.closed_loop_spectral_radius,
        }


def certify(
    G: StateSpace,
    elements: tuple[StateSpace, ...],
    loops: list[StateSpace],
    names: tuple[str, ...],
    Ts: float,
    points: int = 200,
    w_min: float | None = None,
    *,
    progress: Progress | None = None,
) -> Certificate:
    """The certificate of discrete error-form ``loops`` on continuous paired plant ``G``.

    ``progress(done, total)``: frequency points of its mu grids, ``total =``
    :func:`certify_work` ``(p, points)``."""
    p = G.D.shape[0]
    if len(loops) != p or len(elements) != p or len(names) != p:
        raise CertificateError(f"expected {p} loops, elements and names")
    if G.Ts is not None:
        raise CertificateError("the certificate discretizes a continuous plant (ZOH at Ts)")
    Gd = zoh(G, Ts)
    gd = [zoh(e, Ts) for e in elements]
    w = discrete_grid(Ts, w_min or slowest_rate(G) * 1e-2, points)
    Gr = Gd.response(w)
    Gt = np.zeros_like(Gr)
    for i, e in enumerate(gd):
        Gt[:, i, i] = e.response(w)[:, 0, 0]
    E = relative_error(Gr, Gt)
    grids = stages(progress, [len(w)] * (1 + p))  # all loops, then one grid per failed loop
    bounds = mu_bounds_grid(E, Structure.diagonal(p), progress=grids[0])
    mu_up = np.array([b.upper for b in bounds])
    c_h = np.where(mu_up > 0, 1.0 / np.where(mu_up > 0, mu_up, 1.0), np.inf)
    h = np.empty((len(w), p))
    stable = []
    for i, (k, g) in enumerate(zip(loops, gd)):
        loop = np.diagonal(Gt, axis1=1, axis2=2)[:, i] * k.response(w)[:, 0, 0]
        h[:, i] = np.abs(loop / (1.0 + loop))
        ctrl = {"Ak": k.A, "Bk": -k.B, "Ck": k.C, "Dk": -k.D}  # error form: u = k e = -k y
        rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(g.A, g.B, g.C, ctrl, g.D)))))
        stable.append(schur_stable(rho))
    slack = c_h - h.max(axis=1)
    failure = tuple(_failure(E, h, w, f, names, Gd, gd, grids[1 + f]) for f in range(p))
    counts = {"plant": unstable_count(Gd), "approximation": sum(unstable_count(e) for e in gd)}
    dic = steady_state_dic(G, elements, Structure.diagonal(p), steady_state_frequency(G)).report()
    return Certificate(
        w=w, Ts=Ts, c_h=c_h, h=h, margin=float(slack.min()), w_at_margin=float(w[int(np.argmin(slack))]),
        dic=dic, failure=failure, loops_stable=tuple(stable), unstable_counts=counts,
        closed_loop_spectral_radius=_full_loop_radius(Gd, loops),
        mu_gap_max=float(max(b.gap for b in bounds)),
    )


def certify_work(p: int, points: int) -> int:
    """The work units of :func:`certify` on ``p`` loops: frequency points of its ``1 + p`` mu grids."""
    return (1 + p) * points


def slowest_rate(G: StateSpace) -> float:
    """The slowest nonzero pole rate of G in rad/s (grid starts two decades below it)."""
    ev = np.abs(np.linalg.eigvals(G.A))
    ev = ev[ev > 1e-9 * max(1.0, ev.max())]
    return float(ev.min()) if ev.size else W0


def _failure(E, h, w, f: int, names, Gd: StateSpace, gd, progress: Progress | None = None) -> dict:
    keep = [k for k in range(E.shape[1]) if k != f]
    c_rest, _ = loop_failure_bound(E, f, progress=progress)
    slack = c_rest - h[:, keep].max(axis=1)
    margin = float(slack.min())
    same = unstable_count(Gd.sub(keep, keep)) == sum(unstable_count(gd[k]) for k in keep)
    holds = margin > 0 and same
    rest = ", ".join(names[k] for k in keep)
    return {
        "failed_loop": names[f],
        "statement": (f"if the {names[f]} loop fails (output frozen or lost), the remaining loops ({rest}) "
                      f"satisfy the mu condition with margin {margin:.4g}" if holds else
                      f"if the {names[f]} loop fails, the mu condition for the remaining loops ({rest}) "
                      f"is NOT certified (margin {margin:.4g}, unstable-pole counts equal: {same})"),
        "holds": holds,
        "margin": margin,
        "w_at_min": float(w[int(np.argmin(slack))]),
        "unstable_pole_counts_equal": same,
    }


def _full_loop_radius(Gd: StateSpace, loops: list[StateSpace]) -> float:
    """Spectral radius of the discrete closed loop: plant and block-diagonal controller."""
    k = block_diagonal(loops)  # error form per loop; the file's u = k e = -k y
    ctrl = {"Ak": k["Ak"], "Bk": -k["Bk"], "Ck": k["Ck"], "Dk": -k["Dk"]}
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(Gd.A, Gd.B, Gd.C, ctrl, Gd.D)))))
