"""``fieldloop design lmi`` on plant files: reports, exit status, errors naming the field."""

import json

import pytest
from click.testing import CliRunner

from fieldloop_cli.main import cli
from tests.conftest import REPO

PENDULA = REPO / "examples" / "plants" / "coupled_pendula.json"
REGION = "0.5,0.7071067811865476,6.3"
OBS_REGION = "2.5,0.7071067811865476,10"
REPORT_KEYS = {"method", "status", "alpha", "gamma", "closed_loop_eigenvalues", "iterations", "solver",
               "solve_time_s", "controller", "checks"}


def _run(args):
    return CliRunner().invoke(cli, ["design", "lmi", *args])


def test_observer_report_has_the_documented_keys_and_the_thesis_alpha(tmp_path):
    report = tmp_path / "r.json"
    result = _run(["--plant-file", str(PENDULA), "--method", "observer", "--region", REGION,
                   "--observer-region", OBS_REGION, "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert REPORT_KEYS <= set(data)
    assert data["status"] == "optimal"
    assert data["alpha"] == pytest.approx([0.581, 0.581], abs=5e-4)
    assert all(len(pair) == 2 for pair in data["closed_loop_eigenvalues"])
    assert data["checks"]["lmi_max_eigenvalue"] < 0


def test_an_infeasible_problem_exits_non_zero_and_reports_infeasible(tmp_path):
    plant = json.loads(PENDULA.read_text())
    plant["B"] = [[0, 0], [0, 0], [0, 0], [0, 0]]  # no input reaches the unstable pendula
    path = tmp_path / "p.json"
    path.write_text(json.dumps(plant))
    report = tmp_path / "r.json"
    result = _run(["--plant-file", str(path), "--method", "static-sf", "--report", str(report)])
    assert result.exit_code != 0
    data = json.loads(report.read_text())
    assert data["status"] == "infeasible"
    assert data["controller"] == {}


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda p: p.update(A=[[0, 1, 0], [1, 0, 0]]), "$.A"),
        (lambda p: p.update(B=[[0, 0], [1, 0], [0, 1]]), "$.B"),
        (lambda p: p.update(structure=[[1, 0], [0, 1], [1, 1]]), "$.structure"),
    ],
)
def test_a_bad_plant_file_is_refused_naming_the_field(tmp_path, edit, field):
    plant = json.loads(PENDULA.read_text())
    edit(plant)
    path = tmp_path / "p.json"
    path.write_text(json.dumps(plant))
    result = _run(["--plant-file", str(path), "--method", "dof", "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0
    assert field in result.output


def test_a_format_1_plant_file_cannot_emit_a_coefficient_file(tmp_path):
    # Format 1 has no signal ranges or operating point: report only, and the refusal says how on.
    result = _run(["--plant-file", str(PENDULA), "--method", "dof", "--region", REGION,
                   "--report", str(tmp_path / "r.json"), "-o", str(tmp_path / "c.json")])
    assert result.exit_code != 0
    assert "fieldloop.plant/1" in result.output and "fieldloop.plant/2" in result.output
    assert not (tmp_path / "c.json").exists()


def test_overlapping_on_example_3_1_converges_with_the_mask_respected(tmp_path):
    report = tmp_path / "r.json"
    result = _run(["--plant-file", str(REPO / "examples" / "plants" / "example_3_1.json"),
                   "--method", "overlapping", "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert data["status"] == "converged"
    K = data["controller"]["K"]
    assert K[0][2] == 0.0 and K[1][0] == 0.0
    assert max(re for re, _ in data["closed_loop_eigenvalues"]) < 0
    assert "LMI iterations" in result.stderr and "LMI iterations" not in result.stdout  # the progress bar
    assert "converged after" in result.stdout  # the final summary line


def test_overlapping_takes_a_pole_region_and_reports_its_check(tmp_path):
    report = tmp_path / "r.json"
    result = _run(["--plant-file", str(REPO / "examples" / "plants" / "example_3_1.json"),
                   "--method", "overlapping", "--region", "0.5,-,-", "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert data["checks"]["eigenvalues_in_region"] and data["checks"]["region_residual"] < 0
    assert max(re for re, _ in data["closed_loop_eigenvalues"]) < -0.5


def test_dof_refuses_a_structure_it_cannot_realize_naming_the_field(tmp_path):
    result = _run(["--plant-file", str(REPO / "examples" / "plants" / "example_3_1.json"),
                   "--method", "dof", "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0
    assert "structure:" in result.output


@pytest.mark.parametrize("args, text", [
    (["--plant-file", str(PENDULA), "--method", "dof", "--recipe", "boiler"], "--recipe boiler"),
    (["--plant", "boiler_header", "--method", "observer", "--recipe", "boiler"], "--recipe boiler"),
    (["--plant", "boiler_header", "--method", "dof", "--recipe", "boiler", "--region", "0.1,0.5,1"], "one region per loop"),
    (["--plant", "boiler_header", "--method", "dof", "--structure", "10;2"], "0/1 digits"),
    (["--plant", "boiler_header", "--method", "structured-hinf"], "$.disturbance"),
    (["--plant", "boiler_header", "--method", "structured-hinf", "--recipe", "boiler", "--region", "0.1,0.5,1"],
     "no --region"),
])
def test_bad_recipe_and_structure_options_are_refused(tmp_path, args, text):
    result = _run([*args, "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0
    assert text in result.output


def test_the_boiler_recipe_writes_a_file_the_loader_accepts(tmp_path, db):
    from protocol.coefficients import load_coefficients

    out, report = tmp_path / "c.json", tmp_path / "r.json"
    result = _run(["--plant", "boiler_header", "--method", "dof", "--recipe", "boiler", "--structure", "100;011;001",
                   "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert data["status"] == "optimal" and data["emit"]["status"] == "written"
    assert data["real_checks"]["lmi_max_eigenvalue_from_real_controller"] < 0
    assert data["emit"]["discrete_closed_loop_spectral_radius"] < 1
    assert load_coefficients(out, db=db).metadata["method"] == "lmi-dof-overlapping"


def test_the_structured_hinf_recipe_reports_its_bound_and_writes_a_loadable_file(tmp_path, db):
    from protocol.coefficients import load_coefficients

    out, report = tmp_path / "c.json", tmp_path / "r.json"
    result = _run(["--plant", "boiler_header", "--method", "structured-hinf", "--recipe", "boiler",
                   "--max-iterations", "5", "-o", str(out), "--report", str(report)])
    assert result.exit_code == 0, result.output
    assert "LMI iterations" in result.stderr  # the progress bar
    data = json.loads(report.read_text())
    assert data["status"] == "iteration_limit" and data["iterations"] == 5  # a short run, on purpose
    assert data["emit"]["status"] == "written"
    assert data["hinf"] <= data["gamma"] == min(data["history"]) < data["baseline_hinf"]
    assert load_coefficients(out, db=db).metadata["method"] == "hinf-pi"


def test_max_iterations_is_refused_where_nothing_iterates(tmp_path):
    result = _run(["--plant", "boiler_header", "--method", "dof", "--recipe", "boiler", "--max-iterations", "5",
                   "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0 and "does not iterate" in result.output


def test_structured_hinf_on_a_plant_file_uses_its_cross_channel_against_the_disturbance(tmp_path):
    report = tmp_path / "r.json"
    result = _run(["--plant-file", str(REPO / "examples" / "plants" / "disturbance_path_2x2.json"),
                   "--method", "structured-hinf", "--region", "0.5,-,-", "--gain-bound", "5",
                   "--max-iterations", "20", "--report", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert data["status"] in ("converged", "certified")
    K = data["controller"]["K"]
    assert K[0][1] == 0 and K[1][0] < -0.5  # input 2 works against measurement 1's path into x2
    assert data["checks"]["hinf_hamiltonian"] <= data["checks"]["hinf_bound"] < 0.01 * data["checks"]["start_hinf"]
    assert max(abs(v) for row in K for v in row) <= 5 * (1 + 1e-6)


@pytest.mark.parametrize("args, text", [
    (["--method", "structured-hinf", "--region", "0.5,0.7,-"], "decay rate only"),
    (["--method", "dof", "--gain-bound", "5"], "--gain-bound applies"),
])
def test_structured_hinf_options_are_checked(tmp_path, args, text):
    result = _run(["--plant-file", str(REPO / "examples" / "plants" / "disturbance_path_2x2.json"), *args,
                   "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0
    assert text in result.output
