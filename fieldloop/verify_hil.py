"""A new design on the nonlinear plant over the bus, next to a reference file on the same job.

A design check on the linear model is not the test: the boiler's first 3x3 MPC passed every
one and lost to the PI in HIL (docs/mpc.md). :func:`verify_boiler` runs the main job
(:func:`fieldloop.boiler.run_hil`, :class:`~fieldloop.boiler.HilConfig`: by default 60 min
with a 30 kpph header-load step at minute 10) for the candidate and for the reference
(default :data:`BOILER_REFERENCE`, the PI baseline); :func:`verify_plant` does the same for a
described plant (:func:`fieldloop.plant_hil.run_hil`: setpoint steps on each output in turn).
Loops are matched by the DBC signal each file binds. Per loop: IAE (unit s), max ``|e|`` and
the final error (``e = setpoint - y``, the plant's true output), candidate and reference, and
whether the candidate's IAE is within ``(1 + margin)`` of the reference's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from fieldloop.hil import BusConfig, HilReport, LoopFigures
from protocol.coefficients import CoefficientSet

BOILER_REFERENCE = Path(__file__).resolve().parents[1] / "examples" / "boiler_pi.json"
IAE_MARGIN = 0.02  # relative: float differences between machines


@dataclass(frozen=True)
class LoopVerdict:
    """One loop the candidate controls: its figures and the reference's (None: the reference
    does not regulate it)."""

    signal: str
    candidate: LoopFigures
    reference: LoopFigures | None
    margin: float

    @property
    def iae_ratio(self) -> float:
        """Candidate IAE over reference IAE (inf without a reference or when that is 0)."""
        if self.reference is None or self.reference.iae <= 0.0:
            return math.inf
        return self.candidate.iae / self.reference.iae

    @property
    def no_worse(self) -> bool:
        """The candidate's IAE at most ``(1 + margin)`` times the reference's."""
        return self.reference is not None and self.candidate.iae <= (1.0 + self.margin) * self.reference.iae


@dataclass(frozen=True, eq=False)
class HilVerification:
    """The two runs and the verdict per candidate loop."""

    job: str
    candidate: HilReport
    reference: HilReport
    reference_source: str
    loops: list[LoopVerdict]
    margin: float = IAE_MARGIN

    @property
    def no_worse(self) -> bool:
        return all(v.no_worse for v in self.loops)

    def as_dict(self) -> dict:
        return {
            "job": self.job, "reference": self.reference_source, "iae_margin": self.margin, "no_worse": self.no_worse,
            "fallback_cycles": {"candidate": self.candidate.fallback_cycles, "reference": self.reference.fallback_cycles},
            "loops": [{
                "signal": v.signal, "no_worse": v.no_worse, "iae_ratio": _finite(v.iae_ratio),
                "candidate": _figures(v.candidate), "reference": None if v.reference is None else _figures(v.reference),
            } for v in self.loops],
        }


def _by_signal(coeffs: CoefficientSet, report: HilReport) -> dict[str, LoopFigures]:
    return {b.signal: fig for b, fig in zip(coeffs.inputs, report.loops)}


def _verdicts(candidate: CoefficientSet, cand: HilReport, reference: CoefficientSet, ref: HilReport,
              margin: float) -> list[LoopVerdict]:
    theirs = _by_signal(reference, ref)
    return [LoopVerdict(signal, fig, theirs.get(signal), margin) for signal, fig in _by_signal(candidate, cand).items()]


def verify_boiler(candidate: CoefficientSet, reference: CoefficientSet, db, config=None,
                  margin: float = IAE_MARGIN) -> HilVerification:
    """The boiler main job for both files (``config``: a :class:`fieldloop.boiler.HilConfig`,
    default its defaults), on separate virtual buses."""
    from fieldloop.boiler import HilConfig, run_hil

    config = config or HilConfig()
    cand, _ = run_hil(candidate, db, BusConfig("virtual", f"verify-candidate-{id(candidate)}"), config)
    ref, _ = run_hil(reference, db, BusConfig("virtual", f"verify-reference-{id(reference)}"), config)
    job = (f"boiler main job: {config.minutes:g} min, {config.load_step_kpph:g} kpph header-load step at minute "
           f"{config.load_step_minute:g}")
    return HilVerification(job, cand, ref, reference.source, _verdicts(candidate, cand, reference, ref, margin), margin)


def verify_plant(plant, candidate: CoefficientSet, reference: CoefficientSet,
                 margin: float = IAE_MARGIN) -> HilVerification:
    """A described plant's main job (:func:`fieldloop.plant_hil.run_hil`, default steps and
    window) for both files; ``plant`` a :class:`fieldloop.plant.Plant`."""
    from fieldloop.plant_hil import run_hil

    cand = run_hil(plant, candidate, bus=BusConfig("virtual", f"verify-candidate-{id(candidate)}")).report
    ref = run_hil(plant, reference, bus=BusConfig("virtual", f"verify-reference-{id(reference)}")).report
    return HilVerification(f"{plant.desc.name} main job: default setpoint steps", cand, ref, reference.source,
                           _verdicts(candidate, cand, reference, ref, margin), margin)


def format_table(v: HilVerification, units: dict[str, str] | None = None) -> str:
    """Plain-text table: per loop, candidate and reference IAE, max |e|, final e."""
    units = units or {}
    lines = [f"HIL verification ({v.job}; reference {v.reference_source}):",
             f"{'loop':<34} {'IAE':>11} {'ref IAE':>11} {'ratio':>7} {'max|e|':>10} {'ref':>10} "
             f"{'final e':>10} {'ref':>10}"]
    for x in v.loops:
        r = x.reference
        unit = units.get(x.signal, "")
        name = f"{x.signal} ({unit})" if unit else x.signal
        ref = (f"{r.iae:>11.4g}", f"{x.iae_ratio:>7.3g}", f"{r.max_abs_error:>10.3g}", f"{r.final_error:>10.3g}") \
            if r is not None else (f"{'-':>11}", f"{'-':>7}", f"{'-':>10}", f"{'-':>10}")
        lines.append(f"{name:<34} {x.candidate.iae:>11.4g} {ref[0]} {ref[1]} {x.candidate.max_abs_error:>10.3g} "
                     f"{ref[2]} {x.candidate.final_error:>10.3g} {ref[3]}"
                     + ("" if x.no_worse else "  WORSE"))
    lines.append(f"fallback cycles: {v.candidate.fallback_cycles} (reference {v.reference.fallback_cycles}); "
                 + ("no loop worse than the reference" if v.no_worse else
                    f"worse than the reference (IAE beyond {100 * v.margin:g} %): "
                    + ", ".join(x.signal for x in v.loops if not x.no_worse)))
    return "\n".join(lines)


def _figures(f: LoopFigures) -> dict:
    return {"name": f.name, "iae": f.iae, "max_abs_error": f.max_abs_error, "final_error": f.final_error}


def _finite(value: float):
    return value if math.isfinite(value) else None
