"""How ``fieldloop hil`` shows a run: the table on the terminal, the PNG and the HTML report."""

from __future__ import annotations

import sys
from pathlib import Path

import click


def write_reports(report, log, db, coeffs, path: Path, subject: str, png: Path | None, html_dir: Path | None) -> None:
    """The run's PNG and HTML report (either may be None: not written)."""
    if png is None and html_dir is None:
        return
    from fieldloop.run_plots import save
    from fieldloop.run_report import hil_plot, hil_run_report

    if png is not None:
        save(hil_plot(report, log, db, coeffs, subject, path.name), png)
    if html_dir is not None:
        from fieldloop.html_report import write_html

        source = "fieldloop hil " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["hil"] else "fieldloop hil"
        page = write_html(hil_run_report(report, log, db, coeffs, path, subject, source), html_dir)
        click.echo(f"report: {page}", err=True)


def print_table(report, units: list[str], out_dir: Path, no_plot: bool) -> None:
    """An in-process run (a :class:`fieldloop.hil.HilReport`)."""
    _loops([(l.name, unit, l.setpoint, l.iae, l.max_abs_error, l.final_error) for l, unit in zip(report.loops, units)])
    _run(report.cycles, report.overruns, report.skipped_deadlines, report.integrity_errors, report.frames_tx,
         report.frames_rx, report.clock, (report.lateness_p50_s, report.lateness_p99_s, report.lateness_max_s),
         report.coeffs_sha256)
    click.echo(f"fallback cycles {report.fallback_cycles}")
    changes = [e for e in report.events if e["kind"] in ("deploy", "switch", "rollback", "rejected")]
    for e in changes:
        click.echo(f"{e['kind']} at {e['t_s'] / 60.0:.2f} min: {e['detail']}")
    if changes:
        click.echo("controllers at the end: " + ", ".join(f"{c['name']} ({c['kind']}, sha256 {c['sha256'][:12]})"
                                                          for c in report.controllers))
    speed = report.plant_time_s / report.wall_time_s if report.wall_time_s > 0 else float("inf")
    click.echo(f"plant time {report.plant_time_s:.0f} s   wall time {report.wall_time_s:.3f} s   ({speed:.0f}x real time)")
    click.echo(f"wrote {out_dir / 'cycles.csv'}, {out_dir / 'bus.asc'}, {out_dir / 'bus.log'}"
               + ("" if no_plot else f" and {out_dir / 'hil.png'}"))


def print_bench(report: dict, out_dir: Path) -> None:
    """A process bench (fieldloop.process_bench's report), in the in-process run's format."""
    click.echo(f"processes: CAN {report['channel']}, Zenoh {report['zenoh']}, bench {report['bench']}")
    _loops([(l["signal"], l.get("unit", ""), l.get("setpoint", float("nan")), l["iae"], l["peak_deviation"],
             l["final_error"]) for l in report.get("loops", [])])
    counters = report.get("counters", {})
    nan = float("nan")
    _run(report.get("cycles", 0), report.get("overruns", 0), report.get("skipped_deadlines", 0),
         counters.get("integrity_errors", 0), counters.get("frames_tx", 0), counters.get("frames_rx", 0), "wall",
         (report.get("lateness_p50_s", nan), report.get("lateness_p99_s", nan), report.get("lateness_max_s", nan)),
         report.get("coeffs_sha256", "?"))
    click.echo(f"runtime exit {report['runtime_exit']}   cleanup: children left {report['cleanup']['alive_children']}, "
               f"ports bound {report['cleanup']['bound_ports']}")
    click.echo(f"wrote logs and reports in {out_dir}")


def _loops(rows: list[tuple[str, str, float, float, float, float]]) -> None:
    click.echo(f"{'loop':<20} {'unit':<6} {'setpoint':>10} {'IAE (unit s)':>13} {'max |e|':>10} {'final e':>11}")
    for name, unit, setpoint, iae, max_e, final in rows:
        click.echo(f"{name:<20} {unit or '1':<6} {setpoint:>10.4g} {iae:>13.5g} {max_e:>10.4g} {final:>11.3e}")
    click.echo("")


def _run(cycles, overruns, skipped, integrity, tx, rx, clock: str, lateness: tuple[float, float, float],
         sha256: str) -> None:
    click.echo(f"cycles {cycles}   overruns {overruns} (skipped {skipped})   integrity errors {integrity}")
    click.echo(f"frames tx {tx}   rx {rx}")
    if clock == "wall":
        p50, p99, worst = (1e6 * v for v in lateness)
        click.echo(f"lateness p50 {p50:.0f} us   p99 {p99:.0f} us   max {worst:.0f} us")
    click.echo(f"coefficients sha256 {sha256}")
