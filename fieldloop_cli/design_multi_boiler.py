"""``fieldloop design multi-boiler-pi`` and ``multi-boiler-mpc``: the multi-boiler header's PI
baseline (:mod:`design.plants.multi_boiler_pi`) and the fuel-economy MPC designed against a PI set
(:mod:`design.plants.multi_boiler_mpc`), as coefficient files bound to multi_boiler.dbc."""

from __future__ import annotations

from pathlib import Path

import click

from design.plants.multi_boiler_mpc import emit
from design.plants.multi_boiler_pi import TS, build_multi_boiler_pi_document
from protocol.coefficients import dump_coefficients
from protocol.errors import ProtocolError

PI_OUTPUT = Path("examples/multi_boiler_pi.json")
PI_UB_OUTPUT = Path("examples/multi_boiler_pi_ub.json")
MPC_OUTPUT = Path("examples/multi_boiler_mpc.json")


@click.command("multi-boiler-pi")
@click.option("--no-co-loops", is_flag=True,
              help="Leave out the CO steam-flow loops and the COFiring outputs (the fuel-economy MPC case).")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=TS, show_default=True,
              help="Sample period, s.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help=f"Default {PI_OUTPUT} ({PI_UB_OUTPUT} with --no-co-loops).")
def design_multi_boiler_pi(no_co_loops: bool, Ts: float, output: Path | None) -> None:
    """The multi-boiler header's PI baseline as one coefficient file."""
    if output is None:
        output = PI_UB_OUTPUT if no_co_loops else PI_OUTPUT
    try:
        document = build_multi_boiler_pi_document(Ts=Ts, co_steam_flow=not no_co_loops)
        digest = dump_coefficients(document, output)
    except (ProtocolError, ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"wrote {output} (sha256 {digest})")


@click.command("multi-boiler-mpc")
@click.option("--pi", "pi_path", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=PI_UB_OUTPUT, show_default=True, help="The PI set the MPC runs with.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=MPC_OUTPUT,
              show_default=True)
def design_multi_boiler_mpc(pi_path: Path, output: Path) -> None:
    """The fuel-economy scenario's Laguerre MPC (CO firing-rate master), designed against a PI set."""
    try:
        digest = emit(pi_path, output)
    except (ProtocolError, ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"wrote {output} (sha256 {digest})")
