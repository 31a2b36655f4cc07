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
PI_OFFGAS_OUTPUT = Path("examples/multi_boiler_pi_offgas.json")
_PI_OUTPUTS = {"steam_flow": PI_OUTPUT, "none": PI_UB_OUTPUT, "offgas": PI_OFFGAS_OUTPUT}
MPC_OUTPUT = Path("examples/multi_boiler_mpc.json")


@click.command("multi-boiler-pi")
@click.option("--co-loops", type=click.Choice(sorted(_PI_OUTPUTS)), default="steam_flow", show_default=True,
              help="The CO firing loops: own steam flow (the baseline), one off-gas master for both (the "
                   "classical supervisory scheme) or none (COFiring left to the fuel-economy MPC).")
@click.option("--no-co-loops", is_flag=True, help="Same as --co-loops none.")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=TS, show_default=True,
              help="Sample period, s.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help=f"Default {PI_OUTPUT} ({PI_OFFGAS_OUTPUT} for offgas, {PI_UB_OUTPUT} for none).")
def design_multi_boiler_pi(co_loops: str, no_co_loops: bool, Ts: float, output: Path | None) -> None:
    """The multi-boiler header's PI sets as one coefficient file each."""
    if no_co_loops:
        co_loops = "none"
    if output is None:
        output = _PI_OUTPUTS[co_loops]
    try:
        document = build_multi_boiler_pi_document(Ts=Ts, co_loops=co_loops)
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
