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
from design.mu.certificate import Certificate, certify, discrete_grid, loops_from_controller, slowest_rate, zoh
from design.mu.frequency import StateSpace
from design.mu.interaction import relative_error
from design.mu.loop_design import LoopDesign, block_diagonal, design_loop, loop_states
from design.mu.structure import Structure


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


def discrete_c_h(G: StateSpace, elements, Ts: float, w: np.ndarray) -> np.ndarray:
    """``c_H = 1 / mu(E_d)`` on ``w`` for the ZOH plant and ZOH Gtilde elements."""
    Gd = zoh(G, Ts)
    Gr = Gd.response(w)
    Gt = np.zeros_like(Gr)
    for i, e in enumerate(elements):
        Gt[:, i, i] = zoh(e, Ts).response(w)[:, 0, 0]
    mu = np.array([b.upper for b in mu_bounds_grid(relative_error(Gr, Gt), Structure.diagonal(G.D.shape[0]))])
    return np.where(mu > 0, 1.0 / np.where(mu > 0, mu, 1.0), np.inf)


def design_independent(
    G: StateSpace,
    Ts: float,
    names: tuple[str, ...],
    margin: float = 0.05,
    points: int = 200,
    approximation: DiagonalApproximation | None = None,
) -> IndependentDesign:
    """Design and certify the decentralized controller for the continuous paired plant ``G``."""
    if G.Ts is not None:
        raise IndependentDesignError("the independent design takes a continuous plant")
    if not 0 <= margin < 1:
        raise IndependentDesignError(f"margin: must satisfy 0 <= margin < 1, got {margin!r}")
    approximation = approximation or diagonal_approximation(G)
    elements = approximation.elements
    w = discrete_grid(Ts, slowest_rate(G) * 1e-2, points)
    c_h = discrete_c_h(G, elements, Ts, w)
    loops = tuple(design_loop(i, e, zoh(e, Ts), w, c_h, Ts, margin) for i, e in enumerate(elements))
    controller = block_diagonal([loop.controller for loop in loops])
    states = tuple(loop_states([loop.controller for loop in loops]))
    discrete = discretize(controller["Ak"], controller["Bk"], controller["Ck"], controller["Dk"], Ts, "tustin")
    # Error form, as in the coefficient file: B and D change sign (e = -dy).
    certificate = certify(G, elements, loops_from_controller(discrete.A, -discrete.B, discrete.C, -discrete.D,
                                                             list(states), Ts), names, Ts, points)
    if not certificate.holds:
        raise IndependentDesignError(f"the certificate does not hold: {certificate.report()}")
    return IndependentDesign(loops, approximation, controller, states, certificate, Ts, margin)
