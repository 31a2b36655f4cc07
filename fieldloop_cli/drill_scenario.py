"""``fieldloop drill SCENARIO.toml``: run one failure drill and write its report and plot."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click


@click.command("scenario")
@click.argument("scenario_file", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("drill-out"),
              show_default=True, help="Directory for <name>.json, <name>.csv and <name>.png.")
@click.option("--no-plot", is_flag=True)
@click.option("--check", is_flag=True, help="Validate the drill (every key, type and name) and exit; nothing runs.")
@click.option("--report-html", "html_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Also write a self-contained HTML report (DIR/index.html: plots, checks, events, files).")
@click.option("--junit", "junit_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write JUnit XML: one test case per check, for CI.")
def drill_scenario(scenario_file, out_dir, no_plot, check, html_dir, junit_file) -> None:
    """Run a drill (drills/*.toml) in virtual time; exit 1 if any expectation fails. Every key,
    type and name in the file is checked before anything runs (--check: only that)."""
    from fieldloop.drill_file import DrillError, load_drill
    from fieldloop.drills import report, run_drill
    from protocol.database import load_database
    from simplant.callable_plant import PlantDynamicsError

    try:
        drill = load_drill(scenario_file)
        if check:
            click.echo(f"{scenario_file}: valid ({drill.name}: {drill.minutes:g} min, {len(drill.faults.windows)} "
                       f"faults, {len(drill.actions)} commands and deployments, {_criteria(drill.expect)} criteria)")
            return
        run = run_drill(drill, load_database())
    except (DrillError, PlantDynamicsError) as exc:
        raise click.ClickException(str(exc)) from exc
    rep = report(run)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = scenario_file.stem
    written = [out_dir / f"{stem}.json", out_dir / f"{stem}.csv"]
    written[0].write_text(json.dumps(rep.as_dict(), indent=2))
    run.log.write_csv(written[1])
    written += _reports(run, rep, out_dir / f"{stem}.png" if not no_plot else None, html_dir, junit_file)
    _print(rep)
    click.echo(f"{'PASS' if rep.passed else 'FAIL'}; wrote {', '.join(map(str, written))}")
    if not rep.passed:
        sys.exit(1)


def _criteria(expect: dict) -> int:
    return sum(len(v) for v in expect.values())


def _reports(run, rep, png: Path | None, html_dir: Path | None, junit_file: Path | None) -> list[Path]:
    from fieldloop.run_plots import save
    from fieldloop.run_report import drill_plot, drill_run_report

    written = []
    if png is not None:
        save(drill_plot(run, rep), png)
        written.append(png)
    if html_dir is not None or junit_file is not None:
        from fieldloop.html_report import write_html
        from fieldloop.junit import write_junit

        page = drill_run_report(run, rep)
        if html_dir is not None:
            written.append(write_html(page, html_dir))
        if junit_file is not None:
            written.append(write_junit([page], junit_file))
    return written


def _print(rep) -> None:
    click.echo(f"drill: {rep.name}")
    for e in rep.events:
        click.echo(f"  cycle {e['cycle']:>5}  t {e['t_s'] / 60:7.2f} min  {e['kind']:<13} "
                   f"{e['loop'] or '':<14} {e['detail']}")
    for lat in rep.detection_latency_cycles:
        got = "not detected" if lat["latency_cycles"] is None else \
            f"{lat['detected_as']} on {lat['loop']} after {lat['latency_cycles']} cycles"
        click.echo(f"  fault {lat['fault']} {lat['target'] or ''}: {got}")
    click.echo(f"  {'signal':<16}{'unit':<8}{'IAE':>12}{'peak |e|':>12}{'final e':>12}")
    for loop in rep.loops:
        click.echo(f"  {loop['signal']:<16}{loop['unit']:<8}{loop['iae']:>12.4g}{loop['peak_deviation']:>12.4g}"
                   f"{loop['final_error']:>12.3g}")
    for c in rep.checks:
        click.echo(f"  [{'PASS' if c.passed else 'FAIL'}] {c.sentence()}")


class DrillGroup(click.Group):
    """``fieldloop drill FILE.toml`` runs a failure drill; ``fieldloop drill timing ...`` and
    the other named drills stay subcommands. A first argument ending in ``.toml`` is a scenario
    file, never a subcommand name."""

    def resolve_command(self, ctx: click.Context, args: list[str]):
        if args and (args[0].endswith(".toml") or (args[0].startswith("-") and any(a.endswith(".toml") for a in args))):
            return "scenario", drill_scenario, args
        return super().resolve_command(ctx, args)


@click.group(cls=DrillGroup, context_settings={"ignore_unknown_options": True})
def drill() -> None:
    """Drills: failure drills from a scenario file (fieldloop drill drills/NAME.toml), and the
    timing drill of this machine (fieldloop drill timing)."""


def _register() -> None:
    from fieldloop_cli.drill import drill as named_drills
    from fieldloop_cli.drill_soak import soak

    for name, command in named_drills.commands.items():
        drill.add_command(command, name)
    drill.add_command(drill_scenario)
    drill.add_command(soak)


_register()
