"""``fieldloop compare``: a table per loop keyed by the bound DBC signal, rows named by file,
or by path where two files share a name, and an overlay plot of every loop."""

import shutil
from pathlib import Path

from click.testing import CliRunner

from fieldloop.compare import labels
from fieldloop_cli.main import cli
from tests.conftest import REPO


def test_files_with_distinct_names_are_labelled_by_name():
    assert labels([Path("x/boiler_pi.json"), Path("y/boiler_dof.json")]) == ["boiler_pi.json", "boiler_dof.json"]


def test_files_sharing_a_name_are_labelled_by_their_paths(tmp_path):
    a, b = tmp_path / "old" / "boiler.json", tmp_path / "new" / "boiler.json"
    assert labels([a, b]) == ["old/boiler.json", "new/boiler.json"]


def test_compare_prints_a_table_per_loop_with_units_and_writes_the_overlay(tmp_path):
    for folder, name in (("a", "boiler_pi.json"), ("b", "boiler_dof.json")):
        (tmp_path / folder).mkdir()
        shutil.copy(REPO / "examples" / name, tmp_path / folder / "controller.json")
    result = CliRunner().invoke(cli, ["compare", str(tmp_path / "a" / "controller.json"),
                                      str(tmp_path / "b" / "controller.json"), "--minutes", "4",
                                      "--load-step-at", "1", "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    for heading in ("### DrumLevel (m)", "### HeaderPressure (MPa)", "### SteamTemp (degC)"):
        assert heading in result.output
    assert result.output.count("| a/controller.json | pid |") == 3
    assert result.output.count("| b/controller.json | lmi-dof |") == 3
    assert "| a/controller.json | 0 | 0 |" in result.output  # supervision: fallback cycles, integrity errors
    assert (tmp_path / "out" / "compare.png").stat().st_size > 10_000
