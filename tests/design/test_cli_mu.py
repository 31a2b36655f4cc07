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


def test_design_mu_asks_for_the_sample_period_of_a_format_1_plant_file(tmp_path):
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(PLANTS / "unstable_2x2.json"),
                                      "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 2 and "--ts" in result.output and "Traceback" not in result.output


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


UNSTABLE = REPO / "tests" / "design" / "plants"


def test_design_mu_writes_a_loadable_file_for_an_unstable_plant_without_integral_action(tmp_path):
    from design.plant_model import load_plant
    from fieldloop.plant import wire
    from protocol.coefficients import CoefficientError, MarginalControllerWarning, load_coefficients

    plant = UNSTABLE / "unstable_3x3_first_order.json"
    out, report = tmp_path / "out.json", tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(plant), "--ts", "1", "--points", "30",
                                      "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    assert "no integral action" in result.output and "--accept-marginal" in result.output
    db = wire(load_plant(plant)[1])[0]
    with pytest.raises(CoefficientError, match="accept_marginal"):
        load_coefficients(out, db=db)  # unstable by design: only with the explicit override
    with pytest.warns(MarginalControllerWarning):
        coeffs = load_coefficients(out, db=db, accept_marginal=True)
    assert coeffs.Ts == 1.0 and coeffs.metadata["design"]["certificate"]["holds"]
    data = json.loads(report.read_text())
    assert data["emit"]["sha256"] == coeffs.sha256 and not data["integral_action"]["allowed"]
    for row in data["steady_state_offsets"]:
        units = row["for_a_setpoint_step_of_10_percent_of_range"]
        assert units["unit"] == "degC" and units["step"] == pytest.approx(16.0)
        assert units["offset_design_loop"] == pytest.approx(16.0 * row["offset_design_loop"])


def test_design_mu_takes_blocks_on_the_command_line(tmp_path):
    report = tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(UNSTABLE / "unstable_3x3_second_order.json"),
                                      "--ts", "1", "--points", "30", "--blocks", "1,2;3", "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert data["blocks"] == [[0, 1], [2]] and data["certificate"]["structure"] == [[2, "full"], [1, "full"]]
    assert data["certificate"]["holds"] and data["certificate"]["mu_upper_check"]["holds"]


def test_design_mu_names_a_bad_blocks_option(tmp_path):
    report = tmp_path / "r.json"
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(UNSTABLE / "unstable_3x3_second_order.json"),
                                      "--ts", "1", "--blocks", "1,2", "--report", str(report)])
    assert result.exit_code != 0 and "blocks" in result.output
    assert json.loads(report.read_text())["status"] == "error"
