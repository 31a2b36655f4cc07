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

from design.lmi.common import NominalPlant, Partition, SynthesisError, SynthesisResult
from design.lmi.dof import dynamic_output_feedback
from design.lmi.observer import observer_based
from design.lmi.regions import PoleRegion
from design.lmi.static_sf import static_state_feedback
from design.plant_model import LinearPlant

METHODS = ("static-sf", "dof", "observer", "overlapping")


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
    **options,
) -> SynthesisResult:
    """Run ``method`` on ``plant``; ``options`` go to the method (solver, iteration limits)."""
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
            result = dynamic_output_feedback(plant.A, Bd, Cd, plant.G, H, part, region, nominal=nominal, **options)
        else:
            result = observer_based(plant.A, Bd, Cd, plant.G, H, part, region, observer_region, nominal=nominal, **options)
        return replace(result, checks={**result.checks, "neglected_coupling": neglected}) if result.checks else result
    if method == "overlapping":
        from design.lmi.overlapping import overlapping_for_plant

        return overlapping_for_plant(plant, region=region, **options)
    raise SynthesisError(f"method: unknown {method!r}; known: {', '.join(METHODS)}")
