"""The options every command that takes your own plant shares: the plant file, and a user DBC
with its binding map instead of the generated contract."""

from __future__ import annotations

from pathlib import Path

import click

PLANT_FILE_OPTIONS = (
    click.option("--plant-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
                 help="Your own plant (fieldloop.plant/2) and its generated wire contract; a relative path is "
                      "also looked up in the shipped folders (examples/plants/wood_berry.json)."),
    click.option("--dbc", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
                 help="Your own DBC instead (with --plant-file, also --bindings)."),
    click.option("--bindings", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
                 help="With --plant-file and --dbc: where each plant signal travels on that DBC (docs/api.md)."),
)


def plant_file_options(fn):
    """Decorate a click command with :data:`PLANT_FILE_OPTIONS` (parameters plant_file, dbc, bindings)."""
    for option in reversed(PLANT_FILE_OPTIONS):
        fn = option(fn)
    return fn


def contract_options(fn):
    """Only ``--dbc`` and ``--bindings``, for commands with a ``--plant-file`` of their own."""
    for option in reversed(PLANT_FILE_OPTIONS[1:]):
        fn = option(fn)
    return fn
