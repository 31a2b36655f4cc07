"""The command line starts fast: `fieldloop --help` lists every command without importing any
of them (no numpy, cantools, scipy or cvxpy), and the listed help is each command's own."""

import subprocess
import sys

import click
import pytest

from fieldloop_cli.main import cli, design

GROUPS = [cli, design]
HEAVY = ("numpy", "cantools", "scipy", "cvxpy", "matplotlib", "zenoh")


@pytest.mark.parametrize("group", GROUPS, ids=lambda g: g.name)
def test_the_listed_help_of_each_lazy_command_is_its_own(group):
    ctx = click.Context(group)
    for name, (_, listed) in group.lazy.items():
        command = group.get_command(ctx, name)
        for limit in (45, 60, 80):
            shown = click.Command(name, help=listed).get_short_help_str(limit)
            assert shown == command.get_short_help_str(limit), name


@pytest.mark.parametrize("args", [["--help"], ["design", "--help"]], ids=" ".join)
def test_help_imports_no_heavy_library(args):
    code = ("import sys\nfrom fieldloop_cli.main import cli\ntry:\n    cli(%r)\nexcept SystemExit:\n    pass\n"
            "print('imported:', ','.join(m for m in %r if m in sys.modules))" % (args, HEAVY))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[-1] == "imported: ", result.stdout.splitlines()[-1]
