"""``fieldloop hil --report-html DIR``: one page a reviewer can open from disk, naming the
coefficient file, its hash and the per-loop figures the terminal table shows."""

import json

from click.testing import CliRunner

from fieldloop_cli.main import cli
from tests.chromium import render
from tests.conftest import REPO

PI = REPO / "examples" / "boiler_pi.json"


def test_hil_writes_a_self_contained_page_with_the_file_its_hash_and_the_loops(tmp_path):
    result = CliRunner().invoke(cli, ["hil", "--coeffs", str(PI), "--minutes", "8", "--load-step-at", "2",
                                      "--out", str(tmp_path), "--report-html", str(tmp_path / "report"), "--json"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.stdout)
    with render(tmp_path / "report" / "index.html") as shown:
        assert shown.problems == []
        text = shown.page.locator("body").inner_text()
        assert "boiler_pi.json" in shown.page.locator("h1").inner_text()
        assert figures["coeffs_sha256"] in text
        for loop in figures["loops"]:
            assert loop["name"] in text
        assert shown.page.locator("figure svg").count() == 1
