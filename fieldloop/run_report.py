"""A drill or a HIL run as a :class:`~fieldloop.report_model.RunReport` (for the HTML page and
JUnit XML), with its plot built from the run's own traces."""

from __future__ import annotations

import importlib.metadata
import platform
from collections.abc import Sequence
from pathlib import Path

from fieldloop.drills import DrillReport, DrillRun, truth
from fieldloop.hil import HilReport
from fieldloop.report_model import ControllerFile, Figure, RunReport, Table, TimelineEvent
from fieldloop.run_plots import RunPlot, render
from fieldloop.run_traces import log_plot, run_title
from protocol.coefficients import CoefficientError, CoefficientSet, load_coefficients
from protocol.database import resolve_signal
from runtime.record import CycleLog

PACKAGES = ("fieldloop", "numpy", "scipy", "python-can", "cantools", "eclipse-zenoh", "matplotlib")


def versions() -> tuple[tuple[str, str], ...]:
    """Python and the packages a run depends on, as installed."""
    out = [("python", platform.python_version())]
    for name in PACKAGES:
        try:
            out.append((name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            out.append((name, "not installed"))
    return tuple(out)


def events_of(rows: Sequence[dict]) -> tuple[TimelineEvent, ...]:
    """Event dicts (``t_s``, ``kind``, ``loop``, ``detail``) as timeline events."""
    return tuple(TimelineEvent(float(e["t_s"]), e["kind"], e.get("loop"), e["detail"]) for e in rows)


def drill_plot(run: DrillRun, rep: DrillReport) -> RunPlot:
    """The drill's plot: the plant's true outputs, the outputs, the modes and every event."""
    t, rows = truth(run.plant, run.supervisor)
    events = events_of(rep.events)
    subject = run.drill.plant.desc.name if run.drill.plant is not None else "boiler"
    title = f"drill: {rep.name} ({'PASS' if rep.passed else 'FAIL'}) - {subject}"
    return log_plot(run.log, run.db, list(run.drill.coefficients.values()), events, title,
                    truth={signal: (t, y) for signal, _, y in rows})


def drill_run_report(run: DrillRun, rep: DrillReport) -> RunReport:
    drill = run.drill
    plot = drill_plot(run, rep)
    controllers = [ControllerFile(name, str(drill.controllers[name]), c.sha256, c.kind,
                                  "active at start" if name in drill.active else "standby")
                   for name, c in drill.coefficients.items()]
    for a in drill.actions:
        if a.kind == "deploy":
            path, name, activate = a.payload
            try:
                c = load_coefficients(path, db=run.db)
                sha256, kind = c.sha256, c.kind
            except (CoefficientError, OSError) as exc:  # a drill may deploy a bad file on purpose
                sha256, kind = "", f"refused: {exc}"
            controllers.append(ControllerFile(name or Path(path).stem, str(path), sha256, kind,
                                              f"{'deployed' if activate else 'staged'} at {a.at_s / 60:g} min"))
    return RunReport(
        title=f"drill: {rep.name}", kind="drill", passed=rep.passed,
        summary=(("plant", "boiler" if drill.plant is None else drill.plant.desc.name),
                 ("plant time", f"{drill.minutes:g} min ({rep.cycles} cycles of {rep.Ts:g} s)"),
                 ("checks", f"{sum(c.passed for c in rep.checks)} of {len(rep.checks)} passed"),
                 ("faults injected", str(len(drill.faults.windows)))),
        checks=tuple(rep.checks), tables=(_loop_table(rep.loops), _latency_table(rep.detection_latency_cycles)),
        figures=(Figure(plot.title, render(plot, "svg").decode()),), events=plot.events,
        controllers=tuple(controllers), versions=versions(), source=drill.source,
    )


def hil_plot(report: HilReport, log: CycleLog, db, coeffs: CoefficientSet, subject: str, first: str) -> RunPlot:
    """The HIL plot of ``log``: title naming ``subject`` (the plant), the first file and every
    deployment or switch after it."""
    events = events_of(report.events)
    return log_plot(log, db, [coeffs], events, run_title("hil", subject, events, first))


def hil_run_report(report: HilReport, log: CycleLog, db, coeffs: CoefficientSet, path: str | Path,
                   subject: str, source: str) -> RunReport:
    plot = hil_plot(report, log, db, coeffs, subject, Path(path).name)
    units = [resolve_signal(db, b.signal).unit or "1" for b in coeffs.inputs]
    rows = tuple((l.name, unit, f"{l.setpoint:.6g}", f"{l.iae:.5g}", f"{l.max_abs_error:.4g}", f"{l.final_error:.3e}")
                 for l, unit in zip(report.loops, units))
    controllers = [ControllerFile(Path(path).stem, str(path), coeffs.sha256, coeffs.kind, "active at start")]
    controllers += [ControllerFile(c["name"], str(c.get("source") or ""), c["sha256"], c["kind"], "held at the end")
                    for c in report.controllers if c["sha256"] != coeffs.sha256]
    return RunReport(
        title=plot.title, kind="hil", passed=None,
        summary=(("plant", subject), ("clock", report.clock),
                 ("plant time", f"{report.plant_time_s:.0f} s in {report.wall_time_s:.3f} s wall"),
                 ("cycles", f"{report.cycles} ({report.overruns} overruns, {report.fallback_cycles} in fallback)"),
                 ("frames", f"tx {report.frames_tx}, rx {report.frames_rx}, integrity errors "
                            f"{report.integrity_errors}")),
        tables=(Table("per loop, against the setpoint the runtime held (plant truth)",
                      ("loop", "unit", "setpoint", "IAE (unit s)", "max |e|", "final e"), rows),),
        figures=(Figure(plot.title, render(plot, "svg").decode()),), events=plot.events,
        controllers=tuple(controllers), versions=versions(), source=source,
    )


def _loop_table(loops: list[dict]) -> Table:
    return Table("per measured signal, plant truth against the setpoint",
                 ("signal", "unit", "setpoint", "IAE (unit s)", "peak |e|", "at min", "final e"),
                 tuple((l["signal"], l["unit"], f"{l['setpoint']:.6g}", f"{l['iae']:.4g}",
                        f"{l['peak_deviation']:.4g}", f"{l['peak_at_s'] / 60:.2f}", f"{l['final_error']:.3g}")
                       for l in loops))


def _latency_table(latencies: list[dict]) -> Table:
    return Table("detection latency per injected fault",
                 ("fault", "target", "injected at cycle", "detected as", "on loop", "latency, cycles"),
                 tuple((l["fault"], l["target"] or "", str(l["injected_cycle"]), l["detected_as"] or "not detected",
                        l["loop"] or "", "" if l["latency_cycles"] is None else str(l["latency_cycles"]))
                       for l in latencies))
