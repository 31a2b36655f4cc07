"""``fieldloop import plant``: a ``fieldloop.plant/2`` file from another tool's model."""

from __future__ import annotations

import warnings
from pathlib import Path

import click

from design.plant_import import DefaultedFieldsWarning, PlantImportError, from_mat
from protocol.plant_file import PlantFileError, dump_plant_description


@click.group("import")
def import_group() -> None:
    """Import models from other tools."""


@import_group.command("plant")
@click.argument("model", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The fieldloop.plant/2 file to write.")
@click.option("--name", default=None, help="Plant name [default: the .mat variable 'name', else the file name].")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period, s (required for a continuous model; must match a discrete one's).")
def plant(model: Path, output: Path, name: str | None, Ts: float | None) -> None:
    """Read MODEL, a MATLAB .mat file (A, B, C and optionally D, Ts, InputName, OutputName,
    StateName, InputUnit, OutputUnit, u0, y0, x0, umin, umax, ymin, ymax, InputDelay,
    OutputDelay, name), and write it as a plant file; prints what was defaulted."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DefaultedFieldsWarning)
        try:
            desc = from_mat(model, name=name, Ts=Ts)
        except (PlantImportError, PlantFileError) as exc:
            raise click.ClickException(str(exc)) from exc
    for warning in caught:
        click.echo(f"warning: {warning.message}", err=True)
    try:
        dump_plant_description(desc, output)
    except OSError as exc:
        raise click.ClickException(f"cannot write {output}: {exc.strerror or exc}") from exc
    click.echo(f"wrote {output}: {desc.time}, {len(desc.state_names)} states, "
               f"{len(desc.inputs)} inputs, {len(desc.outputs)} outputs, Ts {desc.Ts:g} s")
