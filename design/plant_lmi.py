"""An LMI controller for a described plant as a runnable coefficient file: bound to the plant's
signals, discretized at the plant file's ``Ts``, and checked on the discrete closed loop with
the ZOH plant (the independent check the emitted file must pass: spectral radius below
``1 - SCHUR_MARGIN``).

With integral action (:mod:`design.integral`) the synthesis runs on the plant with one measured
integrator per output, and the file's controller carries the integrators.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import cont2discrete

from design.closed_loop import closed_loop_matrix, from_error_form, sampled_feedthrough, schur_refusal, schur_stable
from design.lmi.common import SynthesisCheckError, SynthesisResult
from design.lti_emit import EmitError, lti_document, with_design_plant
from design.plant_fields import plant_fields
from design.integral import integral_controller
from design.plant_model import LinearPlant
from protocol.bus_contract import BusContract
from protocol.plant_file import PlantDescription


def plant_lmi_document(desc: PlantDescription, contract: BusContract, plant: LinearPlant, result: SynthesisResult,
                       method: str, discretization: str = "tustin", integral: bool = False) -> dict:
    """The (unsealed) document of ``result`` (synthesized on ``plant``, or on
    ``with_integrators(plant)`` when ``integral``); raises EmitError or SynthesisCheckError."""
    if method == "static-sf":
        raise EmitError("static state feedback needs every state on the bus; the plant's frames carry "
                        "only its outputs (use dof, observer or overlapping)")
    controller = dict(result.controller)
    if integral:
        controller = integral_controller(controller, plant.C.shape[0])
    document = lti_document(
        controller, desc.Ts, discretization, plant_fields(desc, contract), plant=desc.name,
        design_method=f"lmi-{method}" + ("+integral" if integral else ""),
        design={"alpha": list(result.alpha), "checks": result.checks, "solver": result.solver,
                "integral_action": integral},
    )
    rho = discrete_closed_loop_radius(document, plant)
    if not schur_stable(rho):
        raise SynthesisCheckError(
            schur_refusal(f"lmi-{method}: the discrete closed loop at Ts = {desc.Ts:g} s", rho)
            + f"; bound the closed-loop poles to what Ts can follow, e.g. --region -,0.5,{0.6 / desc.Ts:.3g}")
    document["metadata"]["design"]["discrete_closed_loop_spectral_radius"] = rho
    return with_design_plant(document, bus_plant(plant, desc.Ts))


def bus_plant(plant: LinearPlant, Ts: float) -> tuple:
    """The plant as the bus runs it: ZOH at ``Ts`` for a continuous plant, the plant itself for
    a discrete one, the feedthrough through the held input
    (:func:`design.closed_loop.sampled_feedthrough`)."""
    A, B, C, D = plant.A_nominal, plant.B, plant.C, plant.D
    if plant.time == "continuous":
        A, B, C, D, _ = cont2discrete((A, B, C, D), Ts, method="zoh")
    return sampled_feedthrough(A, B, C, D)


def discrete_closed_loop_radius(document: dict, plant: LinearPlant) -> float:
    """Spectral radius of the file's controller (error form) with the plant as the bus runs it
    (:func:`bus_plant`)."""
    c = document["controller"]
    k = from_error_form(*(np.atleast_2d(np.asarray(c[key], float)) for key in ("A", "B", "C", "D")))
    A, B, C, D = bus_plant(plant, document["Ts"])
    if k["Ak"].size == 0:
        k = {"Ak": np.zeros((0, 0)), "Bk": np.zeros((0, C.shape[0])), "Ck": np.zeros((B.shape[1], 0)), "Dk": k["Dk"]}
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(A, B, C, k, D)))))
