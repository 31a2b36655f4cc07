"""``fieldloop hil --plant-file P``: the main job for your own plant (parse, call, print)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from design.plant_model import PlantModelError
from fieldloop.hil import BusConfig, BusOpenError, RunConfig
from fieldloop.plant import load_plant
from fieldloop_cli.hil_output import print_table, write_reports
from fieldloop_cli.progress import progress
from fieldloop.plant_hil import SetpointStep, run_hil
from protocol.coefficients import CoefficientError
from protocol.database import resolve_signal
from protocol.errors import ProtocolError
from runtime.slot import CoefficientSlot
from simplant.callable_plant import PlantDynamicsError
from simplant.plant_scenario import InputStep


def parse_timed(spec: str, option: str) -> tuple[str, float, float]:
    """``NAME:DELTA@MIN`` as (name, delta, minute)."""
    name, _, rest = spec.partition(":")
    delta, _, minute = rest.partition("@")
    try:
        return name, float(delta), float(minute)
    except ValueError:
        raise click.BadParameter(f"{spec!r}: expected NAME:DELTA@MIN", param_hint=option) from None


def hil_plant(plant_file: Path, coeffs_path: Path | None, dbc, bindings, steps, disturbances, minutes, bus: BusConfig,
              run: RunConfig, out_dir: Path, no_plot: bool, html_dir: Path | None, as_json: bool,
              accept_marginal: bool = False) -> None:
    if coeffs_path is None:
        raise click.UsageError("--plant-file needs --coeffs (e.g. from fieldloop design pid --plant-file)")
    try:
        plant = load_plant(plant_file, dbc, bindings)
        coeffs = CoefficientSlot(plant.db, accept_marginal=accept_marginal).load(coeffs_path)
    except (PlantModelError, CoefficientError, ProtocolError, ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc
    desc = plant.desc
    inputs = [s.name for s in desc.inputs]
    for name, _, _ in disturbances:
        if name not in inputs:
            raise click.BadParameter(f"{name!r}: not a plant input; inputs: {', '.join(inputs)}",
                                     param_hint="--disturbance")
    schedule = tuple(SetpointStep(n, d, m) for n, d, m in steps) or None
    loads = tuple(InputStep(60.0 * m, n, d) for n, d, m in disturbances)
    run = dataclasses.replace(run, capture=(str(out_dir / "bus.asc"), str(out_dir / "bus.log")))
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with progress("HIL cycles", enabled=not as_json) as report_progress:
            result = run_hil(plant, coeffs, schedule, loads, minutes, bus,
                             dataclasses.replace(run, progress=report_progress))
    except (BusOpenError, ProtocolError, ValueError, PlantDynamicsError) as exc:
        raise click.ClickException(str(exc)) from exc
    result.log.write_csv(out_dir / "cycles.csv")
    write_reports(result.report, result.log, plant.db, coeffs, coeffs_path, desc.name,
                  None if no_plot else out_dir / "hil.png", html_dir)
    if as_json:
        click.echo(json.dumps({**result.report.as_dict(), "plant": desc.name,
                               "steps": [dataclasses.asdict(f) for f in result.steps]}))
        return
    print_table(result.report, [resolve_signal(plant.db, b.signal).unit or "1" for b in coeffs.inputs], out_dir, no_plot)
    for f in result.steps:
        if f.refused:
            click.echo(f"step {f.output} {f.delta:+.4g} at minute {f.minute:g}: {f.refused}")
            continue
        click.echo(f"step {f.output} {f.delta:+.4g} at minute {f.minute:g}: error before the next event "
                   f"{f.settle_error:.3g} ({'settled' if f.settled else 'NOT settled'} within 2 % of the step)")
