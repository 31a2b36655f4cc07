"""``fieldloop design pid``: discrete PI/PID loops as one coefficient file, for the boiler (its
shipped baseline tunings) or for any plant file (SIMC per paired loop, or given tunings)."""

from __future__ import annotations

from pathlib import Path

import click

from design.plants.boiler_pi import BASELINE, build_boiler_pid_document
from design.pid import PidTuning
from design.plant_model import PlantModelError
from design.simc import SimcError
from design.lti_emit import EmitError
from fieldloop.designs import design_pi, save_coefficients
from fieldloop.plant import load_plant
from fieldloop_cli.plant_options import plant_file_options
from protocol.coefficients import CoefficientError, dump_coefficients
from protocol.errors import ProtocolError


def _tunings(specs) -> dict[str, PidTuning]:
    tunings = {}
    for spec in specs:
        name, _, values = spec.partition(":")
        try:
            tunings[name] = PidTuning(*[float(v) for v in values.split(",")])
        except (TypeError, ValueError) as exc:
            raise click.BadParameter(f"{spec!r}: {exc}", param_hint="--loop") from exc
    return tunings


def _pairs(specs) -> dict[str, str]:
    pairs = {}
    for spec in specs:
        out, sep, inp = spec.partition(":")
        if not sep or not out or not inp:
            raise click.BadParameter(f"{spec!r}: expected OUTPUT:INPUT", param_hint="--pair")
        pairs[out] = inp
    return pairs


@click.command("pid")
@click.option("--plant", type=click.Choice(["boiler_header"]), default=None,
              help="The boiler (default when no --plant-file is given).")
@plant_file_options
@click.option("--pair", "pairs", multiple=True, metavar="OUTPUT:INPUT",
              help="--plant-file: pair a plant output with an input (repeat); default: the file's "
                   "subsystems, else the steady-state RGA.")
@click.option("--loop", "loops", multiple=True, metavar="NAME:KP,TI[,TD[,N]]",
              help="Tuning of one loop by name (Ti, Td in s; Ti=inf for no integral); repeat per loop. "
                   "Boiler: default the shipped baseline; plant file: the loop is the plant output's name.")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period, s (boiler: default 6; a plant file's own Ts is used).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
def design_pid(plant, plant_file, dbc, bindings, pairs, loops, Ts, output) -> None:
    """Discrete PI/PID loops as one state-space coefficient file: the boiler's, or one PI per
    paired loop of --plant-file, SIMC-tuned unless --loop names it."""
    if plant is not None and plant_file is not None:
        raise click.UsageError("give --plant or --plant-file, not both")
    tunings = _tunings(loops)
    if plant_file is None:
        if pairs or dbc or bindings:
            raise click.UsageError("--pair, --dbc and --bindings need --plant-file")
        _boiler(tunings, 6.0 if Ts is None else Ts, output)
        return
    if Ts is not None:
        raise click.UsageError("--ts: a plant file carries its own sample period (Ts)")
    try:
        plant = load_plant(plant_file, dbc, bindings)
        document = design_pi(plant, _pairs(pairs), tunings)
        digest = save_coefficients(document, output, plant).sha256
    except (PlantModelError, SimcError, EmitError, CoefficientError, ProtocolError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    d = document["metadata"]["design"]
    click.echo(f"wrote {output} (sha256 {digest[:16]}...); pairing ({d['pairing_from']}): "
               + ", ".join(f"{p['output']}<-{p['input']}" for p in d["pairing"])
               + f"; closed-loop spectral radius {d['checks']['closed_loop_spectral_radius']:.6f}")
    for name, loop in d["loops"].items():
        ti = loop["Ti"] if isinstance(loop["Ti"], str) else f"{loop['Ti']:.5g}"
        fopdt = loop["fopdt"]
        model = "" if fopdt is None else (f"; FOPDT k {fopdt['k']:.4g}, tau {fopdt['tau_s']:.4g} s, "
                                          f"theta {fopdt['theta_s']:.4g} s")
        click.echo(f"  {name}: Kp {loop['Kp']:.5g}, Ti {ti} s ({loop['tuned_by']}{model})")


def _boiler(tunings: dict[str, PidTuning], Ts: float, output: Path) -> None:
    unknown = set(tunings) - set(BASELINE)
    if unknown:
        raise click.BadParameter(f"unknown loop {sorted(unknown)[0]!r}; loops: {', '.join(BASELINE)}", param_hint="--loop")
    try:
        document = build_boiler_pid_document({**BASELINE, **tunings}, Ts)
    except ValueError as exc:
        raise click.ClickException(str(exc)) from exc
    digest = dump_coefficients(document, output)
    checks = document["metadata"]["design"]["checks"]
    click.echo(f"wrote {output} (sha256 {digest[:16]}...); closed-loop spectral radius "
               f"{checks['closed_loop_spectral_radius']:.6f} on the linearized plant")
