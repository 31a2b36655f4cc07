"""Interaction measures of a square plant under a given pairing (thesis chapter 4).

Loop ``i`` closes output ``i`` with input ``pairing.inputs[i]``; the paired plant ``G`` has
its inputs reordered so that loop i's pair sits on the diagonal. With ``Gtilde`` its
diagonal approximation (:mod:`design.mu.approximation`):

- relative error ``E = (G - Gtilde) Gtilde^-1``; interaction measure ``mu(E(jw))`` for the
  diagonal structure of ``Htilde = Gtilde K (I + Gtilde K)^-1``;
- ``c_H(w)`` solves ``mu_Delta([[0, E], [c_H I, 0]]) = 1`` with ``Delta = diag(Htilde,
  Htilde)``. A similarity by ``diag(sqrt(c) I, I)`` (it commutes with Delta) shows
  ``mu([[0, E], [c I, 0]]) = sqrt(c) mu([[0, E], [I, 0]])``, so
  ``c_H = 1 / mu([[0, E], [I, 0]])^2`` with no search, and with ``D2 = t D1`` scalings the
  upper bound of that doubled problem is ``sqrt(mu_upper(E))``: ``c_H = 1 / mu(E)``. The grid
  uses ``1 / mu_upper(E)`` (a lower bound of the true c_H: the safe side) and recomputes the
  doubled definition at every ``CHECK_EVERY``-th frequency; a relative difference above
  ``CHECK_TOL`` is an error.
- When ``E`` is improper (continuous time, some ``G_ij`` of lower relative degree than
  ``gtilde_jj``) the control-sensitivity form is used instead: ``E Htilde = (G - Gtilde)
  Rtilde`` with ``Rtilde = K (I + Gtilde K)^-1``, so the condition is
  ``sigma_max(Rtilde) <= c_R = 1 / mu(G - Gtilde)``.
- RGA ``Lambda = G o (G^-1)'``, at steady state and over frequency; DIC ``mu(E(0)) < 1``;
  the RHP zero-crossing bound ``1 / mu(G12 G22^-1 G21 G11^-1)`` of a two-block split.

``gamma``, the thesis's size of the approximation error, is the L-infinity norm of the relative
error, ``sup_w sigma_max(E(jw))`` (:func:`relative_error_norm`): evaluated on a log grid of
``GAMMA_POINTS_PER_DECADE`` points per decade and refined at the grid's peak by a bounded
scalar search; unbounded (None) when ``E`` is improper or has a pole at steady state.

Multi-loop blocks (:class:`~design.mu.blocks.LoopBlocks`): ``Gtilde`` is block diagonal,
``Htilde`` has one full block per group, and every mu is taken over that structure after the
loops are reordered to the block order.

Plants with poles at the origin make ``G(0)`` infinite; every measure here is invariant
under diagonal scaling of G's rows and columns, so the steady-state values are taken as the
limit ``w -> 0+`` (evaluated at ``W0`` times the slowest nonzero pole rate) after
equilibrating rows and columns, and reported with the frequency used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from design.mu.approximation import DiagonalApproximation, diagonal_approximation
from design.mu.blocks import LoopBlocks
from design.mu.bounds import MuBounds, mu_bounds, mu_bounds_grid
from design.mu.frequency import StateSpace, default_grid, log_grid, relative_degree
from design.mu.structure import Structure
from design.plant_model import LinearPlant
from design.progress import Progress

W0 = 1e-6  # steady-state limit: this fraction of the slowest nonzero pole rate
CHECK_EVERY = 10
CHECK_TOL = 1e-2  # the doubled problem's scaling search stops up to ~0.2 % high
GAMMA_POINTS_PER_DECADE = 50
_IMPROPER_GROWTH = 10.0  # sigma_max(E) growing by this over decades where it should level off: unbounded


class InteractionError(ValueError):
    """A pairing or a plant the interaction analysis cannot take; names the field."""


@dataclass(frozen=True)
class Pairing:
    """``inputs[i]``: the input that loop i (output i) is paired with."""

    inputs: tuple[int, ...]

    def __post_init__(self):
        object.__setattr__(self, "inputs", tuple(int(k) for k in self.inputs))
        if sorted(self.inputs) != list(range(len(self.inputs))):
            raise InteractionError(f"pairing: must be a permutation of 0..{len(self.inputs) - 1}, got {list(self.inputs)}")

    @classmethod
    def from_plant(cls, plant: LinearPlant) -> "Pairing":
        """One loop per subsystem with one input and one output, else the identity (square)."""
        p, m = plant.C.shape[0], plant.B.shape[1]
        if p != m:
            raise InteractionError(f"$.B: the plant must be square for loop pairing, got {p} outputs and {m} inputs")
        if len(plant.subsystems) == p and all(len(s.inputs) == len(s.outputs) == 1 for s in plant.subsystems):
            inputs = [0] * p
            for s in plant.subsystems:
                inputs[s.outputs[0]] = s.inputs[0]
            return cls(tuple(inputs))
        return cls(tuple(range(p)))


def paired_system(plant: LinearPlant, pairing: Pairing | None = None) -> StateSpace:
    """The real plant (``A_nominal``) with inputs reordered by the pairing."""
    pairing = pairing or Pairing.from_plant(plant)
    p, m = plant.C.shape[0], plant.B.shape[1]
    if p != m or len(pairing.inputs) != p:
        raise InteractionError(f"pairing: expected {p} loops for a {p} x {m} plant, got {len(pairing.inputs)}")
    cols = list(pairing.inputs)
    return StateSpace(plant.A_nominal, plant.B[:, cols], plant.C, plant.D[:, cols], plant.Ts)


# --- pointwise measures ----------------------------------------------------------------------


def relative_error(G: np.ndarray, Gt: np.ndarray) -> np.ndarray:
    """``E = (G - Gt) Gt^-1`` for stacks ``(K, p, p)`` of responses (Gt diagonal or not)."""
    return np.swapaxes(np.linalg.solve(np.swapaxes(Gt, 1, 2), np.swapaxes(G - Gt, 1, 2)), 1, 2)


@dataclass(frozen=True)
class ErrorNorm:
    """``gamma = sup_w sigma_max(E(jw))`` (``E`` dimensionless), with the grid it was found on.

    ``grid_peak`` is the largest value found (grid, refinement, steady state); ``value`` equals
    it, or is None when ``E`` is unbounded: ``improper`` (it grows without bound as
    ``w -> infinity``, continuous time) or ``pole_at_steady_state`` (it grows as ``w -> 0``: an
    integrating output seen through an off-diagonal element; mu(E) stays finite, being
    invariant under diagonal scaling, but the norm does not). ``peak_at_grid_end``: the peak is
    the grid's first or last point, so the supremum may lie outside the grid.
    """

    value: float | None
    grid_peak: float
    w_peak: float
    w_min: float
    w_max: float
    points: int
    time: str
    improper: bool
    pole_at_steady_state: bool
    peak_at_grid_end: bool

    def report(self) -> dict:
        return {"value": self.value, "definition": "sup_w sigma_max(E(jw)), E = (G - Gtilde) Gtilde^-1",
                "grid_peak_refined": self.grid_peak, "w_at_peak": self.w_peak,
                "grid": {"w_min": self.w_min, "w_max": self.w_max, "points": self.points, "spacing": "log",
                         "points_per_decade": GAMMA_POINTS_PER_DECADE, "time": self.time,
                         "steady_state": "also evaluated at w = 0 (or its stand-in for poles at the origin)",
                         "peak": "refined by a bounded scalar search between the grid neighbours of the grid peak"},
                "E_improper": self.improper, "E_pole_at_steady_state": self.pole_at_steady_state,
                "peak_at_grid_end": self.peak_at_grid_end}


def relative_error_at(G: StateSpace, elements, blocks: LoopBlocks, w: np.ndarray) -> np.ndarray:
    """``E(jw)`` (or ``E(e^jwTs)``) on ``w`` for ``Gtilde`` from ``elements`` (same time base as ``G``)."""
    return relative_error(G.response(w), blocks.response(elements, w))


def relative_error_norm(G: StateSpace, elements, blocks: LoopBlocks, w_min: float, w_max: float,
                        improper: bool = False) -> ErrorNorm:
    """The thesis's ``gamma`` (module docstring) on ``[w_min, w_max]`` rad/s, and at steady
    state (:func:`steady_state_frequency`: ``w = 0``, or its stand-in when ``G(0)`` is infinite)."""
    points = max(2, int(math.ceil(GAMMA_POINTS_PER_DECADE * math.log10(w_max / w_min))) + 1)
    w = log_grid(w_min, w_max, points)

    def sigma(x: float) -> float:
        return float(np.linalg.norm(relative_error_at(G, elements, blocks, np.array([10.0**x]))[0], 2))

    values = np.array([np.linalg.norm(Ek, 2) for Ek in relative_error_at(G, elements, blocks, w)])
    k = int(np.argmax(values))
    lo, hi = math.log10(w[max(k - 1, 0)]), math.log10(w[min(k + 1, len(w) - 1)])
    refined = minimize_scalar(lambda x: -sigma(x), bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
    peak, w_peak = float(values[k]), float(w[k])
    if -refined.fun > peak:
        peak, w_peak = float(-refined.fun), float(10.0**refined.x)
    w0 = steady_state_frequency(G)
    at_dc = sigma(math.log10(w0)) if w0 > 0 else float(
        np.linalg.norm(relative_error_at(G, elements, blocks, np.array([0.0]))[0], 2))
    # G(0) infinite: E has a pole there when it grows over the two decades above the stand-in.
    dc_pole = w0 > 0 and at_dc > _IMPROPER_GROWTH * sigma(math.log10(100.0 * w0))
    at_end = k in (0, len(w) - 1)
    if at_dc >= peak:  # the supremum of a low-pass interaction is its steady state
        peak, w_peak, at_end = at_dc, w0, False
    time = "continuous" if G.Ts is None else f"discrete, Ts = {G.Ts:g} s"
    return ErrorNorm(None if improper or dc_pole else peak, peak, w_peak, float(w[0]), float(w[-1]), len(w), time,
                     improper, dc_pole, at_end)


def rga(G: np.ndarray) -> np.ndarray:
    """Relative gain array ``G o (G^-1)'`` of a stack ``(K, p, p)``, after equilibration.

    Row and column scalings leave the RGA unchanged; equilibrating first keeps the inverse
    accurate when one row is huge (an integrating output near w = 0).
    """
    out = np.empty_like(G)
    for k, Gk in enumerate(G):
        S = _equilibrate(Gk)
        out[k] = S * np.linalg.inv(S).T
    return out


def _equilibrate(M: np.ndarray) -> np.ndarray:
    M = np.array(M, dtype=complex)
    for _ in range(5):
        r = np.max(np.abs(M), axis=1)
        M = M / np.where(r > 0, r, 1.0)[:, None]
        c = np.max(np.abs(M), axis=0)
        M = M / np.where(c > 0, c, 1.0)[None, :]
    return M


def c_h_from_bounds(augmented: MuBounds) -> float:
    """``c_H = 1 / mu([[0, E], [I, 0]])^2`` (module docstring), from its upper bound."""
    return np.inf if augmented.upper == 0 else 1.0 / augmented.upper**2


def augmented(E: np.ndarray) -> np.ndarray:
    """``[[0, E], [I, 0]]``."""
    p = E.shape[0]
    return np.block([[np.zeros((p, p)), E], [np.eye(p), np.zeros((p, p))]])


def steady_state_frequency(sys: StateSpace) -> float:
    """The frequency standing in for w = 0 (module docstring); 0 when G(0) is finite."""
    ev = np.linalg.eigvals(sys.A) if sys.n else np.zeros(0)
    if sys.Ts is None:
        near = np.abs(ev)
    else:
        near = np.abs(ev - 1.0)
    scale = max(1.0, float(np.max(np.abs(ev)))) if ev.size else 1.0
    if not np.any(near <= 1e-9 * scale):
        return 0.0
    rates = np.abs(ev) if sys.Ts is None else np.abs(np.log(ev[np.abs(ev) > 0]) / sys.Ts)
    rates = rates[rates > 1e-9 * scale]
    return W0 * (float(rates.min()) if rates.size else 1.0)


# --- the analysis ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Dic:
    """Integral controllability with integrity: ``mu(E(0)) < 1`` (upper bound decides)."""

    mu_upper: float
    mu_lower: float
    w: float  # the frequency used for w = 0 (0 when G(0) is finite)

    @property
    def passed(self) -> bool:
        return self.mu_upper < 1.0

    def report(self) -> dict:
        return {"mu_E0_upper": self.mu_upper, "mu_E0_lower": self.mu_lower, "w_used": self.w, "passed": self.passed}


@dataclass(frozen=True, eq=False)
class Interaction:
    """All measures on the grid ``w`` (rad/s). Arrays are indexed by frequency first.

    ``bound`` is ``c_H`` (on ``sigma_max(Htilde)``); ``bound_difference`` the largest relative
    difference to the doubled definition at the checked frequencies. When ``E`` is improper (continuous time) ``control_bound`` is
    ``c_R = 1 / mu(G - Gtilde)`` on ``sigma_max(Rtilde)``, which also covers the frequencies
    above the grid; otherwise it is None.
    """

    w: np.ndarray
    G: np.ndarray
    Gt: np.ndarray
    E: np.ndarray
    mu_upper: np.ndarray
    mu_lower: np.ndarray
    bound: np.ndarray
    bound_difference: float
    improper: bool
    control_bound: np.ndarray | None
    rga: np.ndarray
    rga0: np.ndarray
    dic: Dic
    approximation: DiagonalApproximation
    structure: Structure
    Ts: float | None
    gamma: ErrorNorm

    def report(self) -> dict:
        lam0 = self.rga0
        return {
            "E_improper": self.improper,
            "control_bound_min": None if self.control_bound is None else float(self.control_bound.min()),
            "grid": {"w_min": float(self.w[0]), "w_max": float(self.w[-1]), "points": int(len(self.w)),
                     "spacing": "log", "time": "continuous" if self.Ts is None else f"discrete, Ts = {self.Ts:g} s"},
            "mu_E": {"max_upper": float(self.mu_upper.max()), "max_gap": float(np.max(_gap(self.mu_upper, self.mu_lower)))},
            "bound_min": float(self.bound.min()),
            "bound_w_at_min": float(self.w[int(np.argmin(self.bound))]),
            "c_H_doubled_definition_max_relative_difference": self.bound_difference,
            "c_H_doubled_definition_checked_every": CHECK_EVERY,
            "rga_steady_state": np.real_if_close(lam0).real.tolist(),
            "rga_steady_state_diagonal": np.real(np.diag(lam0)).tolist(),
            "dic": self.dic.report(),
            # gamma_max: the grid peak under the key the per-loop fit error used to have (always a number).
            "approximation": {**self.approximation.report(), "gamma": self.gamma.value,
                              "gamma_max": self.gamma.grid_peak, "gamma_details": self.gamma.report()},
        }


def _gap(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    return np.where(upper > 0, (upper - lower) / np.where(upper > 0, upper, 1.0), 0.0)


def analyze(
    G: StateSpace,
    w: np.ndarray | None = None,
    approximation: DiagonalApproximation | None = None,
    structure: Structure | None = None,
) -> Interaction:
    """The interaction measures of the paired plant ``G`` (continuous or discrete).

    ``approximation``: Gtilde (default: :func:`diagonal_approximation`, continuous ``G``); its
    blocks set the structure. ``structure``: that of ``Htilde`` in block order (default: one
    scalar per SISO loop, one full block per multi-loop block).
    """
    approximation = approximation or diagonal_approximation(G)
    blocks = approximation.loop_blocks
    structure = structure or blocks.structure()
    w = default_grid(G.A, G.Ts) if w is None else np.asarray(w, float)
    if np.any(w <= 0):
        raise InteractionError("grid: frequencies must be > 0 (w = 0 is handled by the DIC test)")
    elements = approximation.elements
    Gr = G.response(w)
    Gt = blocks.response(elements, w)
    improper = G.Ts is None and is_improper(G, elements, blocks)
    E = relative_error(Gr, Gt)
    Ec = blocks.contiguous(E)
    upper, lower = _mu_arrays(Ec, structure)
    check = _inverse(upper)
    bound = check
    doubled = c_h_doubled(Ec[::CHECK_EVERY], structure)
    difference = float(np.max(np.abs(doubled - bound[::CHECK_EVERY]) / bound[::CHECK_EVERY]))
    if difference > CHECK_TOL:
        raise ArithmeticError(f"c_H from the doubled mu problem differs from 1/mu(E) by {difference:.3g} (relative)")
    control = _inverse(_mu_arrays(blocks.contiguous(Gr - Gt), structure)[0]) if improper else None
    w0 = steady_state_frequency(G)
    dic = steady_state_dic(G, elements, structure, w0, blocks)
    G0 = G.response(np.array([w0]))
    gamma = relative_error_norm(G, elements, blocks, float(w[0]), float(w[-1]), improper)
    return Interaction(
        w=w, G=Gr, Gt=Gt, E=E, mu_upper=upper, mu_lower=lower, bound=bound, bound_difference=difference, improper=improper,
        control_bound=control,
        rga=rga(Gr), rga0=rga(G0)[0], dic=dic, approximation=approximation, structure=structure, Ts=G.Ts,
        gamma=gamma,
    )


def _mu_arrays(Ms: np.ndarray, structure: Structure, *,
               progress: Progress | None = None) -> tuple[np.ndarray, np.ndarray]:
    bounds = mu_bounds_grid(Ms, structure, progress=progress)
    return np.array([b.upper for b in bounds]), np.array([b.lower for b in bounds])


def _inverse(mu: np.ndarray) -> np.ndarray:
    return np.where(mu > 0, 1.0 / np.where(mu > 0, mu, 1.0), np.inf)


def steady_state_dic(G: StateSpace, elements, structure: Structure, w0: float,
                     blocks: LoopBlocks | None = None) -> Dic:
    """``mu(E(0))`` at ``w0`` (0: exactly at steady state); ``structure`` in block order."""
    blocks = blocks or LoopBlocks.singletons(G.D.shape[0])
    wv = np.array([w0])
    Gr = G.response(wv)
    Gt = blocks.response(elements, wv)
    if any(abs(np.linalg.det(Gt[0][np.ix_(g, g)])) == 0 for g in blocks.groups):
        raise InteractionError("a paired element has zero steady-state gain: no integral action is possible (DIC fails)")
    E0 = blocks.contiguous(relative_error(Gr, Gt)[0])
    b = mu_bounds(E0, structure)
    return Dic(b.upper, b.lower, w0)


def is_improper(G: StateSpace, elements, blocks: LoopBlocks | None = None) -> bool:
    """True when ``E = (G - Gtilde) Gtilde^-1`` grows without bound as ``w -> infinity`` (continuous).

    SISO loops: some ``G_ij / gtilde_jj`` has a negative relative degree. Blocks: ``sigma_max(E)``
    grows by more than ``_IMPROPER_GROWTH`` from 1e2 to 1e6 times the fastest pole rate.
    """
    blocks = blocks or LoopBlocks.singletons(G.D.shape[0])
    if not blocks.is_diagonal:
        fast = max(1.0, float(np.max(np.abs(np.linalg.eigvals(G.A))))) if G.n else 1.0
        E = relative_error_at(G, elements, blocks, np.array([1e2 * fast, 1e6 * fast]))
        low, high = (float(np.linalg.norm(Ek, 2)) for Ek in E)
        return high > _IMPROPER_GROWTH * max(low, 1e-300)
    p = G.D.shape[0]
    degrees = [relative_degree(e) for e in elements]
    for i in range(p):
        for j in range(p):
            if i != j and relative_degree(G.sub([i], [j])) < degrees[j]:
                return True
    return False


def rhp_zero_crossing_bound(G: np.ndarray, first: tuple[int, ...], structure: Structure | None = None) -> np.ndarray:
    """``1 / mu(G12 G22^-1 G21 G11^-1)`` per frequency for the split ``first`` | the rest.

    Closing the loops in ``first`` does not move the other block's zeros across the
    imaginary axis if ``sigma_max(Htilde_1) < `` this bound at every frequency (the thesis's loop-failure condition).
    ``structure``: that of ``Htilde_1`` (default: its loops as independent scalars).
    """
    p = G.shape[1]
    a = list(first)
    b = [k for k in range(p) if k not in a]
    if not a or not b:
        raise InteractionError("split: both blocks need at least one loop")
    structure = structure or Structure.diagonal(len(a))
    out = np.empty(G.shape[0])
    prev = None
    for k, Gk in enumerate(G):
        G11, G12, G21, G22 = Gk[np.ix_(a, a)], Gk[np.ix_(a, b)], Gk[np.ix_(b, a)], Gk[np.ix_(b, b)]
        M = G12 @ np.linalg.solve(G22, G21) @ np.linalg.inv(G11)
        prev = mu_bounds(M, structure, start=prev)
        out[k] = np.inf if prev.upper == 0 else 1.0 / prev.upper
    return out


def c_h_doubled(E: np.ndarray, structure: Structure) -> np.ndarray:
    """``c_H`` per frequency by its definition: ``1 / mu([[0, E], [I, 0]])^2`` (doubled structure)."""
    aug = mu_bounds_grid(np.array([augmented(Ek) for Ek in E]), structure.doubled())
    return np.array([c_h_from_bounds(b) for b in aug])


def loop_failure_bound(E: np.ndarray, failed: int, *, blocks: LoopBlocks | None = None,
                       progress: Progress | None = None) -> tuple[np.ndarray, Structure]:
    """``c_H`` of the remaining loops when block ``failed`` (a loop, by default) is opened, and
    their structure (in block order).

    With a (block) diagonal Gtilde the remaining loops' relative error is E without the failed
    block's rows and columns (``Gtilde^-1`` is block diagonal). ``progress(done, total)``:
    frequencies done of ``E.shape[0]``.
    """
    blocks = blocks or LoopBlocks.singletons(E.shape[1])
    keep, rest = blocks.without(failed)
    sub = E[:, keep][:, :, keep]
    structure = rest.structure()
    return _inverse(_mu_arrays(rest.contiguous(sub), structure, progress=progress)[0]), structure
