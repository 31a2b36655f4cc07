"""``fieldloop design mu`` and ``fieldloop analyze interaction`` on plant files."""

import pytest
import json

from click.testing import CliRunner

from fieldloop_cli.main import cli
from tests.conftest import REPO

PLANTS = REPO / "examples" / "plants"


@pytest.mark.slow
def test_design_mu_on_a_plant_file_certifies_and_writes_the_report(tmp_path):
    report = tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(PLANTS / "unstable_2x2.json"),
                                      "--ts", "1", "--points", "50", "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert data["status"] == "certified"
    assert data["certificate"]["holds"] and data["certificate"]["min_cH_minus_sigma_max_Htilde"] > 0
    assert data["approximation"]["unstable_poles_plant"] == data["approximation"]["unstable_poles_approximation"] == 1


def test_design_mu_refuses_a_coefficient_file_for_a_format_1_plant_file(tmp_path):
    report = tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(PLANTS / "stable_3x3.json"),
                                      "-o", str(tmp_path / "c.json"), "--report", str(report)])
    assert result.exit_code != 0
    assert "fieldloop.plant/1" in result.output and "fieldloop.plant/2" in result.output
    assert json.loads(report.read_text())["status"] == "error"


def test_design_mu_names_the_field_of_a_bad_plant_file(tmp_path):
    bad = json.loads((PLANTS / "stable_3x3.json").read_text())
    bad["B"] = bad["B"][:-1]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(path), "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0 and "$.B" in result.output


def test_analyze_interaction_prints_the_measures_and_writes_the_plot(tmp_path):
    result = CliRunner().invoke(cli, ["analyze", "interaction", "--plant-file", str(PLANTS / "wood_berry_no_delay.json"),
                                      "--points", "30", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "DIC: mu(E(0)) = 0.7088 (passed)" in result.output
    assert "RGA(0) diagonal: 2.009, 2.009" in result.output
    png = (tmp_path / "interaction.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "interaction.json").read_text())["dic"]["passed"] is True


def test_design_mu_needs_exactly_one_plant(tmp_path):
    result = CliRunner().invoke(cli, ["design", "mu", "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0 and "exactly one" in result.output


def test_design_mu_on_the_boiler_writes_a_loadable_certified_file(tmp_path, db):
    from protocol.coefficients import load_coefficients

    out, report = tmp_path / "mu.json", tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant", "boiler_header", "--points", "40",
                                      "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    coeffs = load_coefficients(out, db=db)
    assert coeffs.Ts == 6.0 and coeffs.metadata["design"]["certificate"]["holds"]
    assert json.loads(report.read_text())["emit"]["sha256"] == coeffs.sha256


def test_design_mu_centralized_writes_the_comparison_controller(tmp_path, db):
    from protocol.coefficients import load_coefficients

    out = tmp_path / "c.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant", "boiler_header", "--centralized",
                                      "-o", str(out), "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    assert load_coefficients(out, db=db).metadata["method"] == "lqg-centralized"
