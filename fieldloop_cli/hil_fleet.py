"""``fieldloop hil --scenario fleet``: many boilers as plant and runtime processes on Zenoh
(fieldloop/fleet.py runs them; this calls it and prints its table)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import click


def hil_fleet(boilers: int, runtimes: int, plant_processes: int | None, kill_runtime: int | None, minutes: float,
              coeffs_path: str | None, load_step: tuple[float, float], out_dir: Path, as_json: bool) -> None:
    """Run the fleet, print its table (or the report as JSON); exit 1 when a boiler whose runtime
    lived differs from one boiler's figures, or a process or port outlived the run."""
    from fieldloop.fleet import TOLERANCE, format_fleet_table, run_fleet

    try:
        report = run_fleet(boilers, runtimes, minutes=minutes, plant_processes=plant_processes,
                           out_dir=out_dir / "fleet", coeffs=Path(coeffs_path) if coeffs_path else None,
                           kill_runtime=kill_runtime, load_step=load_step)
    except (ValueError, RuntimeError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(json.dumps(asdict(report), default=str) if as_json else format_fleet_table(report))
    if report.max_relative_deviation() > TOLERANCE or report.leftover_children or report.leftover_ports:
        raise SystemExit(1)
