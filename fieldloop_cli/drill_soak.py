"""``fieldloop drill soak``: hours of random load steps, faults, switches and deployments on the
boiler in virtual time (fieldloop/soak.py holds the drill; this parses, calls and prints)."""

from __future__ import annotations

import json
import sys

import click


@click.command("soak")
@click.option("--plant-hours", type=click.FloatRange(min=1.0, max=24.0 * 30), default=24.0, show_default=True,
              help="Plant time to run (virtual: a day takes about a minute here).")
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True,
              help="Seed of the timeline (the same seed gives the same soak).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
def soak(plant_hours, seed, as_json) -> None:
    """Run the soak; exit 1 unless every fault was detected, the heap stayed flat and the drum
    stayed in its band."""
    from fieldloop.drill_file import DrillError
    from fieldloop.soak import DETECTION_CYCLES, HEAP_BYTES_PER_CYCLE, run_soak
    from protocol.database import load_database

    try:
        rep = run_soak(plant_hours, seed, load_database())
    except DrillError as exc:
        raise click.ClickException(str(exc)) from exc
    if as_json:
        click.echo(json.dumps({"seed": rep.seed, "plant_hours": rep.plant_hours, "cycles": rep.cycles,
                               "actions": rep.actions, "passed": rep.passed,
                               "heap_growth_bytes_per_cycle": rep.heap_growth_bytes_per_cycle,
                               "faults": [vars(f) for f in rep.faults],
                               "checks": [c.as_dict() for c in rep.drill.checks]}))
    else:
        click.echo(f"soak: {plant_hours:g} plant hours, seed {seed}, {rep.cycles} cycles; "
                   + ", ".join(f"{n} {kind}" for kind, n in rep.actions.items()))
        for f in rep.faults:
            got = (f"detected after {f.detected_after_cycles} cycles" if f.passed
                   else f"NOT detected within {DETECTION_CYCLES} cycles")
            click.echo(f"  [{'PASS' if f.passed else 'FAIL'}] {f.kind} {f.target or ''} at {f.start_min:.1f} min: "
                       f"{f.expected} on {f.loop or 'any loop'} {got}")
        heap_ok = rep.heap_growth_bytes_per_cycle < HEAP_BYTES_PER_CYCLE
        click.echo(f"  [{'PASS' if heap_ok else 'FAIL'}] heap growth over the second half: "
                   f"{rep.heap_growth_bytes_per_cycle:.0f} B per cycle (bound < {HEAP_BYTES_PER_CYCLE})")
        for c in rep.drill.checks:
            click.echo(f"  [{'PASS' if c.passed else 'FAIL'}] {c.sentence()}")
        click.echo("PASS" if rep.passed else "FAIL")
    if not rep.passed:
        sys.exit(1)
