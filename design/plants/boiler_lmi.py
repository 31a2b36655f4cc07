"""Robust LMI designs for the boiler-header plant: decentralized and partial-overlapping dynamic
output feedback (thesis Theorem 2.3) with integral action, ready for Ts = 6 s.

The raw linearized plant mixes scales (a density state near 770 kg/m^3 moved at 1/155 per
kg/s, a temperature chain in companion form whose modes span 0.007-0.8 rad/s), and the LMIs
solved on it are refused by the independent checks. The design therefore runs on a model that
differs from the plant only by changes of units and coordinates, every one of which is undone
exactly afterwards:

1. **Integral action by augmentation.** One integrator per loop, ``z_i' = y_i - y0_i``, is
   added to the plant and measured by the controller itself (measurements ``(dy, z)``), so the
   synthesized controller has integral action by construction and is recovered together with
   the three integrators.
2. **Units.** Time in units of ``T0`` (s), inputs in units of ``u_scale`` and outputs in units
   of ``y_scale`` (the integrators' in ``y_scale * T0``). The defaults are the PI baseline's
   moves and errors on the 30 kpph load step, rounded: a unit scaled gain moves an actuator by
   what the baseline moves it for an error the baseline allows.
3. **Coordinates.** Per subsystem, real modal coordinates of its own block (``cdf2rdf``) with
   each mode scaled so that its input and output couplings have equal norms; a subsystem whose
   block is defective (the level subsystem's two integrators) gets the diagonal (power-of-two)
   balancing of ``[[A_ii, B_i], [C_i, 0]]`` instead. The transformation is block diagonal, so
   the decentralized structure and the block-diagonal Lyapunov matrix keep their meaning; it
   never needs undoing, because the controller's input-output map does not depend on the
   plant's state coordinates.
4. **Interconnection.** The coupling is the part of the scaled A outside the subsystem blocks
   (exact, ``alpha >= 1`` certifies the real plant); per subsystem it is factored by SVD into
   ``G_i H_i`` of its rank (rank 2 into the level subsystem: the steam flow drains the drum and
   swells the level its integrator measures; rank 1 into the temperature subsystem: the fuel;
   none into the pressure subsystem), a tighter bound set than one row per state that contains
   the real coupling all the same.

The synthesis maximizes alpha subject to one pole region per loop and two engineering bounds
(without them alpha grows with the gains: docs/lmi.md): the controller's instantaneous gain
``|Dk| <= 1`` on the measured outputs in scaled units (at most ``u_scale`` per ``y_scale``) and
the change-of-variables matrices bounded by ``size_bound`` (kappa). Loop regions (real units):
decay just inside each subsystem's slowest open-loop mode that its own input can hardly move,
a disc that contains its fastest open-loop mode, damping 0.5 (see :data:`LOOP_REGIONS`).

Independent checks on the *real* controller (:func:`real_checks`): the continuous closed loop
with the unscaled linearized plant (feedthrough included), the Theorem 2.3 LMI rebuilt in numpy
from the unscaled controller mapped back into the design units and the solver's certificate,
and (:func:`discrete_closed_loop_radius`) the spectral radius of the emitted discrete
controller with the ZOH plant. Any failure raises :class:`~design.lmi.common.SynthesisCheckError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg
from scipy.signal import cont2discrete

from design.plants.boiler_io import LOOPS, boiler_fields
from design.closed_loop import closed_loop_matrix, from_error_form, schur_refusal, schur_stable
from design.integral import augmented
from design.linearize import LinearModel, linearize
from design.lmi.common import NominalPlant, Partition, SynthesisCheckError, SynthesisResult
from design.lmi.dof import certificate_residual, controller_pattern, dynamic_output_feedback
from design.lmi.regions import PoleRegion
from design.lti_emit import lti_document, with_design_plant
from design.plant_model import BOILER_SUBSYSTEMS
from simplant.boiler_header import BoilerHeader

DECENTRALIZED = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
# Partial overlap as in the thesis's chapter 3: the firing rate also sees the steam temperature.
PARTIAL_OVERLAP = ((1, 0, 0), (0, 1, 1), (0, 0, 1))

# Per loop (level, pressure, temperature), real units (1/s, rad/s). Decay: the level subsystem
# has only integrators; the pressure and temperature subsystems have slow modes (-0.0113 and
# -0.0073 1/s) that their own inputs barely move (near pole-zero cancellations), so the decay
# stops just inside them. Disc: containing each subsystem's fastest open-loop mode (pressure
# -0.16, temperature -0.772 1/s), level well below its swell zero (1.8 rad/s) and Nyquist.
LOOP_REGIONS = (
    PoleRegion(a_min=0.005, zeta=0.5, w_nmax=0.05),
    PoleRegion(a_min=0.011, zeta=0.5, w_nmax=0.3),
    PoleRegion(a_min=0.007, zeta=0.5, w_nmax=0.9),
)


@dataclass(frozen=True)
class BoilerLmiRecipe:
    """Everything the boiler design depends on (module docstring).

    ``T0`` s; ``u_scale`` (kg/s, 1, kg/s); ``y_scale`` (m, MPa, degC); ``regions`` one per loop
    in real units; ``structure`` 3 x 3 (rows inputs, columns measurements); ``size_bound`` and
    ``feedthrough_bound`` in design units (None: no bound); ``eps`` the LMIs' strictness margin.
    """

    T0: float = 20.0
    u_scale: tuple[float, float, float] = (5.0, 0.03, 0.05)
    y_scale: tuple[float, float, float] = (0.05, 0.002, 3.0)
    regions: tuple[PoleRegion, ...] = LOOP_REGIONS
    structure: tuple[tuple[int, ...], ...] = DECENTRALIZED
    size_bound: float | None = 30.0
    feedthrough_bound: float | None = 1.0
    eps: float = 1e-5

    def as_dict(self) -> dict:
        return {
            "T0_s": self.T0, "u_scale": list(self.u_scale), "y_scale": list(self.y_scale),
            "regions": [r.as_dict() for r in self.regions], "structure": [list(r) for r in self.structure],
            "size_bound": self.size_bound, "feedthrough_bound": self.feedthrough_bound, "eps": self.eps,
        }


@dataclass(frozen=True, eq=False)
class DesignModel:
    """The integrator-augmented plant in design units and coordinates.

    Real augmented state ``xa = (dx, z)``, ``xa = T xs``; design time ``tau = t / T0``; design
    input ``us = du / u_scale``; design measurement ``ms = (dy, z) / m_scale``. ``A, B, C, D``
    are the full (coupled) matrices, ``A_design, B_design, C_design`` the subsystems' blocks
    the synthesis sees, ``G, H`` the factored interconnection.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    A_design: np.ndarray
    B_design: np.ndarray
    C_design: np.ndarray
    G: np.ndarray
    H: tuple[np.ndarray, ...]
    partition: Partition
    T: np.ndarray
    T0: float
    u_scale: np.ndarray
    m_scale: np.ndarray


@dataclass(frozen=True, eq=False)
class BoilerLmiDesign:
    """A checked boiler design: the synthesis in design units and the real controller.

    ``controller``: continuous, ``x' = Ak x + Bk dy``, ``du = Ck x + Dk dy`` (``dy = y - y0``,
    ``du = u - u0``), states ordered loop by loop (each loop's integrator first);
    ``loop_blocks``: the half-open state ranges of the loops that share no state (coupled
    loops are merged); ``checks``: :func:`real_checks`.
    """

    recipe: BoilerLmiRecipe
    model: DesignModel
    result: SynthesisResult
    controller: dict
    state_order: tuple[int, ...]
    loop_blocks: tuple[tuple[int, int], ...]
    checks: dict = field(default_factory=dict)


# --- the design model -------------------------------------------------------------------------


def boiler_partition(n: int, p: int) -> Partition:
    """The three pairings of :data:`design.plant_model.BOILER_SUBSYSTEMS`, each with its
    integrator (state ``n + i``) and measurements ``(y_i, z_i)``."""
    return Partition(
        tuple(tuple(sorted(s.states)) + (n + i,) for i, s in enumerate(BOILER_SUBSYSTEMS)),
        tuple(tuple(s.inputs) for s in BOILER_SUBSYSTEMS),
        tuple((i, p + i) for i in range(p)),
    )


def design_model(lin: LinearModel, recipe: BoilerLmiRecipe) -> DesignModel:
    """Steps 1-4 of the module docstring."""
    A, B, C, D = augmented(lin.A, lin.B, lin.C, lin.D)
    n, p = lin.A.shape[0], lin.C.shape[0]
    part = boiler_partition(n, p)
    T0 = float(recipe.T0)
    u_scale = np.asarray(recipe.u_scale, float)
    m_scale = np.concatenate([recipe.y_scale, np.asarray(recipe.y_scale, float) * T0])
    A1, B1 = T0 * A, T0 * B * u_scale[None, :]
    C1, D1 = C / m_scale[:, None], D * u_scale[None, :] / m_scale[:, None]
    N = A.shape[0]
    T = np.zeros((N, N))
    for st, ins, outs in zip(part.states, part.inputs, part.outputs):
        s, i, o = list(st), list(ins), list(outs)
        T[np.ix_(s, s)] = _subsystem_coordinates(A1[np.ix_(s, s)], B1[np.ix_(s, i)], C1[np.ix_(o, s)])
    As = np.linalg.solve(T, A1 @ T)
    Bs = np.linalg.solve(T, B1)
    Cs = C1 @ T
    own_a, own_b, own_c = _block_masks(part, N, B.shape[1], C.shape[0])
    A_design = np.where(own_a, As, 0.0)
    G, H = _factored_coupling(As - A_design, part)
    return DesignModel(
        A=As, B=Bs, C=Cs, D=D1, A_design=A_design, B_design=np.where(own_b, Bs, 0.0),
        C_design=np.where(own_c, Cs, 0.0), G=G, H=H, partition=part, T=T, T0=T0,
        u_scale=u_scale, m_scale=m_scale,
    )


def _block_masks(part: Partition, n: int, m: int, q: int):
    a, b, c = np.zeros((n, n), bool), np.zeros((n, m), bool), np.zeros((q, n), bool)
    for st, ins, outs in zip(part.states, part.inputs, part.outputs):
        a[np.ix_(st, st)] = True
        b[np.ix_(st, ins)] = True
        c[np.ix_(outs, st)] = True
    return a, b, c


def _subsystem_coordinates(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Real modal coordinates with |input coupling| = |output coupling| per mode; the diagonal
    balancing of the system matrix when the block is (nearly) defective."""
    w, V = np.linalg.eig(a)
    if np.linalg.cond(V) > 1e8:
        k = a.shape[0]
        square = np.zeros((k + b.shape[1] + c.shape[0],) * 2)
        square[:k, :k], square[:k, k:k + b.shape[1]], square[k + b.shape[1]:, :k] = a, b, c
        _, (scale, _) = scipy.linalg.matrix_balance(square, permute=False, separate=True)
        return np.diag(scale[:k])
    wr, Vr = scipy.linalg.cdf2rdf(w, V)
    bi, ci = np.linalg.solve(Vr, b), c @ Vr
    scale = np.ones(len(w))
    j = 0
    while j < len(w):
        mode = [j, j + 1] if j + 1 < len(w) and wr[j, j + 1] != 0 else [j]
        nb, nc = np.linalg.norm(bi[mode]), np.linalg.norm(ci[:, mode])
        if nb > 0 and nc > 0:
            scale[mode] = np.sqrt(nb / nc)
        j += len(mode)
    return Vr * scale[None, :]


def _factored_coupling(coupling: np.ndarray, part: Partition) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """``G = [G_1, G_2, ...]`` and ``H_i`` with ``G_i H_i`` = subsystem i's coupling rows, of its
    rank (singular values split evenly); ``H_i = 0`` where nothing couples in."""
    n = coupling.shape[0]
    columns, bounds = [], []
    top = max(float(np.abs(coupling).max()), 1e-300)
    for st in part.states:
        rows = np.zeros((n, n))
        rows[list(st)] = coupling[list(st)]
        U, S, Vt = np.linalg.svd(rows)
        rank = int(np.sum(S > 1e-10 * top))
        if rank == 0:
            bounds.append(np.zeros((1, n)))
            continue
        columns.append(U[:, :rank] * np.sqrt(S[:rank]))
        bounds.append(np.sqrt(S[:rank])[:, None] * Vt[:rank])
    G = np.hstack(columns) if columns else np.zeros((n, 1))
    active = [h for h in bounds if np.any(h)]
    if active and np.abs(G @ np.vstack(active) - coupling).max() > 1e-9 * top:
        raise SynthesisCheckError("boiler design: the factored interconnection does not reproduce the coupling")
    return G, tuple(bounds)


# --- synthesis --------------------------------------------------------------------------------


def synthesize_boiler(recipe: BoilerLmiRecipe = BoilerLmiRecipe(), lin: LinearModel | None = None,
                      solver: str = "CLARABEL", fallback_solver: str | None = "SCS") -> BoilerLmiDesign:
    """Run the recipe on the boiler (default: linearized at its operating point) and check it.

    Returns a :class:`BoilerLmiDesign` whose ``result.status`` is "optimal"; an unsolved LMI
    returns the design with that status and no controller (``controller == {}``); a result
    the independent checks refuse raises SynthesisCheckError.
    """
    lin = lin or linearize(BoilerHeader())
    model = design_model(lin, recipe)
    p = lin.C.shape[0]
    structure = np.asarray(recipe.structure, bool)
    mask = np.hstack([structure, structure])  # a loop that sees y_j also sees z_j
    bound = None if recipe.feedthrough_bound is None else np.hstack(
        [np.full((3, p), recipe.feedthrough_bound), np.full((3, p), np.inf)])
    regions = tuple(_design_units(r, model.T0) for r in recipe.regions)
    result = dynamic_output_feedback(
        model.A_design, model.B_design, model.C_design, model.G, model.H, model.partition, regions,
        nominal=NominalPlant(model.A, model.B, model.C, model.D), solver=solver, fallback_solver=fallback_solver,
        measurement_mask=mask, size_bound=recipe.size_bound, feedthrough_bound=bound, eps=recipe.eps,
    )
    if result.status != "optimal":
        return BoilerLmiDesign(recipe, model, result, {}, (), ())
    result = prune_unused_channels(result, model.partition, mask)
    controller, order, blocks = real_controller(result.controller, model)
    design = BoilerLmiDesign(recipe, model, result, controller, order, blocks)
    return BoilerLmiDesign(recipe, model, result, controller, order, blocks, real_checks(design, lin))


PRUNE_RTOL = 1e-9  # a permitted channel this much below the controller's largest entry is unused


def prune_unused_channels(result: SynthesisResult, partition: Partition, mask: np.ndarray) -> SynthesisResult:
    """Drop the permitted cross channels (input i from another loop's measurements) that the
    synthesized controller does not use: every entry carrying one is below ``PRUNE_RTOL`` of
    the controller's largest entry. A numerically zero channel would still make the runtime
    treat the loop as depending on that sensor (its faults would hold the loop), so it is
    removed, and the pruned channels are listed in ``checks.pruned_channels``."""
    ctrl = result.controller
    top = max(float(np.abs(v).max()) for v in ctrl.values() if v.size)
    n, m = ctrl["Ak"].shape[0], ctrl["Dk"].shape[0]
    p = ctrl["Dk"].shape[1]
    reduced = np.array(mask, bool)
    pruned = []
    for i, j in zip(*np.nonzero(mask)):
        single = reduced.copy()
        single[i, j] = False
        kept = controller_pattern(_subsystem_rows(single, partition), partition, n, p, m)
        if np.all([np.abs(ctrl[k][~pat]).max(initial=0.0) <= PRUNE_RTOL * top for k, pat in kept.items()]):
            reduced = _subsystem_rows(single, partition)
            pruned.append((int(i), int(j)))
    if not pruned:
        return result
    pattern = controller_pattern(reduced, partition, n, p, m)
    controller = {k: np.where(pattern[k], v, 0.0) for k, v in ctrl.items()}
    return replace(result, controller=controller, checks={**result.checks, "pruned_channels": pruned})


def _subsystem_rows(mask: np.ndarray, partition: Partition) -> np.ndarray:
    """A mask whose inputs of one subsystem share their measurements (the dof requirement):
    a measurement stays for the subsystem while any of its inputs keeps it."""
    out = np.array(mask, bool)
    for ins in partition.inputs:
        if len(ins):
            out[list(ins)] = out[list(ins)].all(axis=0)
    return out


def _design_units(region: PoleRegion, T0: float) -> PoleRegion:
    """A region in 1/s and rad/s, in the design model's time unit T0."""
    return PoleRegion(
        a_min=None if region.a_min is None else region.a_min * T0, zeta=region.zeta,
        w_nmax=None if region.w_nmax is None else region.w_nmax * T0,
    )


def real_controller(ctrl: dict, model: DesignModel) -> tuple[dict, tuple[int, ...], tuple[tuple[int, int], ...]]:
    """The design-units controller (``ms -> us`` in ``tau``) as the real one (``dy -> du`` in s),
    integrators included; its state order (loop by loop) and the loops' state blocks.

    ``xk' = (Ak xk + Bk ms) / T0`` with ``ms = (dy, z) / m_scale`` and ``du = u_scale (Ck xk + Dk
    ms)``; with ``z' = dy`` the real controller has states ``(z, xk)``, then permuted by
    ``order`` (real state k is state ``order[k]`` of ``(z, xk)``).
    """
    p = model.m_scale.size // 2
    Ak = ctrl["Ak"] / model.T0
    Bm = ctrl["Bk"] / model.m_scale[None, :] / model.T0
    Ck = model.u_scale[:, None] * ctrl["Ck"]
    Dm = model.u_scale[:, None] * ctrl["Dk"] / model.m_scale[None, :]
    nk = Ak.shape[0]
    A = np.block([[np.zeros((p, p)), np.zeros((p, nk))], [Bm[:, p:], Ak]])
    B = np.vstack([np.eye(p), Bm[:, :p]])
    C = np.hstack([Dm[:, p:], Ck])
    D = Dm[:, :p]
    order, blocks = _loop_order(A, model.partition, p)
    return {"Ak": A[np.ix_(order, order)], "Bk": B[order], "Ck": C[:, order], "Dk": D}, tuple(order), blocks


def _loop_order(A: np.ndarray, part: Partition, p: int):
    """States grouped by loop (integrator ``z_i`` first, then subsystem i's controller states),
    loops whose states are coupled in ``A`` merged into one block."""
    members = [[i] + [p + k for k in st] for i, st in enumerate(part.states)]
    groups = [[i] for i in range(len(members))]
    merged = True
    while merged:
        merged = False
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                sa = [s for i in groups[a] for s in members[i]]
                sb = [s for i in groups[b] for s in members[i]]
                if np.any(A[np.ix_(sa, sb)]) or np.any(A[np.ix_(sb, sa)]):
                    groups[a] = groups[a] + groups.pop(b)
                    merged = True
                    break
            if merged:
                break
    order, blocks, start = [], [], 0
    for g in groups:
        states = [s for i in sorted(g) for s in members[i]]
        order += states
        blocks.append((start, start + len(states)))
        start += len(states)
    return order, tuple(blocks)


def design_controller(controller: dict, order, model: DesignModel) -> dict:
    """The inverse of :func:`real_controller`: a real controller back in design units and in
    the synthesis's state order (to rebuild the LMI from what is emitted)."""
    p = model.m_scale.size // 2
    inverse = np.argsort(np.asarray(order))
    A = controller["Ak"][np.ix_(inverse, inverse)]
    B, C, D = controller["Bk"][inverse], controller["Ck"][:, inverse], controller["Dk"]
    return {
        "Ak": A[p:, p:] * model.T0,
        "Bk": np.hstack([B[p:], A[p:, :p]]) * model.m_scale[None, :] * model.T0,
        "Ck": C[:, p:] / model.u_scale[:, None],
        "Dk": np.hstack([D, C[:, :p]]) * model.m_scale[None, :] / model.u_scale[:, None],
    }


# --- independent checks on the real controller ------------------------------------------------


def real_checks(design: BoilerLmiDesign, lin: LinearModel) -> dict:
    """Closed loop with the unscaled plant, the LMI from the unscaled controller, and that the
    round trip through the units reproduces the synthesized controller. Raises
    SynthesisCheckError when one fails."""
    ctrl = design.controller
    eig = np.linalg.eigvals(closed_loop_matrix(lin.A, lin.B, lin.C, ctrl, lin.D))
    back = design_controller(ctrl, design.state_order, design.model)
    scale = max(float(np.abs(v).max()) for v in design.result.controller.values())
    round_trip = max(float(np.abs(back[k] - design.result.controller[k]).max()) for k in back) / scale
    m = design.model
    lmi = certificate_residual(m.A_design, m.B_design, m.C_design, m.G, m.H, back,
                               design.result.certificate, design.result.gamma)
    checks = {
        "real_closed_loop_max_real": float(eig.real.max()),
        "real_closed_loop_slowest_time_constant_s": float(-1.0 / eig.real.max()) if eig.real.max() < 0 else None,
        "real_controller_max_real": float(np.linalg.eigvals(ctrl["Ak"]).real.max()),
        "unit_round_trip_relative_error": round_trip,
        "lmi_max_eigenvalue_from_real_controller": lmi,
    }
    problems = []
    if checks["real_closed_loop_max_real"] >= 0:
        problems.append(f"the closed loop with the linearized plant has an eigenvalue with real part "
                        f"{checks['real_closed_loop_max_real']:.3g} >= 0")
    if lmi >= 0:
        problems.append(f"the LMI rebuilt from the unscaled controller has largest eigenvalue {lmi:.3g} >= 0")
    if round_trip > 1e-9:
        problems.append(f"undoing the units changes the controller by {round_trip:.3g} (relative)")
    if problems:
        raise SynthesisCheckError("boiler design refused: " + "; ".join(problems))
    return checks


def discrete_closed_loop_radius(document: dict, lin: LinearModel) -> float:
    """Spectral radius of the emitted discrete controller (error form, as the runtime runs
    it) with the ZOH-discretized linear plant at the file's Ts (zero computation delay)."""
    c = document["controller"]
    Ts = float(document["Ts"])
    Ad, Bd, Cd, Dd, _ = cont2discrete((lin.A, lin.B, lin.C, lin.D), Ts, method="zoh")
    A, B, C, D = (np.asarray(c[key], float) for key in "ABCD")  # these designs always have states
    k = from_error_form(A, B, C, D)
    return float(np.abs(np.linalg.eigvals(closed_loop_matrix(Ad, Bd, Cd, k, Dd))).max())


# --- the coefficient file ---------------------------------------------------------------------


def boiler_lmi_document(design: BoilerLmiDesign, Ts: float = 6.0, discretization: str = "tustin",
                        lin: LinearModel | None = None) -> dict:
    """The (unsealed) coefficient document of a checked design, discretized at ``Ts``; refused
    (SynthesisCheckError) when the discrete closed loop with the ZOH plant is not stable, and
    (EmitError) when the float32 check fails."""
    if not design.controller:
        raise SynthesisCheckError(f"boiler design: no controller ({design.result.status}: {design.result.message})")
    lin = lin or linearize(BoilerHeader())
    r = design.result
    overlapping = any(v for i, row in enumerate(design.recipe.structure) for j, v in enumerate(row) if i != j)
    meta = {
        "recipe": design.recipe.as_dict(),
        "structure": "partial overlapping" if overlapping else "decentralized",
        "alpha": list(r.alpha),
        "solver": r.solver,
        "solve_time_s": r.solve_time_s,
        "synthesis_checks": r.checks,
        "real_checks": design.checks,
        "loops": list(LOOPS),
        "convention": "continuous du = K(s) dy before discretization; file input e = setpoint - y",
    }
    return checked_boiler_document(design.controller, Ts, discretization,
                                   "lmi-dof-overlapping" if overlapping else "lmi-dof", meta, design.loop_blocks, lin)


def checked_boiler_document(controller: dict, Ts: float, discretization: str, design_method: str, meta: dict,
                            loop_blocks, lin: LinearModel) -> dict:
    """A continuous boiler controller as an (unsealed) coefficient document at ``Ts``, with the
    discrete closed loop's spectral radius (ZOH plant) in its metadata; refused
    (SynthesisCheckError) when that loop is not stable, (EmitError) when float32 is unsafe."""
    document = lti_document(controller, Ts, discretization, boiler_fields(BoilerHeader(), Ts), plant="boiler_header",
                            design_method=design_method, design=meta, loop_blocks=loop_blocks)
    rho = discrete_closed_loop_radius(document, lin)
    if not schur_stable(rho):
        raise SynthesisCheckError(schur_refusal(f"{design_method}: the discrete closed loop at Ts = {Ts:g} s", rho))
    document["metadata"]["design"]["discrete_closed_loop_spectral_radius"] = rho
    Ad, Bd, Cd, Dd, _ = cont2discrete((lin.A, lin.B, lin.C, lin.D), Ts, method="zoh")
    return with_design_plant(document, (Ad, Bd, Cd, Dd))
