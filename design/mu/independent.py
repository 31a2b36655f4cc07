"""The thesis's independent design (chapter 4) on any square continuous plant, with its certificate.

``design_independent``: Gtilde (:mod:`design.mu.approximation`), the discrete ``c_H`` on the
unit-circle grid, one SISO design per loop (:mod:`design.mu.loop_design`), and the
certificate of the Tustin-discretized controller (:mod:`design.mu.certificate`). A design
whose certificate does not hold raises :class:`IndependentDesignError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.discretize import discretize
from design.mu.approximation import DiagonalApproximation, diagonal_approximation
from design.mu.bounds import mu_bounds_grid
from design.mu.certificate import (
    Certificate, certify, certify_work, discrete_grid, loops_from_controller, slowest_rate, zoh,
)
from design.mu.frequency import StateSpace
from design.mu.interaction import relative_error
from design.mu.loop_design import CANDIDATES, LoopDesign, block_diagonal, design_loop, loop_states
from design.mu.structure import Structure
from design.progress import Progress, stages


class IndependentDesignError(ValueError):
    """The independent design failed or its certificate does not hold."""


@dataclass(frozen=True, eq=False)
class IndependentDesign:
    """Continuous loops (``du = K dy``), their discretization and the certificate."""

    loops: tuple[LoopDesign, ...]
    approximation: DiagonalApproximation
    controller: dict  # continuous Ak, Bk, Ck, Dk (block diagonal)
    loop_states: tuple[tuple[int, int], ...]
    certificate: Certificate
    Ts: float
    margin: float

    def report(self, names: tuple[str, ...]) -> dict:
        return {
            "method": "independent SISO LQG with integral action per loop on Gtilde's diagonal, "
                      "tuned until sigma_max(Htilde) <= (1 - margin) c_H in discrete time",
            "design_margin": self.margin,
            "loops": {name: loop.report() for name, loop in zip(names, self.loops)},
            "loop_states": [list(r) for r in self.loop_states],
            "approximation": self.approximation.report(),
            "certificate": self.certificate.report(),
        }


def discrete_c_h(G: StateSpace, elements, Ts: float, w: np.ndarray, *,
                 progress: Progress | None = None) -> np.ndarray:
    """``c_H = 1 / mu(E_d)`` on ``w`` for the ZOH plant and ZOH Gtilde elements;
    ``progress(done, total)``: frequencies done of ``len(w)``."""
    Gd = zoh(G, Ts)
    Gr = Gd.response(w)
    Gt = np.zeros_like(Gr)
    for i, e in enumerate(elements):
        Gt[:, i, i] = zoh(e, Ts).response(w)[:, 0, 0]
    bounds = mu_bounds_grid(relative_error(Gr, Gt), Structure.diagonal(G.D.shape[0]), progress=progress)
    mu = np.array([b.upper for b in bounds])
    return np.where(mu > 0, 1.0 / np.where(mu > 0, mu, 1.0), np.inf)


def design_work(p: int, points: int) -> int:
    """The work units of :func:`design_independent` on ``p`` loops and ``points`` frequencies:
    the c_H grid, every loop's candidate tunings, the certificate's grids."""
    return points + p * CANDIDATES + certify_work(p, points)


def design_independent(
    G: StateSpace,
    Ts: float,
    names: tuple[str, ...],
    margin: float = 0.05,
    points: int = 200,
    approximation: DiagonalApproximation | None = None,
    *,
    progress: Progress | None = None,
) -> IndependentDesign:
    """Design and certify the decentralized controller for the continuous paired plant ``G``.

    ``progress(done, total)``: work units (mu grid frequencies and candidate tunings), ``total
    =`` :func:`design_work` ``(p, points)``."""
    if G.Ts is not None:
        raise IndependentDesignError("the independent design takes a continuous plant")
    if not 0 <= margin < 1:
        raise IndependentDesignError(f"margin: must satisfy 0 <= margin < 1, got {margin!r}")
    approximation = approximation or diagonal_approximation(G)
    elements = approximation.elements
    w = discrete_grid(Ts, slowest_rate(G) * 1e-2, points)
    p = len(elements)
    c_h_stage, *loop_stages, certify_stage = stages(progress, [len(w), *[CANDIDATES] * p, certify_work(p, len(w))])
    c_h = discrete_c_h(G, elements, Ts, w, progress=c_h_stage)
    loops = tuple(design_loop(i, e, zoh(e, Ts), w, c_h, Ts, margin, progress=stage)
                  for (i, e), stage in zip(enumerate(elements), loop_stages))
    controller = block_diagonal([loop.controller for loop in loops])
    states = tuple(loop_states([loop.controller for loop in loops]))
    discrete = discretize(controller["Ak"], controller["Bk"], controller["Ck"], controller["Dk"], Ts, "tustin")
    # Error form, as in the coefficient file: B and D change sign (e = -dy).
    certificate = certify(G, elements, loops_from_controller(discrete.A, -discrete.B, discrete.C, -discrete.D,
                                                             list(states), Ts), names, Ts, points,
                          progress=certify_stage)
    if not certificate.holds:
        raise IndependentDesignError(f"the certificate does not hold: {certificate.report()}")
    return IndependentDesign(loops, approximation, controller, states, certificate, Ts, margin)
