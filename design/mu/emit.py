"""An independent mu design as a coefficient document, its certificate rebuilt from the
emitted (discrete, float64) matrices: a file whose own coefficients do not certify is refused.

A controller with integrators or stable poles only goes through :func:`design.lti_emit.lti_document`
(float32 rule on the controller itself). A controller with poles outside the unit circle (the
loops without integral action of an open-loop unstable plant need them: parity interlacing,
:mod:`design.mu.block_design`) cannot pass a rule that demands a stable controller; it is
emitted with :func:`design.lti_emit.discrete_document`, its float32 rounding checked on the
**closed loop** with the ZOH plant instead, and declared ``"marginal, accepted as is"`` so the
loader takes it only with the explicit override (``--accept-marginal``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from design.closed_loop import SCHUR_MARGIN, closed_loop_matrix, schur_stable
from design.discretize import discretize
from design.lti_emit import EmitError, anti_windup_gain, discrete_document, lti_document, with_design_plant
from design.mu.blocks import LoopBlocks
from design.mu.certificate import certify, certify_work, loops_from_controller, zoh
from design.mu.frequency import StateSpace
from design.mu.independent import IndependentDesign, design_independent, design_work
from design.progress import Progress, stages
from protocol.coefficients import MARGINAL

METHOD = "mu-independent"
_INTEGRATOR_TOL = 1e-9  # spectral radius above 1 + this: an unstable controller (integrators sit at 1)


def independent_document(G: StateSpace, names: Sequence[str], fields: dict, plant: str, Ts: float,
                         points: int = 200, margin: float = 0.05, *, blocks: LoopBlocks | None = None,
                         ranges: Sequence[tuple[str, float, float]] | None = None,
                         progress: Progress | None = None) -> tuple[dict, IndependentDesign]:
    """The (unsealed) document of the independent design on the paired plant ``G`` (loop
    ``i``: output ``i`` and its paired input; ``fields`` bound in that order), and the design.
    ``blocks``: multi-loop blocks; ``ranges``: per loop ``(unit, min, max)`` of the output (for
    the offsets in units). ``progress(done, total)``: the design's work units, then the
    rebuilt certificate's. Raises ValueError when the certificate rebuilt from the file does
    not hold."""
    names = tuple(names)
    nb = len((blocks or LoopBlocks.singletons(len(names))).groups)
    design_stage, certify_stage = stages(progress, [design_work(nb, points), certify_work(nb, points)])
    design = design_independent(G, Ts, names, margin=margin, points=points, blocks=blocks, progress=design_stage)
    report = design.report(names, ranges)
    controller = design.controller
    sysd = discretize(controller["Ak"], controller["Bk"], controller["Ck"], controller["Dk"], Ts, "tustin")
    rho = float(np.max(np.abs(np.linalg.eigvals(sysd.A)))) if sysd.A.shape[0] else 0.0
    if rho <= 1.0 + _INTEGRATOR_TOL:
        document = lti_document(controller, Ts, "tustin", fields, plant=plant, design_method=METHOD,
                                design={"independent": report}, loop_blocks=list(design.loop_states))
    else:
        document = _unstable_document(G, sysd, Ts, fields, plant, report)
    c = document["controller"]
    loops = loops_from_controller(c["A"], c["B"], c["C"], c["D"], list(design.loop_states), Ts, design.blocks)
    certificate = certify(G, design.approximation.elements, loops, names, Ts, points, blocks=design.blocks,
                          progress=certify_stage)
    if not certificate.holds:
        raise ValueError(f"the certificate recomputed from the emitted matrices does not hold: {certificate.report()}")
    document["metadata"]["design"]["certificate"] = certificate.report()
    document["metadata"]["design"]["loop_states"] = [list(r) for r in design.loop_states]
    document["metadata"]["design"]["loop_blocks"] = design.blocks.as_list()
    Gd = zoh(G, Ts)
    return with_design_plant(document, (Gd.A, Gd.B, Gd.C, Gd.D)), design


def _unstable_document(G: StateSpace, sysd, Ts: float, fields: dict, plant: str, report: dict) -> dict:
    """The document of a controller that is unstable by design (module docstring)."""
    A, B, C, D = sysd.A, -sysd.B, sysd.C, -sysd.D  # e = -dy
    f32 = float32_closed_loop(zoh(G, Ts), A, B, C, D)
    if not f32["ok"]:
        raise EmitError(f"float32 realization unsafe: {f32['reason']}")
    Kaw, aw_method = anti_windup_gain(A, B, C, D)
    document = discrete_document(A, B, C, D, Kaw, aw_method, Ts, fields, plant, METHOD,
                                 {"independent": report, "discretization": "tustin", "float32": f32})
    document["controller"]["declared_stable"] = MARGINAL
    return document


def float32_closed_loop(Gd: StateSpace, A, B, C, D) -> dict:
    """The closed loop of ``Gd`` with the error-form controller, in float64 and with the
    controller's coefficients rounded to float32: both spectral radii below ``1 - SCHUR_MARGIN``."""
    radii = []
    for dtype in (np.float64, np.float32):
        Ak, Bk, Ck, Dk = (np.asarray(M, dtype).astype(np.float64) for M in (A, B, C, D))
        ctrl = {"Ak": Ak, "Bk": -Bk, "Ck": Ck, "Dk": -Dk}  # u = k e = -k y
        radii.append(float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(Gd.A, Gd.B, Gd.C, ctrl, Gd.D))))))
    rho64, rho32 = radii
    ok = schur_stable(rho64) and schur_stable(rho32)
    return {"ok": ok, "rule": f"closed loop with the ZOH plant, controller in float64 and rounded to float32: "
                              f"spectral radius < 1 - {SCHUR_MARGIN:g}",
            "closed_loop_rho64": rho64, "closed_loop_rho32": rho32,
            "controller_rho64": float(np.max(np.abs(np.linalg.eigvals(np.asarray(A, float))))),
            "reason": "" if ok else
            f"closed-loop spectral radius {max(radii):.9g} (float64 {rho64:.9g}, float32 {rho32:.9g})"}
