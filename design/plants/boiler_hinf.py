"""Structured PI designs for the boiler-header plant that reject the header load: decentralized,
and partially overlapping (the firing rate also sees the steam temperature, as in the thesis's
chapter 3), by :mod:`design.lmi.structured_hinf`.

Why a second boiler design path: the alpha objective of :mod:`design.plants.boiler_lmi` (Theorem 2.3)
leaves a permitted cross channel unused (docs/lmi.md), because its certificate treats the
coupling between subsystems as an uncertainty. Here the model keeps the coupling, the
certificate is a full Lyapunov matrix, and the objective is the load rejection, so the
overlap is used when it helps and the comparison with the decentralized design is fair.

Model: :func:`design.plants.boiler_lmi.design_model` (one integrator per loop, the recipe's units of
time, inputs and outputs, per-subsystem coordinates), its *full* coupled ``A, B, C`` (the
plant's small feedthrough ``D`` is neglected by the synthesis and included in the checks).
Controller: ``du = Ky dy + Kz z`` with ``z' = dy`` per loop, i.e. one PI per loop plus the
cross terms the structure permits (a loop that sees ``y_j`` also sees ``z_j``). Disturbance:
the header steam load in units of :data:`LOAD_UNIT_KPPH`. Errors: level, pressure and
temperature in the recipe's output units, weighted by :data:`ERROR_WEIGHTS`. Decay
:data:`A_MIN` 1/s. Start: the PI baseline (:data:`design.plants.boiler_pi.BASELINE`); the overlapping
design is then started from five gains of the decentralized run (:func:`overlap_starts`) and
keeps the best certified result.

Checks on the real controller: the continuous closed loop with the unscaled linearized plant
(feedthrough included) decays at least 95 % as fast as ``A_MIN`` (the synthesis neglects the
feedthrough); after discretization the spectral
radius with the ZOH plant and the float32 check (:func:`design.plants.boiler_lmi.checked_boiler_document`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from design.plants.boiler_io import LOOPS
from design.plants.boiler_lmi import DECENTRALIZED, BoilerLmiRecipe, checked_boiler_document, design_model
from design.plants.boiler_pi import BASELINE
from design.closed_loop import closed_loop_matrix
from design.linearize import LinearModel, linearize
from design.lmi.common import SynthesisCheckError, SynthesisError
from design.lmi.structured_hinf import StructuredHinfResult, structured_hinf
from design.progress import Progress, stages
from simplant.boiler_header import BoilerHeader

KPPH_PER_KG_S = 3600 / 453.59237  # kpph (1000 lb/h) per kg/s
LOAD_UNIT_KPPH = 30.0  # the main job's load step
ERROR_WEIGHTS = (0.3, 1.0, 1.0)  # level, pressure, temperature, in the recipe's output units
A_MIN = 0.002  # 1/s; the PI baseline's slowest closed-loop mode is at -0.0028 1/s
GAIN_BOUND = 50.0  # |K_ij| in design units: 50 x the baseline's typical moves per error
MAX_ITERATIONS = 300  # per run
_OVERLAP_START_FRACTIONS = (0.0, 0.25, 0.5, 0.75)  # of the decentralized run's iterates
OVERLAP_START_COUNT = len(_OVERLAP_START_FRACTIONS) + 1  # and its best gain


@dataclass(frozen=True, eq=False)
class BoilerHinfDesign:
    """``result``: the synthesis in design units (``K`` maps ``(dy, z) / m_scale`` to
    ``du / u_scale``); ``controller``: continuous ``z' = dy``, ``du = Kz z + Ky dy`` as
    ``Ak, Bk, Ck, Dk`` (states ``z`` per loop); ``checks``: on the real controller."""

    structure: tuple[tuple[int, ...], ...]
    result: StructuredHinfResult
    controller: dict
    loop_blocks: tuple[tuple[int, int], ...]
    checks: dict
    decentralized: StructuredHinfResult | None = None  # stage 1 of an overlapping design
    starts: tuple[StructuredHinfResult, ...] = ()  # stage 2, one run per start (overlap_starts)

    @property
    def baseline_hinf(self) -> float:
        """``||T_zw||_inf`` of the PI baseline, where the first stage started."""
        return (self.decentralized or self.result).start_hinf


def baseline_gain(recipe: BoilerLmiRecipe) -> np.ndarray:
    """The PI baseline as ``K`` on the design model: ``du = -Kp dy - (Kp / Ti) z``."""
    kp = np.array([BASELINE[name].Kp for name in LOOPS])
    ki = kp / np.array([BASELINE[name].Ti for name in LOOPS])
    real = np.hstack([np.diag(-kp), np.diag(-ki)])
    m_scale = np.concatenate([recipe.y_scale, np.asarray(recipe.y_scale) * recipe.T0])
    return real * m_scale[None, :] / np.asarray(recipe.u_scale)[:, None]


def load_channel(lin: LinearModel, recipe: BoilerLmiRecipe, model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Bw, Cz, Dzw)`` on the design model: the load in LOAD_UNIT_KPPH, the weighted errors."""
    w = LOAD_UNIT_KPPH / KPPH_PER_KG_S
    Ea = np.vstack([lin.E, lin.F]) * w * recipe.T0  # z' = dy also sees the load through F
    Bw = np.linalg.solve(model.T, Ea)
    weights = np.asarray(ERROR_WEIGHTS)[:, None]
    p = lin.C.shape[0]
    Cz = weights * model.C[:p]
    Dzw = weights * lin.F * w / np.asarray(recipe.y_scale)[:, None]
    return Bw, Cz, Dzw


def synthesize(structure=DECENTRALIZED, lin: LinearModel | None = None,
               on_iteration: Callable[[int, float], None] | None = None,
               recipe: BoilerLmiRecipe = BoilerLmiRecipe(), max_iterations: int | None = None,
               overlap_starts_from: Sequence[np.ndarray] | None = None,
               progress: Progress | None = None) -> BoilerHinfDesign:
    """The decentralized design, and with an overlapping ``structure`` the overlapping one:
    started from ``overlap_starts_from`` (gains in design units, e.g. the winning start stored
    in a shipped file's metadata) or, without them, from five gains of the decentralized run
    (:func:`overlap_starts`); in both cases also from the decentralized best. The best certified
    result is kept, and it is never worse than the decentralized one (a decentralized gain
    meets any overlapping mask). ``max_iterations`` per run (default MAX_ITERATIONS).
    ``on_iteration(iteration, bound)`` per iteration of every run; ``progress(done, total)``
    over all runs, ``max_iterations`` units each (a run that stops early fills its share).
    Raises SynthesisError / SynthesisCheckError as the method does."""
    lin = lin or linearize(BoilerHeader())
    model = design_model(lin, recipe)
    Bw, Cz, Dzw = load_channel(lin, recipe, model)
    iterations = MAX_ITERATIONS if max_iterations is None else max_iterations
    common = dict(a_min=A_MIN * recipe.T0, gain_bound=GAIN_BOUND, max_iterations=iterations,
                  on_iteration=on_iteration)
    structure = tuple(tuple(int(v) for v in row) for row in structure)
    runs = stages(progress, [iterations] * _run_count(structure, overlap_starts_from))
    decentralized = np.hstack([np.asarray(DECENTRALIZED, bool)] * 2)
    result = structured_hinf(model.A, model.B, model.C, Bw, Cz, Dzw, mask=decentralized,
                             K0=baseline_gain(recipe), progress=runs[0], **common)
    first, starts = None, ()
    if structure != DECENTRALIZED:
        mask = np.hstack([np.asarray(structure, bool)] * 2)  # a loop that sees y_j also sees z_j
        first = result
        gains = overlap_starts(first) if overlap_starts_from is None else [*overlap_starts_from, first.K]
        starts = tuple(structured_hinf(model.A, model.B, model.C, Bw, Cz, Dzw, mask=mask, K0=K0, progress=run,
                                       **common)
                       for K0, run in zip(gains, runs[1:], strict=True))
        result = min((first, *starts), key=lambda r: r.gamma)
    controller = real_controller(result.K, recipe)
    return BoilerHinfDesign(structure, result, controller, loop_blocks(controller),
                            real_checks(controller, lin), first, starts)


def _run_count(structure: tuple[tuple[int, ...], ...], overlap_starts_from: Sequence[np.ndarray] | None) -> int:
    """How many structured_hinf runs :func:`synthesize` makes: the decentralized one, and for
    an overlapping structure one per start (:func:`overlap_starts`, or the given ones and the
    decentralized best)."""
    if structure == DECENTRALIZED:
        return 1
    return 1 + (OVERLAP_START_COUNT if overlap_starts_from is None else len(overlap_starts_from) + 1)


def overlap_starts(decentralized: StructuredHinfResult) -> list[np.ndarray]:
    """The gains an exploring overlapping stage starts from: the decentralized run's iterates at
    0, 1/4, 1/2 and 3/4 of its length, and its best gain. The V-K iteration is local and its
    fixed points are not local optima: on the boiler, from the decentralized best gain the extra
    channels found no descent, from earlier iterates they did (docs/lmi.md). Which iterate wins
    depends on the run's length, which differs between machines (the last bits of every solve
    differ with the BLAS kernels), so the winner is stored in the file
    (:func:`boiler_hinf_document`) and a regeneration starts from it."""
    its = decentralized.iterates
    picks = [its[int(f * (len(its) - 1))] for f in _OVERLAP_START_FRACTIONS] + [decentralized.K]
    return picks


def winning_start(design: BoilerHinfDesign) -> np.ndarray | None:
    """The start gain of the overlapping run that won (None for a decentralized design, or
    when no overlapping run beat the decentralized result)."""
    for run in design.starts:
        if run is design.result:
            return run.iterates[0]
    return None


def stored_start(document: dict) -> np.ndarray:
    """The winning start gain stored in an overlapping file's metadata, checked: 3 x 6, finite,
    decentralized (it is an iterate of the decentralized stage)."""
    try:
        K0 = np.array(document["metadata"]["design"]["overlap_start_gain"], float)
    except (KeyError, TypeError, ValueError) as exc:
        raise SynthesisError(f"metadata.design.overlap_start_gain: missing or not a matrix ({exc})") from None
    mask = np.hstack([np.asarray(DECENTRALIZED, bool)] * 2)
    if K0.shape != mask.shape or not np.all(np.isfinite(K0)) or np.any(K0[~mask] != 0):
        raise SynthesisError(f"metadata.design.overlap_start_gain: expected a finite decentralized "
                             f"{mask.shape[0]} x {mask.shape[1]} gain, got shape {K0.shape}")
    return K0


def real_controller(K: np.ndarray, recipe: BoilerLmiRecipe) -> dict:
    """``K`` in design units as the continuous PI controller in real units (states ``z``)."""
    m_scale = np.concatenate([recipe.y_scale, np.asarray(recipe.y_scale) * recipe.T0])
    real = np.asarray(recipe.u_scale)[:, None] * K / m_scale[None, :]
    p = len(recipe.y_scale)
    return {"Ak": np.zeros((p, p)), "Bk": np.eye(p), "Ck": real[:, p:], "Dk": real[:, :p]}


def loop_blocks(controller: dict) -> tuple[tuple[int, int], ...]:
    """Half-open state ranges of the loops that share no state (state j is loop j's integral;
    a loop whose output uses another loop's integral is merged with it)."""
    used = controller["Ck"] != 0  # loops x states
    p = used.shape[1]
    blocks, start = [], 0
    for j in range(p):
        later = used[: j + 1, j + 1:].any() or used[j + 1:, : j + 1].any()  # anything across the cut
        if not later:
            blocks.append((start, j + 1))
            start = j + 1
    return tuple(blocks)


def real_checks(controller: dict, lin: LinearModel) -> dict:
    """The continuous closed loop with the unscaled linearized plant, feedthrough included."""
    eig = np.linalg.eigvals(closed_loop_matrix(lin.A, lin.B, lin.C, controller, lin.D))
    checks = {"real_closed_loop_max_real": float(eig.real.max())}
    if not checks["real_closed_loop_max_real"] < -A_MIN * (1 - 0.05):
        raise SynthesisCheckError(
            f"boiler structured design refused: the closed loop with the linearized plant has an eigenvalue with "
            f"real part {checks['real_closed_loop_max_real']:.4g} 1/s (decay {A_MIN} 1/s asked, feedthrough neglected "
            "by the synthesis)")
    return checks


def boiler_hinf_document(design: BoilerHinfDesign, Ts: float = 6.0, discretization: str = "tustin",
                         lin: LinearModel | None = None) -> dict:
    """The (unsealed) coefficient document; refused when the discrete closed loop with the ZOH
    plant is not stable or the float32 check fails."""
    lin = lin or linearize(BoilerHeader())
    r = design.result
    overlapping = design.structure != DECENTRALIZED
    start = winning_start(design)
    meta = {
        "structure": [list(row) for row in design.structure],
        "objective": f"||load ({LOAD_UNIT_KPPH:g} kpph) -> weighted errors {list(ERROR_WEIGHTS)}||_inf",
        "certified_bound": r.gamma, "hinf": r.hinf, "baseline_hinf": design.baseline_hinf,
        "iterations": r.iterations, "status": r.status, "solver": r.solver, "solve_time_s": r.solve_time_s,
        "decentralized_start": None if design.decentralized is None else {
            "certified_bound": design.decentralized.gamma, "hinf": design.decentralized.hinf,
            "iterations": design.decentralized.iterations, "status": design.decentralized.status},
        "overlap_starts": [{"start_hinf": s.start_hinf, "certified_bound": s.gamma, "iterations": s.iterations,
                            "status": s.status} for s in design.starts],
        "gain_design_units": r.K.tolist(),
        "overlap_start_gain": None if start is None else start.tolist(),
        "a_min_per_s": A_MIN, "gain_bound_design_units": GAIN_BOUND,
        "synthesis_checks": r.checks, "real_checks": design.checks, "loops": list(LOOPS),
        "convention": "continuous du = K(s) dy before discretization; file input e = setpoint - y",
    }
    return checked_boiler_document(design.controller, Ts, discretization,
                                   "hinf-pi-overlapping" if overlapping else "hinf-pi", meta, design.loop_blocks, lin)
