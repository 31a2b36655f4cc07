"""The certificate of a decentralized discrete controller: the mu condition in the z-domain.

Everything is evaluated on the unit circle, ``z = exp(j w Ts)``, ``0 < w <= pi/Ts``, for the
system that actually runs: the ZOH-discretized plant ``G_d`` and Gtilde's ZOH elements with
the discrete controller blocks ``k_b(z)`` (error form, ``u_b = k_b e_b``, ``e = r - y``; one
SISO loop per block by default, :class:`~design.mu.blocks.LoopBlocks` for multi-loop blocks):

- ``Htilde_b = Gtilde_b k_b (I + Gtilde_b k_b)^-1``; ``E_d = (G_d - Gtilde_d) Gtilde_d^-1``;
  ``c_H = 1 / mu(E_d)`` over the blocks' structure (:mod:`design.mu.interaction`);
- the margin ``min_w (c_H - max_b sigma_max(Htilde_b))``, which must be positive;
- every mu upper bound checked independently (:func:`design.mu.bounds.check_upper`: the
  scaling inequality by Hermitian eigenvalues, and the Perron bound);
- DIC: ``mu(E(0)) < 1`` (continuous plant, as the limit w -> 0+);
- per block ``f``, the loop-failure statement: with block f opened (its outputs frozen) the
  remaining blocks satisfy ``max_{b != f} sigma_max(Htilde_b) < c_H`` of the remaining
  relative error (E without block f's rows and columns), with its margin;
- the preconditions of the theorem, checked: each block loop stable, ``G_d`` and
  ``Gtilde_d`` with equal unstable-pole counts (also for each remaining set after a
  failure), and as the final independent check the eigenvalues of the full discrete closed
  loop (plant with the block-diagonal controller);
- the steady state of a unit setpoint step on one loop, the others held: the design loop's
  offset ``1 - Htilde_ii(1)`` (Gtilde with its own block) and the full loop's
  ``1 - H_ii(1)`` with its couplings ``H_ji(1)`` (``H`` the closed loop of ``G_d``), both from
  closed-loop DC gains; a block has integral action when its controller has a pole at z = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from design.closed_loop import closed_loop_matrix, schur_stable
from design.discretize import discretize
from design.mu.blocks import LoopBlocks
from design.mu.bounds import check_upper, mu_bounds_grid
from design.mu.frequency import StateSpace, dc_gain, log_grid, setpoint_loop, unstable_count
from design.mu.interaction import W0, loop_failure_bound, relative_error, steady_state_dic, steady_state_frequency
from design.mu.loop_design import block_diagonal
from design.progress import Progress, stages

INTEGRATOR_TOL = 1e-9  # |z - 1| of a controller pole that counts as an integrator


class CertificateError(ValueError):
    """A controller or plant the certificate cannot be computed for."""


def zoh(sys: StateSpace, Ts: float) -> StateSpace:
    d = discretize(sys.A, sys.B, sys.C, sys.D, Ts, "zoh", balance=False)
    return StateSpace(d.A, d.B, d.C, d.D, Ts)


def discrete_grid(Ts: float, w_min: float, points: int) -> np.ndarray:
    """Log grid from ``w_min`` to the Nyquist frequency ``pi/Ts``."""
    return log_grid(w_min, math.pi / Ts, points)


def loops_from_controller(A, B, C, D, states: list[tuple[int, int]], Ts: float,
                          blocks: LoopBlocks | None = None) -> list[StateSpace]:
    """The error-form blocks of a block-diagonal discrete controller (coefficient-file form).

    Block ``b`` owns states ``states[b]`` and the inputs and outputs of its loops
    ``blocks.groups[b]`` (default: loop i alone); any coupling outside those blocks is an
    error (the controller would not be decentralized).
    """
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    p = D.shape[0]
    blocks = blocks or LoopBlocks.singletons(p)
    if blocks.p != p:
        raise CertificateError(f"loop_blocks: name {blocks.p} loops, the controller has {p}")
    if len(states) != len(blocks.groups):
        raise CertificateError(f"loop_states: expected {len(blocks.groups)} ranges, got {len(states)}")
    mask_A = np.zeros_like(A, bool)
    mask_B, mask_C, mask_D = np.zeros_like(B, bool), np.zeros_like(C, bool), np.zeros_like(D, bool)
    for g, (a, b) in zip(blocks.groups, states):
        mask_A[a:b, a:b] = True
        mask_B[a:b, list(g)] = True
        mask_C[list(g), a:b] = True
        mask_D[np.ix_(g, g)] = True
    for name, M, mask in (("A", A, mask_A), ("B", B, mask_B), ("C", C, mask_C), ("D", D, mask_D)):
        if np.any(M[~mask] != 0):
            raise CertificateError(f"$.controller.{name}: entries outside the loops' blocks: not decentralized")
    return [StateSpace(A[a:b, a:b], B[a:b][:, list(g)], C[list(g), a:b], D[np.ix_(g, g)], Ts)
            for g, (a, b) in zip(blocks.groups, states)]


@dataclass(frozen=True, eq=False)
class Certificate:
    """The certificate's figures (module docstring); ``w`` in rad/s.

    ``h[:, b]`` is ``sigma_max(Htilde_b)`` per block; ``design_dc`` the block-diagonal
    ``Htilde(1)``, ``full_dc`` the full loop's ``H(1)`` (outputs x setpoints, dimensionless per
    unit step); ``integral[b]``: block b's controller has a pole at z = 1.
    """

    w: np.ndarray
    Ts: float
    c_h: np.ndarray
    h: np.ndarray
    margin: float
    w_at_margin: float
    dic: dict
    failure: tuple[dict, ...]
    loops_stable: tuple[bool, ...]
    unstable_counts: dict
    closed_loop_spectral_radius: float
    mu_gap_max: float
    blocks: LoopBlocks
    names: tuple[str, ...]
    mu_check: dict
    design_dc: np.ndarray
    full_dc: np.ndarray
    integral: tuple[bool, ...]

    @property
    def holds(self) -> bool:
        return (self.margin > 0 and all(self.loops_stable) and schur_stable(self.closed_loop_spectral_radius)
                and self.unstable_counts["plant"] == self.unstable_counts["approximation"]
                and self.mu_check["holds"])

    def offsets(self) -> list[dict]:
        """Per loop: the steady-state offset of a unit setpoint step (module docstring)."""
        out = []
        for b, g in enumerate(self.blocks.groups):
            for i in g:
                others = {self.names[j]: float(self.full_dc[j, i]) for j in range(len(self.names)) if j != i}
                out.append({"loop": self.names[i], "integral_action": self.integral[b],
                            "offset_design_loop": float(1.0 - self.design_dc[i, i]),
                            "offset_full_loop": float(1.0 - self.full_dc[i, i]),
                            "full_loop_coupling": others})
        return out

    def report(self) -> dict:
        return {
            "condition": "sigma_max(Htilde(e^jwTs)) <= c_H(w) = 1/mu(E_d(e^jwTs)) at every grid frequency",
            "holds": self.holds,
            "grid": {"w_min": float(self.w[0]), "w_max": float(self.w[-1]), "points": int(len(self.w)),
                     "spacing": "log", "Ts": self.Ts, "z": "exp(j w Ts)"},
            "blocks": self.blocks.as_list(),
            "structure": self.blocks.structure().as_list(),
            "min_cH_minus_sigma_max_Htilde": self.margin,
            "w_at_min": self.w_at_margin,
            "min_cH": float(self.c_h.min()),
            "mu_bound_gap_max": self.mu_gap_max,
            "mu_upper_check": self.mu_check,
            "dic": self.dic,
            "loop_failure": list(self.failure),
            "loops_stable": list(self.loops_stable),
            "unstable_poles": self.unstable_counts,
            "closed_loop_spectral_radius": self.closed_loop_spectral_radius,
            "steady_state": {
                "setpoint_step": "unit step on one loop's setpoint, the other setpoints held; offset = 1 - y_i(inf)",
                "loops": self.offsets(),
            },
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
    blocks: LoopBlocks | None = None,
    progress: Progress | None = None,
) -> Certificate:
    """The certificate of discrete error-form ``loops`` (one per block) on continuous paired plant ``G``.

    ``progress(done, total)``: frequency points of its mu grids, ``total =``
    :func:`certify_work` ``(number of blocks, points)``."""
    p = G.D.shape[0]
    blocks = blocks or LoopBlocks.singletons(p)
    nb = len(blocks.groups)
    if len(loops) != nb or len(elements) != nb or len(names) != p or blocks.p != p:
        raise CertificateError(f"expected {nb} loops and elements (one per block) and {p} names")
    if G.Ts is not None:
        raise CertificateError("the certificate discretizes a continuous plant (ZOH at Ts)")
    Gd = zoh(G, Ts)
    gd = [zoh(e, Ts) for e in elements]
    w = discrete_grid(Ts, w_min or slowest_rate(G) * 1e-2, points)
    Gr = Gd.response(w)
    Gt = blocks.response(gd, w)
    E = relative_error(Gr, Gt)
    Ec = blocks.contiguous(E)
    structure = blocks.structure()
    grids = stages(progress, [len(w)] * (1 + nb))  # all blocks, then one grid per failed block
    bounds = mu_bounds_grid(Ec, structure, progress=grids[0])
    mu_up = np.array([b.upper for b in bounds])
    c_h = np.where(mu_up > 0, 1.0 / np.where(mu_up > 0, mu_up, 1.0), np.inf)
    h = np.empty((len(w), nb))
    stable = []
    for b, (k, g, group) in enumerate(zip(loops, gd, blocks.groups)):
        h[:, b] = _sigma_htilde(Gt[:, np.array(group)[:, None], np.array(group)[None, :]], k.response(w))
        ctrl = {"Ak": k.A, "Bk": -k.B, "Ck": k.C, "Dk": -k.D}  # error form: u = k e = -k y
        rho = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(g.A, g.B, g.C, ctrl, g.D)))))
        stable.append(schur_stable(rho))
    slack = c_h - h.max(axis=1)
    failure = tuple(_failure(E, h, w, f, names, Gd, gd, blocks, grids[1 + f]) for f in range(nb))
    counts = {"plant": unstable_count(Gd), "approximation": sum(unstable_count(e) for e in gd)}
    dic = steady_state_dic(G, elements, structure, steady_state_frequency(G), blocks).report()
    controller = _error_form(loops, blocks)
    return Certificate(
        w=w, Ts=Ts, c_h=c_h, h=h, margin=float(slack.min()), w_at_margin=float(w[int(np.argmin(slack))]),
        dic=dic, failure=failure, loops_stable=tuple(stable), unstable_counts=counts,
        closed_loop_spectral_radius=_full_loop_radius(Gd, controller),
        mu_gap_max=float(max(b.gap for b in bounds)), blocks=blocks, names=tuple(names),
        mu_check=_mu_check(Ec, structure, bounds),
        design_dc=_design_dc(gd, loops, blocks), full_dc=_dc_or_nan(Gd, controller),
        integral=tuple(bool(k.n and np.any(np.abs(np.linalg.eigvals(k.A) - 1.0) <= INTEGRATOR_TOL)) for k in loops),
    )


def _sigma_htilde(gt: np.ndarray, kr: np.ndarray) -> np.ndarray:
    """``sigma_max(gt k (I + gt k)^-1)`` per frequency for stacks ``(K, r, r)``."""
    if gt.shape[1] == 1:  # SISO: the scalar form (bit for bit the SISO certificate's)
        loop = gt[:, 0, 0] * kr[:, 0, 0]
        return np.abs(loop / (1.0 + loop))
    L = gt @ kr
    H = np.linalg.solve(np.swapaxes(np.eye(L.shape[1]) + L, 1, 2), np.swapaxes(L, 1, 2))  # (L (I+L)^-1)'
    return np.linalg.norm(np.swapaxes(H, 1, 2), 2, axis=(1, 2))


def _mu_check(Ec: np.ndarray, structure, bounds) -> dict:
    """Every upper bound of the grid checked by :func:`design.mu.bounds.check_upper`."""
    checks = [check_upper(M, structure, b) for M, b in zip(Ec, bounds)]
    ratios = [b.upper / c.perron for b, c in zip(bounds, checks) if c.perron > 0]
    return {"holds": all(c.holds for c in checks),
            "method": "beta^2 D - E^H D E >= 0 (D = S^H S) by Hermitian eigenvalues at every grid frequency; "
                      "Perron bound rho(block norms of E) as a closed-form ceiling",
            "min_scaling_residual": float(min(c.residual for c in checks)),
            "max_upper_over_perron": float(max(ratios)) if ratios else 0.0}


def certify_work(p: int, points: int) -> int:
    """The work units of :func:`certify` on ``p`` blocks: frequency points of its ``1 + p`` mu grids."""
    return (1 + p) * points


def slowest_rate(G: StateSpace) -> float:
    """The slowest nonzero pole rate of G in rad/s (grid starts two decades below it)."""
    ev = np.abs(np.linalg.eigvals(G.A))
    ev = ev[ev > 1e-9 * max(1.0, ev.max())]
    return float(ev.min()) if ev.size else W0


def _failure(E, h, w, f: int, names, Gd: StateSpace, gd, blocks: LoopBlocks, progress: Progress | None = None) -> dict:
    keep, _ = blocks.without(f)
    rest_blocks = [b for b in range(len(blocks.groups)) if b != f]
    c_rest, _ = loop_failure_bound(E, f, blocks=blocks, progress=progress)
    slack = c_rest - h[:, rest_blocks].max(axis=1)
    margin = float(slack.min())
    same = unstable_count(Gd.sub(keep, keep)) == sum(unstable_count(gd[b]) for b in rest_blocks)
    holds = margin > 0 and same
    rest = ", ".join(names[k] for k in keep)
    failed = ", ".join(names[k] for k in blocks.groups[f])
    what = "loop" if len(blocks.groups[f]) == 1 else "block"
    return {
        "failed_loop": failed,
        "statement": (f"if the {failed} {what} fails (output frozen or lost), the remaining loops ({rest}) "
                      f"satisfy the mu condition with margin {margin:.4g}" if holds else
                      f"if the {failed} {what} fails, the mu condition for the remaining loops ({rest}) "
                      f"is NOT certified (margin {margin:.4g}, unstable-pole counts equal: {same})"),
        "holds": holds,
        "margin": margin,
        "w_at_min": float(w[int(np.argmin(slack))]),
        "unstable_pole_counts_equal": same,
    }


def _error_form(loops: list[StateSpace], blocks: LoopBlocks) -> StateSpace:
    """The whole error-form controller ``u = k e`` (block diagonal), as one system."""
    k = block_diagonal(loops, blocks)
    return StateSpace(k["Ak"], k["Bk"], k["Ck"], k["Dk"], loops[0].Ts)


def _full_loop_radius(Gd: StateSpace, k: StateSpace) -> float:
    """Spectral radius of the discrete closed loop: plant and block-diagonal controller."""
    ctrl = {"Ak": k.A, "Bk": -k.B, "Ck": k.C, "Dk": -k.D}  # the file's u = k e = -k y
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(Gd.A, Gd.B, Gd.C, ctrl, Gd.D)))))


def _dc_or_nan(plant: StateSpace, k: StateSpace) -> np.ndarray:
    """``H(1)`` from setpoints to outputs; NaN when the loop has a pole at z = 1 (not stable)."""
    loop = setpoint_loop(plant, k)
    if not schur_stable(float(np.max(np.abs(np.linalg.eigvals(loop.A)))) if loop.n else 0.0):
        return np.full((plant.C.shape[0],) * 2, np.nan)
    return dc_gain(loop)


def _design_dc(gd: list[StateSpace], loops: list[StateSpace], blocks: LoopBlocks) -> np.ndarray:
    """The block-diagonal ``Htilde(1)``: each Gtilde block with its own controller block."""
    p = blocks.p
    out = np.zeros((p, p))
    for g, k, group in zip(gd, loops, blocks.groups):
        out[np.ix_(group, group)] = _dc_or_nan(g, k)
    return out
