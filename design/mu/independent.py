"""The thesis's independent design (chapter 4) on any square continuous plant, with its certificate.

``design_independent``: Gtilde (:mod:`design.mu.approximation`), the discrete ``c_H`` on the
unit-circle grid, one design per block (one SISO loop per block by default), and the
certificate of the Tustin-discretized controller (:mod:`design.mu.certificate`). A design
whose certificate does not hold raises :class:`IndependentDesignError`.

Integral action is decided by the bound: it makes ``sigma_max(Htilde(0)) = 1``, which the
design condition ``sigma_max(Htilde) <= (1 - margin) c_H`` allows only when
``mu(E(0)) <= 1 - margin`` (:class:`IntegralDecision`). Then SISO loops are the LQG loops with
integral action of :mod:`design.mu.loop_design` and multi-loop blocks their multivariable
version; otherwise every block is designed without integral action, its DC gain placed below
the bound (:mod:`design.mu.block_design`), and the report states the offset this leaves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from design.discretize import discretize
from design.mu.approximation import DiagonalApproximation, diagonal_approximation
from design.mu.block_design import BlockDesign, design_block
from design.mu.blocks import LoopBlocks
from design.mu.bounds import mu_bounds_grid
from design.mu.certificate import (
    Certificate, certify, certify_work, discrete_grid, loops_from_controller, slowest_rate, zoh,
)
from design.mu.frequency import StateSpace, default_grid
from design.mu.interaction import (
    ErrorNorm, is_improper, relative_error, relative_error_norm, steady_state_dic, steady_state_frequency,
)
from design.mu.loop_design import CANDIDATES, LoopDesign, block_diagonal, design_loop, loop_states
from design.progress import Progress, stages


class IndependentDesignError(ValueError):
    """The independent design failed or its certificate does not hold."""


@dataclass(frozen=True)
class IntegralDecision:
    """Whether the interaction bound allows integral action: ``mu(E(0)) <= 1 - margin``."""

    allowed: bool
    mu_E0: float  # upper bound, over the blocks' structure
    c_H0: float  # 1 / mu(E(0))
    margin: float

    def report(self) -> dict:
        reason = (f"mu(E(0)) = {self.mu_E0:.4g} <= 1 - margin = {1 - self.margin:g}: sigma_max(Htilde(0)) = 1 "
                  f"is within (1 - margin) c_H(0)" if self.allowed else
                  f"mu(E(0)) = {self.mu_E0:.4g} > 1 - margin = {1 - self.margin:g}: the bound needs "
                  f"sigma_max(Htilde(0)) <= (1 - margin) c_H(0) = {(1 - self.margin) * self.c_H0:.4g} < 1, "
                  "which no integrator meets; loops without integral action leave a steady-state offset")
        return {"allowed": self.allowed, "mu_E0_upper": self.mu_E0, "c_H0": self.c_H0, "reason": reason}


@dataclass(frozen=True, eq=False)
class IndependentDesign:
    """Continuous block controllers (``du = K dy``), their discretization and the certificate."""

    loops: tuple[LoopDesign | BlockDesign, ...]  # one per block; LoopDesign: SISO with integral action
    approximation: DiagonalApproximation
    controller: dict  # continuous Ak, Bk, Ck, Dk (block diagonal)
    loop_states: tuple[tuple[int, int], ...]
    certificate: Certificate
    Ts: float
    margin: float
    integral: IntegralDecision
    gamma: ErrorNorm  # continuous, the thesis's gamma
    gamma_discrete: ErrorNorm  # the same on the certificate's unit-circle range

    @property
    def blocks(self) -> LoopBlocks:
        return self.approximation.loop_blocks

    def report(self, names: tuple[str, ...], ranges: Sequence[tuple[str, float, float]] | None = None) -> dict:
        """The design report; ``ranges``: per loop ``(unit, min, max)`` of the output, for the
        offsets in the output's units."""
        kind = ("with integral action" if self.integral.allowed else "without integral action (the interaction "
                "bound forbids it), Htilde(0) placed by a static Youla parameter")
        blocks = self.blocks
        labels = [", ".join(names[i] for i in g) for g in blocks.groups]
        certificate = self.certificate.report()
        return {
            "method": f"independent LQG per {'loop' if blocks.is_diagonal else 'block'} on Gtilde's "
                      f"{'diagonal' if blocks.is_diagonal else 'block diagonal'}, {kind}, "
                      "tuned until sigma_max(Htilde) <= (1 - margin) c_H in discrete time",
            "design_margin": self.margin,
            "blocks": blocks.as_list(),
            "integral_action": self.integral.report(),
            "loops": {label: loop.report() for label, loop in zip(labels, self.loops)},
            "loop_states": [list(r) for r in self.loop_states],
            "approximation": {**self.approximation.report(), "gamma": self.gamma.value,
                              "gamma_details": self.gamma.report(), "gamma_discrete": self.gamma_discrete.report()},
            "steady_state_offsets": offsets_in_units(certificate["steady_state"]["loops"], ranges),
            "certificate": certificate,
        }


def offsets_in_units(loops: list[dict], ranges: Sequence[tuple[str, float, float]] | None) -> list[dict]:
    """Each loop's offsets (fractions of a unit setpoint step) and, with the output's declared
    range, what a setpoint step of 10 % of that range leaves, in the output's unit."""
    out = []
    for k, loop in enumerate(loops):
        row = {"loop": loop["loop"], "integral_action": loop["integral_action"],
               "offset_design_loop": loop["offset_design_loop"], "offset_full_loop": loop["offset_full_loop"]}
        if ranges is not None:
            unit, low, high = ranges[k]
            step = 0.1 * (high - low)
            row["for_a_setpoint_step_of_10_percent_of_range"] = {
                "unit": unit, "range": [low, high], "step": step,
                "offset_design_loop": step * loop["offset_design_loop"],
                "offset_full_loop": step * loop["offset_full_loop"]}
        out.append(row)
    return out


def discrete_c_h(G: StateSpace, elements, Ts: float, w: np.ndarray, *, blocks: LoopBlocks | None = None,
                 progress: Progress | None = None) -> np.ndarray:
    """``c_H = 1 / mu(E_d)`` on ``w`` for the ZOH plant and ZOH Gtilde elements;
    ``progress(done, total)``: frequencies done of ``len(w)``."""
    blocks = blocks or LoopBlocks.singletons(G.D.shape[0])
    Gd = zoh(G, Ts)
    Gt = blocks.response([zoh(e, Ts) for e in elements], w)
    E = blocks.contiguous(relative_error(Gd.response(w), Gt))
    bounds = mu_bounds_grid(E, blocks.structure(), progress=progress)
    mu = np.array([b.upper for b in bounds])
    return np.where(mu > 0, 1.0 / np.where(mu > 0, mu, 1.0), np.inf)


def design_work(p: int, points: int) -> int:
    """The work units of :func:`design_independent` on ``p`` blocks and ``points`` frequencies:
    the c_H grid, every block's candidate tunings, the certificate's grids."""
    return points + p * CANDIDATES + certify_work(p, points)


def design_independent(
    G: StateSpace,
    Ts: float,
    names: tuple[str, ...],
    margin: float = 0.05,
    points: int = 200,
    approximation: DiagonalApproximation | None = None,
    *,
    blocks: LoopBlocks | None = None,
    progress: Progress | None = None,
) -> IndependentDesign:
    """Design and certify the decentralized controller for the continuous paired plant ``G``.

    ``blocks``: multi-loop blocks (default: one SISO loop each). ``progress(done, total)``:
    work units (mu grid frequencies and candidate tunings), ``total =`` :func:`design_work`
    ``(number of blocks, points)``."""
    if G.Ts is not None:
        raise IndependentDesignError("the independent design takes a continuous plant")
    if not 0 <= margin < 1:
        raise IndependentDesignError(f"margin: must satisfy 0 <= margin < 1, got {margin!r}")
    approximation = approximation or diagonal_approximation(G, blocks=blocks)
    blocks = approximation.loop_blocks
    elements = approximation.elements
    w = discrete_grid(Ts, slowest_rate(G) * 1e-2, points)
    nb = len(elements)
    c_h_stage, *block_stages, certify_stage = stages(progress, [len(w), *[CANDIDATES] * nb, certify_work(nb, len(w))])
    c_h = discrete_c_h(G, elements, Ts, w, blocks=blocks, progress=c_h_stage)
    dic = steady_state_dic(G, elements, blocks.structure(), steady_state_frequency(G), blocks)
    decision = IntegralDecision(dic.mu_upper <= 1.0 - margin, dic.mu_upper,
                                np.inf if dic.mu_upper == 0 else 1.0 / dic.mu_upper, margin)
    designs: list[LoopDesign | BlockDesign] = []
    for b, (e, stage) in enumerate(zip(elements, block_stages)):
        if decision.allowed and e.D.shape[0] == 1:
            designs.append(design_loop(b, e, zoh(e, Ts), w, c_h, Ts, margin, progress=stage))
        else:
            designs.append(design_block(b, e, zoh(e, Ts), w, c_h, Ts, margin, decision.allowed, decision.c_H0,
                                        progress=stage))
    controllers = [d.controller for d in designs]
    controller = block_diagonal(controllers, blocks)
    states = tuple(loop_states(controllers))
    discrete = discretize(controller["Ak"], controller["Bk"], controller["Ck"], controller["Dk"], Ts, "tustin")
    # Error form, as in the coefficient file: B and D change sign (e = -dy).
    loops = loops_from_controller(discrete.A, -discrete.B, discrete.C, -discrete.D, list(states), Ts, blocks)
    certificate = certify(G, elements, loops, names, Ts, points, blocks=blocks, progress=certify_stage)
    if not certificate.holds:
        raise IndependentDesignError(f"the certificate does not hold: {certificate.report()}")
    grid = default_grid(G.A, None)
    gamma = relative_error_norm(G, elements, blocks, float(grid[0]), float(grid[-1]), is_improper(G, elements, blocks))
    gamma_d = relative_error_norm(zoh(G, Ts), [zoh(e, Ts) for e in elements], blocks, float(w[0]), float(w[-1]))
    return IndependentDesign(tuple(designs), approximation, controller, states, certificate, Ts, margin, decision,
                             gamma, gamma_d)
