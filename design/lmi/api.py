"""One entry point per method on a :class:`~design.plant_model.LinearPlant` (what the CLI calls).

The syntheses work on the plant's decoupled model: ``A`` (the subsystems' diagonal blocks
when the file gives no H), with the coupling bounded through ``G`` and ``H``. Decentralized
output feedback (``dof``, ``observer``) also needs block-diagonal ``B`` and ``C``: their
off-block entries (inputs or measurements shared between subsystems) are left out of the
synthesis and reported in ``checks.neglected_coupling``; the independent closed-loop check
always runs on the full plant (``A_nominal``, ``B``, ``C``, ``D``), so a design that the
neglected coupling destabilizes is refused, never emitted.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from design.lmi.common import (
    NominalPlant, Partition, SynthesisCheckError, SynthesisError, SynthesisResult, closed_loop_matrix, eig_pairs,
    nominal_max_real,
)
from design.lmi.dof import dynamic_output_feedback
from design.lmi.observer import observer_based
from design.lmi.overlapping import overlapping_static
from design.lmi.regions import PoleRegion
from design.lmi.static_sf import static_state_feedback
from design.lmi.structured_hinf import structured_hinf
from design.plant_model import LinearPlant
from design.progress import Progress, report

METHODS = ("static-sf", "dof", "observer", "overlapping", "structured-hinf")
ITERATIVE = ("overlapping", "structured-hinf")  # the others solve one SDP


def partition_of(plant: LinearPlant) -> Partition:
    return Partition(
        tuple(tuple(s.states) for s in plant.subsystems),
        tuple(tuple(s.inputs) for s in plant.subsystems),
        tuple(tuple(s.outputs) for s in plant.subsystems),
    )


def nominal_of(plant: LinearPlant) -> NominalPlant:
    return NominalPlant(np.asarray(plant.A_nominal), np.asarray(plant.B), np.asarray(plant.C), np.asarray(plant.D))


def decoupled_io(plant: LinearPlant) -> tuple[np.ndarray, np.ndarray, dict]:
    """Block-diagonal parts of B and C by subsystem, and what was left out."""
    part = partition_of(plant)
    B, C = np.asarray(plant.B), np.asarray(plant.C)
    mb, mc = np.zeros(B.shape, bool), np.zeros(C.shape, bool)
    for st, ins, outs in zip(part.states, part.inputs, part.outputs):
        mb[np.ix_(st, ins)] = True
        mc[np.ix_(outs, st)] = True
    Bd, Cd = np.where(mb, B, 0.0), np.where(mc, C, 0.0)
    neglected = {
        "B_off_block_max_abs": float(np.abs(B[~mb]).max()) if (~mb).any() else 0.0,
        "C_off_block_max_abs": float(np.abs(C[~mc]).max()) if (~mc).any() else 0.0,
        "D_max_abs": float(np.abs(np.asarray(plant.D)).max()) if np.asarray(plant.D).size else 0.0,
    }
    return Bd, Cd, neglected


def synthesize(
    plant: LinearPlant,
    method: str,
    region: PoleRegion | None = None,
    observer_region: PoleRegion | None = None,
    *,
    progress: Progress | None = None,
    **options,
) -> SynthesisResult:
    """Run ``method`` on ``plant``; ``options`` go to the method (solver, iteration limits).

    ``progress(done, total)``: the iterations of the ITERATIVE methods (``total`` their
    ``max_iterations``); a one-SDP method reports 1 of 1 once solved."""
    if method in ITERATIVE:
        return _synthesize(plant, method, region, observer_region, progress=progress, **options)
    result = _synthesize(plant, method, region, observer_region, **options)
    report(progress, 1, 1)
    return result


def _synthesize(plant: LinearPlant, method: str, region: PoleRegion | None, observer_region: PoleRegion | None,
                **options) -> SynthesisResult:
    """:func:`synthesize` without the progress report of the one-SDP methods."""
    if plant.time != "continuous":
        raise SynthesisError("time: the LMI methods here are continuous-time; give a continuous plant")
    part = partition_of(plant)
    nominal = nominal_of(plant)
    H = tuple(plant.H)
    if method == "static-sf":
        return static_state_feedback(plant.A, plant.B, plant.G, H, part, region, nominal=nominal, **options)
    if method in ("dof", "observer"):
        Bd, Cd, neglected = decoupled_io(plant)
        if method == "dof":
            result = dynamic_output_feedback(plant.A, Bd, Cd, plant.G, H, part, region, nominal=nominal,
                                             measurement_mask=plant.structure, **options)
        else:
            result = observer_based(plant.A, Bd, Cd, plant.G, H, part, region, observer_region, nominal=nominal, **options)
        return replace(result, checks={**result.checks, "neglected_coupling": neglected}) if result.checks else result
    if method == "overlapping":
        if observer_region is not None:
            raise SynthesisError("observer_region: Algorithm OC designs no observer; give --region only")
        return overlapping_on_plant(plant, region=region, **options)
    if method == "structured-hinf":
        if observer_region is not None:
            raise SynthesisError("observer_region: structured-hinf designs no observer")
        return structured_hinf_on_plant(plant, region=region, **options)
    raise SynthesisError(f"method: unknown {method!r}; known: {', '.join(METHODS)}")


def overlapping_on_plant(plant: LinearPlant, region: PoleRegion | None = None, **options) -> SynthesisResult:
    """Algorithm OC, static output feedback ``u = K y`` with the plant's structure mask.

    When the plant's H was derived from its own A (no bound given), the coupling is known
    exactly, so OC works on the full nominal plant with no bound (alpha not defined). When the
    file gives G and H, OC works on A with that single stacked bound (one alpha). ``region``:
    the closed-loop pole region, certified with the same Lyapunov matrix (and checked on the
    eigenvalues of the full plant's closed loop).
    """
    if plant.structure is None:
        raise SynthesisError("structure: overlapping design needs a 0/1 gain mask (rows inputs, columns measurements)")
    mask = np.asarray(plant.structure, dtype=float)
    if plant.derived_h:
        A, H, G = np.asarray(plant.A_nominal), None, None
    else:
        A, H, G = np.asarray(plant.A), np.asarray(plant.H_stack), np.asarray(plant.G)
    r = overlapping_static(A, np.asarray(plant.B), np.asarray(plant.C), mask, H, G=G, region=region, **options)
    n_sub = len(plant.subsystems)
    if r.K is None:
        return SynthesisResult(
            method="overlapping", status=r.status, controller={}, alpha=(None,) * n_sub,
            gamma=(None,) * n_sub, closed_loop_eigenvalues=[], iterations=r.iterations,
            solver=r.solver, solve_time_s=r.solve_time_s,
            checks={"max_eig_unrelaxed": r.max_eig_unrelaxed, "X_P_min_eig": r.X_P_min_eig,
                    "spectral_abscissa_last_iterate": r.spectral_abscissa},
            message=r.message,
        )
    K = np.asarray(r.K)
    nominal = nominal_of(plant)
    static = {"Ak": np.zeros((0, 0)), "Bk": np.zeros((0, K.shape[1])), "Ck": np.zeros((K.shape[0], 0)), "Dk": K}
    checks = {
        "max_eig_unrelaxed": r.max_eig_unrelaxed,
        "closed_loop_max_real": float(np.max(np.real(r.closed_loop_eigenvalues))),
        "nominal_closed_loop_max_real": nominal_max_real(nominal, static),
        "structure_respected": bool(np.all(K[mask == 0] == 0.0)),
        "objective_history": list(r.objective_history),
    }
    in_region = True
    if region is not None:
        eig_nominal = np.linalg.eigvals(closed_loop_matrix(
            nominal.A, nominal.B, nominal.C, static, nominal.D))
        in_region = bool(region.contains(eig_nominal).all())
        checks.update(region_residual=r.region_max_eig, eigenvalues_in_region=in_region)
    if checks["nominal_closed_loop_max_real"] >= 0 or not checks["structure_respected"] or not in_region:
        raise SynthesisCheckError(
            "overlapping: solver result refused: the gain does not stabilize the full plant "
            f"(max real part {checks['nominal_closed_loop_max_real']:.3g}), breaks the mask, or leaves "
            "closed-loop eigenvalues of the full plant outside the region"
        )
    alpha = (r.alpha,) * n_sub if r.alpha is not None else (None,) * n_sub
    gamma = (r.gamma,) * n_sub if r.gamma is not None else (None,) * n_sub
    Acl = nominal.A + nominal.B @ K @ nominal.C
    return SynthesisResult(
        method="overlapping", status=r.status, controller={"K": K}, alpha=alpha, gamma=gamma,
        closed_loop_eigenvalues=eig_pairs(Acl), iterations=r.iterations, solver=r.solver,
        solve_time_s=r.solve_time_s, checks=checks, message=r.message,
    )


def structured_hinf_on_plant(plant: LinearPlant, region: PoleRegion | None = None, **options) -> SynthesisResult:
    """Load rejection by a structured static gain ``u = K y`` (design/lmi/structured_hinf.py)
    on the full nominal plant, with the file's disturbance channel, structure mask and start
    gain. ``region``: its decay rate ``a_min`` only (the method imposes no sector or disc).

    Status: "converged", or "certified" when the iteration stopped at its limit or on a
    solver failure with a certified gain (the iteration's own status is in the checks).
    """
    d = plant.disturbance
    if d is None:
        raise SynthesisError("disturbance: structured-hinf needs the plant's disturbance channel "
                             "($.disturbance: Bw, Cz[, Dzw][, K0])")
    if np.any(np.asarray(plant.D) != 0):
        raise SynthesisError("D: structured-hinf designs u = K y for a strictly proper plant (D = 0)")
    if region is not None and (region.zeta is not None or region.w_nmax is not None):
        raise SynthesisError("region: structured-hinf imposes a decay rate only; give a_min,-,-")
    a_min = 0.0 if region is None or region.a_min is None else region.a_min
    nominal = nominal_of(plant)
    m, p = plant.B.shape[1], plant.C.shape[0]
    mask = np.ones((m, p), bool) if plant.structure is None else np.asarray(plant.structure)
    r = structured_hinf(nominal.A, nominal.B, nominal.C, d.Bw, d.Cz, d.Dzw, mask=mask, K0=d.K0, a_min=a_min,
                        **options)
    n_sub = len(plant.subsystems)
    checks = {**r.checks, "hinf_bound": r.gamma, "start_hinf": r.start_hinf, "iteration_status": r.status,
              "bound_history": list(r.history)}
    return SynthesisResult(
        method="structured-hinf", status="converged" if r.status == "converged" else "certified",
        controller={"K": r.K}, alpha=(None,) * n_sub, gamma=(None,) * n_sub,
        closed_loop_eigenvalues=eig_pairs(nominal.A + nominal.B @ r.K @ nominal.C), iterations=r.iterations,
        solver=r.solver, solve_time_s=r.solve_time_s, checks=checks, message=r.status,
    )
