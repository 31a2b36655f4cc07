"""``fieldloop dbc``: the wire contract (DBC) of a ``fieldloop.plant/2`` file."""

from __future__ import annotations

from pathlib import Path

import click

from protocol.plant_dbc import plant_contract, plant_dbc_text
from protocol.plant_file import PlantFileError, load_plant_description


@click.command("dbc")
@click.option("--plant-file", required=True, type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="A fieldloop.plant/2 JSON file.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The DBC file to write.")
def dbc(plant_file: Path, output: Path) -> None:
    """Write the DBC of a described plant: its sensor, actuator and feedback frames (E2E
    protected) and the runtime's own messages; prints where each plant signal travels."""
    try:
        desc = load_plant_description(plant_file)
        text = plant_dbc_text(desc)
    except PlantFileError as exc:
        raise click.ClickException(str(exc)) from exc
    try:
        output.write_text(text, encoding="ascii", newline="")  # cantools writes CRLF: keep it as is
    except OSError as exc:
        raise click.ClickException(f"cannot write {output}: {exc.strerror or exc}") from exc
    contract = plant_contract(desc)
    for signal, where in zip(desc.outputs, contract.sensors):
        click.echo(f"output {signal.name:<30} -> {where}")
    for signal, where, fb in zip(desc.inputs, contract.actuators, contract.feedback):
        click.echo(f"input  {signal.name:<30} <- {where}   (feedback {fb})")
    click.echo(f"wrote {output}")
