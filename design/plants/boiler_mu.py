"""The boiler-header plant's mu design and its centralized comparison, as coefficient files.

Pairing feedwater -> drum level, firing rate -> header pressure, spray -> steam temperature
(``design.plant_model.BOILER_SUBSYSTEMS``), Ts = 6 s (the thesis's chapter-4 period).

- :func:`mu_document`: the independent design (:mod:`design.mu.independent`), emitted by
  :func:`design.lti_emit.lti_document` (Tustin, block-diagonal state space, float32 check).
  The certificate in ``metadata.design.certificate`` is recomputed from the emitted discrete
  matrices (not from the design's own copy) and must hold.
- :func:`centralized_document`: :func:`design.mu.centralized.centralized_lqg` on the same
  plant, normalized by the signals' working ranges ``Y_SCALE``, ``U_SCALE``.
- :func:`discrete_plant`: the ZOH linearization with the header-load input, for
  :mod:`design.mu.failure`.
"""

from __future__ import annotations

import numpy as np

from design.plants.boiler_io import LOOPS, boiler_fields
from design.closed_loop import closed_loop_matrix, from_error_form, schur_stable
from design.discretize import discretize
from design.linearize import linearize
from design.lti_emit import lti_document, with_design_plant
from design.mu.centralized import centralized_lqg
from design.mu.emit import independent_document
from design.mu.independent import IndependentDesign
from design.mu.interaction import paired_system
from design.plant_model import boiler_header_plant
from design.progress import Progress
from simplant.boiler_header import BoilerHeader

TS = 6.0
Y_SCALE = (0.05, 0.005, 5.0)  # m, MPa, degC: errors worth one unit of cost
U_SCALE = (10.0, 0.05, 0.5)  # kg/s, 1, kg/s: moves worth one unit of cost


def mu_document(Ts: float = TS, points: int = 200, margin: float = 0.05, *,
                progress: Progress | None = None) -> tuple[dict, IndependentDesign]:
    """The (unsealed) coefficient document of the independent design, and the design;
    ``progress(done, total)`` as :func:`design.mu.emit.independent_document` reports it."""
    G = paired_system(boiler_header_plant())
    return independent_document(G, LOOPS, boiler_fields(BoilerHeader(), Ts), "boiler_header", Ts, points, margin,
                                progress=progress)


def centralized_document(Ts: float = TS, rho: float = 1.0, w_I: float = 0.005) -> dict:
    """The (unsealed) coefficient document of the centralized LQG controller."""
    G = paired_system(boiler_header_plant())
    controller = centralized_lqg(G, Y_SCALE, U_SCALE, rho, w_I)
    document = lti_document(
        controller, Ts, "tustin", boiler_fields(BoilerHeader(), Ts), plant="boiler_header",
        design_method="lqg-centralized",
        design={"centralized": {"method": "LQG with integral action on all outputs, full MIMO (the thesis's comparison for its independent loops)",
                                "y_scale": list(Y_SCALE), "u_scale": list(U_SCALE), "rho": rho, "w_I": w_I}},
    )
    c = document["controller"]
    plant = discrete_plant(Ts)
    k = from_error_form(*(np.asarray(c[key], float) for key in ("A", "B", "C", "D")))
    rho_cl = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(plant["A"], plant["B"], plant["C"], k, plant["D"])))))
    if not schur_stable(rho_cl):
        raise ValueError(f"the centralized controller does not stabilize the discrete plant (spectral radius {rho_cl:.6g})")
    document["metadata"]["design"]["checks"] = {"closed_loop_spectral_radius": rho_cl}
    return with_design_plant(document, (plant["A"], plant["B"], plant["C"], plant["D"]))


def discrete_plant(Ts: float = TS) -> dict:
    """ZOH of the linearized boiler with its header-load input: ``A, B, C, D, E, F``."""
    lin = linearize(BoilerHeader())
    m = lin.B.shape[1]
    d = discretize(lin.A, np.hstack([lin.B, lin.E]), lin.C, np.hstack([lin.D, lin.F]), Ts, "zoh", balance=False)
    return {"A": d.A, "B": d.B[:, :m], "C": d.C, "D": d.D[:, :m], "E": d.B[:, m:], "F": d.D[:, m:]}
