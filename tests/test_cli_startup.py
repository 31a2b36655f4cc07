"""The command line starts fast: `fieldloop --help` lists every command without importing any
of them (no numpy, cantools, scipy or cvxpy), and the listed help is each command's own; the
main job imports only what it runs (no design tools, no plotting without a plot, no terminal
library beyond click)."""

import subprocess
import sys

import click
import pytest

from fieldloop_cli.main import cli, design
from tests.conftest import free_port

GROUPS = [cli, design]
HEAVY = ("numpy", "cantools", "scipy", "cvxpy", "matplotlib", "zenoh")
# What `fieldloop hil --no-plot --zenoh off` does not run: the design tools and their solvers,
# the plots, rich (the monitor's), and the Zenoh link with its TLS identities (the link itself needs no
# certificate library: protocol.bench_identity).
NOT_IN_HIL = ("design", "scipy", "cvxpy", "matplotlib", "rich", "zenoh", "cryptography")


def _imported_after(args: list[str], modules: tuple[str, ...]) -> str:
    """The line a child process prints after running ``fieldloop ARGS`` (which must succeed):
    which of ``modules`` it imported."""
    code = ("import sys\nfrom fieldloop_cli.main import cli\nstatus = 0\ntry:\n    cli(%r)\n"
            "except SystemExit as exit:\n    status = exit.code or 0\n"
            "print('imported:', ','.join(m for m in %r if m in sys.modules))\nsys.exit(status)" % (args, modules))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()[-1]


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
    assert _imported_after(args, HEAVY) == "imported: "


def test_the_main_job_without_a_plot_imports_no_design_tool_plot_or_rich(tmp_path):
    args = ["hil", "--no-plot", "--minutes", "0.1", "--zenoh", "off", "--out", str(tmp_path)]
    assert _imported_after(args, NOT_IN_HIL) == "imported: "
    assert (tmp_path / "cycles.csv").exists()  # it ran


def test_the_main_job_with_its_zenoh_peer_imports_no_certificate_library(tmp_path):
    port = free_port()
    args = ["hil", "--no-plot", "--minutes", "0.1", "--zenoh", f"tcp/127.0.0.1:{port}", "--out", str(tmp_path)]
    assert _imported_after(args, ("cryptography", "design", "scipy", "matplotlib")) == "imported: "
    assert (tmp_path / "cycles.csv").exists()  # it ran
