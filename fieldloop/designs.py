"""Controllers for a described plant, as coefficient documents: PI by SIMC per paired loop,
and LMI output feedback with integral action; and the document as a validated file.

The documents are unsealed dicts (the coefficient-file schema, protocol/coefficients.py);
:func:`save_coefficients` seals, validates against the plant's DBC, writes and loads back the
file the runtime will run.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from design.pid import PidTuning
from design.plant_pid import plant_pid
from fieldloop.plant import Plant
from protocol.coefficients import CoefficientSet, dump_coefficients, load_coefficients, parse_coefficients, seal


def design_pi(plant: Plant, pairs: Mapping[str, str] | None = None,
              tunings: Mapping[str, PidTuning] | None = None) -> dict:
    """One PI per paired loop (``pairs``: output name -> input name; default: the plant
    file's subsystems, else the RGA), SIMC-tuned except where ``tunings`` names the loop (by
    output name), checked on the whole discrete loop (design/plant_pid.py)."""
    return plant_pid(plant.desc, plant.model, plant.contract, pairs, tunings)


def design_lmi(plant: Plant, method: str = "dof", region: str | None = None,
               integral: bool = True, discretization: str = "tustin",
               progress: Callable[[int, int], None] | None = None) -> dict:
    """An LMI output-feedback design (``dof`` or ``observer``; ``overlapping`` and
    ``structured-hinf`` as static gains, without integral action) on the plant's linear model,
    discretized at its ``Ts`` and checked on the discrete closed loop. ``region``: the pole
    region, a ``design.lmi.regions.PoleRegion`` or its text (``"A_MIN,ZETA,W_NMAX"``, ``-`` for a free field).
    ``progress(done, total)``: the method's iterations (``design.lmi.api.synthesize``)."""
    # Imported here: the LMI methods load cvxpy, which `import fieldloop` need not pay for.
    from design.integral import with_integrators
    from design.lmi.api import synthesize
    from design.lmi.common import SynthesisError
    from design.lmi.regions import PoleRegion
    from design.plant_lmi import plant_lmi_document

    if isinstance(region, str):
        region = PoleRegion.parse(region)
    integral = integral and method in ("dof", "observer")
    result = synthesize(with_integrators(plant.model) if integral else plant.model, method, region,
                        progress=progress)
    if result.status not in ("optimal", "converged", "certified"):
        raise SynthesisError(f"{method}: {result.status}: {result.message}")
    return plant_lmi_document(plant.desc, plant.contract, plant.model, result, method, discretization, integral)


def coefficients(document: Mapping, plant: Plant) -> CoefficientSet:
    """The document as the runtime would load it (sealed, validated against the plant's DBC)."""
    return parse_coefficients(seal(document), db=plant.db, source=f"<{plant.desc.name} design>")


def save_coefficients(document: Mapping, path: str | Path, plant: Plant) -> CoefficientSet:
    """Validate against the plant's DBC, write, and load the written file back."""
    coefficients(document, plant)
    dump_coefficients(document, path)
    return load_coefficients(path, db=plant.db)
