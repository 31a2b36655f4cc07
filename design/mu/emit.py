"""An independent mu design as a coefficient document, its certificate recomputed from the
emitted (discrete, float64) matrices: a file whose own coefficients do not certify is refused."""

from __future__ import annotations

from collections.abc import Sequence

from design.lti_emit import lti_document
from design.mu.certificate import certify, certify_work, loops_from_controller
from design.mu.frequency import StateSpace
from design.mu.independent import IndependentDesign, design_independent, design_work
from design.progress import Progress, stages


def independent_document(G: StateSpace, names: Sequence[str], fields: dict, plant: str, Ts: float,
                         points: int = 200, margin: float = 0.05, *,
                         progress: Progress | None = None) -> tuple[dict, IndependentDesign]:
    """The (unsealed) document of the independent design on the paired plant ``G`` (loop
    ``i``: output ``i`` and its paired input; ``fields`` bound in that order), and the design.
    ``progress(done, total)``: the design's work units, then the rebuilt certificate's.
    Raises ValueError when the certificate rebuilt from the file does not hold."""
    names = tuple(names)
    p = len(names)
    design_stage, certify_stage = stages(progress, [design_work(p, points), certify_work(p, points)])
    design = design_independent(G, Ts, names, margin=margin, points=points, progress=design_stage)
    document = lti_document(
        design.controller, Ts, "tustin", fields, plant=plant, design_method="mu-independent",
        design={"independent": design.report(names)}, loop_blocks=list(design.loop_states),
    )
    c = document["controller"]
    loops = loops_from_controller(c["A"], c["B"], c["C"], c["D"], list(design.loop_states), Ts)
    certificate = certify(G, design.approximation.elements, loops, names, Ts, points, progress=certify_stage)
    if not certificate.holds:
        raise ValueError(f"the certificate recomputed from the emitted matrices does not hold: {certificate.report()}")
    document["metadata"]["design"]["certificate"] = certificate.report()
    document["metadata"]["design"]["loop_states"] = [list(r) for r in design.loop_states]
    return document, design
