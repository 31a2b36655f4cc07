"""Your own plant, end to end, as a new user runs it: a plant file written here (not one of the
repo's), its generated wire contract, a PI by SIMC and an LMI dof design with integral action,
and HIL over a virtual CAN bus with a setpoint step on each output in turn. What must hold:
no integrity error, no fallback, and every loop settled within 2 % of its step before the next
one (and at the end)."""

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from fieldloop_cli.main import cli
from tests.own_plant import mixing

SETTLED = 0.02  # of the step
# Where each plant signal travels on the generated DBC, written as a user's binding map.
BINDING_MAP = {"sensors": {"Level1": "PlantSensors1.Level1", "Level2": "PlantSensors1.Level2"},
               "actuators": {"Pump1": "PlantActuators1.Pump1", "Pump2": "PlantActuators1.Pump2"},
               "feedback": {"Pump1": "PlantActuatorFeedback1.Pump1Fb", "Pump2": "PlantActuatorFeedback1.Pump2Fb"},
               "heartbeat": "Heartbeat_Plant", "sync": "Sync"}


def linear_plant_document() -> dict:
    """The mixing plant's linearization as a format-2 file: deviation variables about its
    operating point, with the ranges a bus needs."""
    return {
        "format": "fieldloop.plant/2", "name": "mixing_2x2", "Ts": 2.0, "time": "continuous",
        "A": mixing.A.tolist(), "B": mixing.B.tolist(), "C": np.eye(2).tolist(), "D": np.zeros((2, 2)).tolist(),
        "inputs": [{"name": "Pump1", "unit": "L/s", "min": 0.0, "max": 10.0, "u0": float(mixing.U0[0])},
                   {"name": "Pump2", "unit": "L/s", "min": 0.0, "max": 10.0, "u0": float(mixing.U0[1])}],
        "outputs": [{"name": "Level1", "unit": "m", "min": 0.0, "max": 50.0, "y0": float(mixing.X0[0])},
                    {"name": "Level2", "unit": "m", "min": 0.0, "max": 50.0, "y0": float(mixing.X0[1])}],
    }


def callable_plant_document() -> dict:
    doc = linear_plant_document()
    for key in ("time", "A", "B", "C", "D"):
        doc.pop(key)
    doc.update(name="mixing_2x2_nonlinear", dynamics="tests.own_plant.mixing:dynamics",
               output="tests.own_plant.mixing:output", x0=mixing.X0.tolist())
    return doc


def invoke(*args):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


def hil_json(plant, coeffs, out, *extra) -> dict:
    text = invoke("hil", "--plant-file", plant, "--coeffs", coeffs, "--zenoh", "off", "--no-plot", "--json",
                  "--out", out, *extra)
    return json.loads(text.strip().splitlines()[-1])


def assert_every_step_settled(report: dict) -> None:
    assert report["integrity_errors"] == 0 and report["fallback_cycles"] == 0
    assert len(report["steps"]) == 2
    for step in report["steps"]:
        assert abs(step["settle_error"]) < SETTLED * abs(step["delta"]), step
    deltas = {s["output"]: s["delta"] for s in report["steps"]}
    for loop in report["loops"]:  # and still there at the end, after the other loop's step
        assert abs(loop["final_error"]) < SETTLED * abs(deltas[loop["name"]]), loop


@pytest.fixture
def linear_file(tmp_path):
    path = tmp_path / "mixing.json"
    path.write_text(json.dumps(linear_plant_document()))
    return path


@pytest.fixture
def callable_file(tmp_path):
    path = tmp_path / "mixing_nonlinear.json"
    path.write_text(json.dumps(callable_plant_document()))
    return path


def test_a_simc_pi_runs_over_can_and_settles_every_step(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    assert_every_step_settled(hil_json(linear_file, tmp_path / "pi.json", tmp_path / "out"))


def test_an_lmi_dof_design_with_integral_action_runs_and_settles(linear_file, tmp_path):
    invoke("design", "lmi", "--plant-file", linear_file, "--method", "dof", "--region", "0.02,0.5,0.3",
           "-o", tmp_path / "dof.json", "--report", tmp_path / "dof-report.json")
    report = json.loads((tmp_path / "dof-report.json").read_text())
    assert report["emit"]["integral_action"] and report["emit"]["Ts"] == 2.0
    assert_every_step_settled(hil_json(linear_file, tmp_path / "dof.json", tmp_path / "out"))


def test_a_laguerre_mpc_for_the_plant_file_runs_and_settles(linear_file, tmp_path):
    invoke("design", "mpc", "--plant-file", linear_file, "-o", tmp_path / "mpc.json", "--report", tmp_path / "r.json")
    assert_every_step_settled(hil_json(linear_file, tmp_path / "mpc.json", tmp_path / "out"))


def test_an_independent_mu_design_for_the_plant_file_is_certified_and_runs(linear_file, tmp_path):
    # The mu design is certified for robustness to the interaction, not tuned for speed: it
    # runs clean over the bus and moves each output towards its step.
    invoke("design", "mu", "--plant-file", linear_file, "-o", tmp_path / "mu.json", "--report", tmp_path / "r.json",
           "--points", "60")
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["certificate_from_emitted"]["loop_failure"] and report["emit"]["status"] == "written"
    run = hil_json(linear_file, tmp_path / "mu.json", tmp_path / "out")
    assert run["integrity_errors"] == 0 and run["fallback_cycles"] == 0
    for step in run["steps"]:
        assert abs(step["settle_error"]) < 0.2 * abs(step["delta"]), step


def test_the_same_plant_as_a_nonlinear_callable_designs_and_runs(callable_file, tmp_path):
    invoke("design", "pid", "--plant-file", callable_file, "-o", tmp_path / "pi.json")
    assert_every_step_settled(hil_json(callable_file, tmp_path / "pi.json", tmp_path / "out"))


def test_a_pi_designed_on_the_linear_file_holds_the_nonlinear_plant(linear_file, callable_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    assert_every_step_settled(hil_json(callable_file, tmp_path / "pi.json", tmp_path / "out"))


def test_the_generated_contract_is_what_the_dbc_command_writes(linear_file, tmp_path):
    out = invoke("dbc", "--plant-file", linear_file, "-o", tmp_path / "mixing.dbc")
    text = (tmp_path / "mixing.dbc").read_text()
    for name in ("Level1", "Level2", "Pump1", "Pump2", "Heartbeat_Plant", "RuntimeCommand"):
        assert name in text
    assert "Level1" in out


def user_dbc(linear_file, tmp_path):
    """A user's DBC: the generated one with the level transmitters renamed LT101 and LT102,
    and its binding map."""
    invoke("dbc", "--plant-file", linear_file, "-o", tmp_path / "generated.dbc")
    text = (tmp_path / "generated.dbc").read_text()
    text = re.sub(r"\bLevel1\b", "LT101", re.sub(r"\bLevel2\b", "LT102", text))
    (tmp_path / "mine.dbc").write_text(text)
    bindings = json.loads(json.dumps(BINDING_MAP))
    bindings["sensors"] = {"Level1": "PlantSensors1.LT101", "Level2": "PlantSensors1.LT102"}
    (tmp_path / "map.json").write_text(json.dumps(bindings))
    return tmp_path / "mine.dbc", tmp_path / "map.json"


def test_a_user_dbc_with_its_binding_map_runs_the_same_job(linear_file, tmp_path):
    # Signals named as the user's DBC names them: the setpoint steps reach the runtime too.
    dbc, bindings = user_dbc(linear_file, tmp_path)
    invoke("design", "pid", "--plant-file", linear_file, "--dbc", dbc, "--bindings", bindings, "-o", tmp_path / "pi.json")
    report = hil_json(linear_file, tmp_path / "pi.json", tmp_path / "out", "--dbc", dbc, "--bindings", bindings)
    assert_every_step_settled(report)
    assert [s["refused"] for s in report["steps"]] == [None, None]


def test_a_step_the_runtime_refuses_is_reported_refused_never_settled(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    report = hil_json(linear_file, tmp_path / "pi.json", tmp_path / "out", "--step", "Level1:80@1", "--minutes", "3")
    (step,) = report["steps"]
    assert not step["settled"] and "refused" in step["refused"]
    level1 = next(l for l in report["loops"] if l["name"] == "Level1")
    assert level1["setpoint"] == pytest.approx(mixing.X0[0])  # the figures use what the runtime held


def test_a_step_after_the_end_of_the_run_is_not_settled(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    report = hil_json(linear_file, tmp_path / "pi.json", tmp_path / "out", "--step", "Level1:3@20", "--minutes", "2")
    assert not report["steps"][0]["settled"] and "after the end" in report["steps"][0]["refused"]


def test_setpoint_steps_run_in_wall_time_too(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    report = hil_json(linear_file, tmp_path / "pi.json", tmp_path / "out", "--clock", "wall", "--rate", "200",
                      "--step", "Level1:3@0.5", "--minutes", "3")
    assert report["steps"][0]["refused"] is None and report["integrity_errors"] == 0


def test_a_user_dbc_without_room_beyond_a_transmitter_range_is_refused(linear_file, tmp_path):
    # A reading at the declared limit would sit at the DBC's range end, which the runtime
    # reads as a failed transmitter: the binding map is refused, naming the signal.
    dbc, bindings = user_dbc(linear_file, tmp_path)
    text = dbc.read_text()
    text = re.sub(r'(SG_ LT101 : \d+\|\d+@1\+ \()([^,]+),([^)]+)\) \[[^]]+\]', r'\g<1>0.001,0) [0|50]', text)
    dbc.write_text(text)
    result = CliRunner().invoke(cli, ["design", "pid", "--plant-file", str(linear_file), "--dbc", str(dbc),
                                      "--bindings", str(bindings), "-o", str(tmp_path / "pi.json")])
    assert result.exit_code != 0 and "$.sensors.Level1" in result.output and "no room" in result.output


def test_integral_action_on_a_discrete_plant_is_refused_with_the_reason(tmp_path):
    result = CliRunner().invoke(cli, ["design", "lmi", "--plant-file", "examples/plants/wood_berry.json", "--method",
                                      "dof", "-o", str(tmp_path / "c.json"), "--report", str(tmp_path / "r.json")])
    assert result.exit_code != 0 and "continuous" in result.output and "Traceback" not in result.output


def test_a_callable_that_raises_is_an_error_naming_it_not_a_traceback(tmp_path):
    doc = callable_plant_document()
    doc["dynamics"] = "math:sqrt"  # callable, but not f(t, x, u)
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    result = CliRunner().invoke(cli, ["design", "pid", "--plant-file", str(tmp_path / "bad.json"), "-o",
                                      str(tmp_path / "pi.json")])
    assert result.exit_code != 0 and "math:sqrt" in result.output and "TypeError" in result.output


def test_given_steps_and_a_disturbance_are_applied(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    report = hil_json(linear_file, tmp_path / "pi.json", tmp_path / "out", "--step", "Level1:3@2",
                      "--disturbance", "Pump2:0.5@6", "--minutes", "12")
    assert [s["output"] for s in report["steps"]] == ["Level1"] and report["steps"][0]["settled"]
    level2 = next(l for l in report["loops"] if l["name"] == "Level2")
    assert level2["max_abs_error"] > 0.1  # the disturbance moved it ...
    assert abs(level2["final_error"]) < 0.02  # ... and the loop brought it back


def test_an_unknown_disturbance_input_is_refused_by_name(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    result = CliRunner().invoke(cli, ["hil", "--plant-file", str(linear_file), "--coeffs", str(tmp_path / "pi.json"),
                                      "--zenoh", "off", "--no-plot", "--disturbance", "Pump9:1@1"])
    assert result.exit_code != 0 and "Pump9" in result.output and "Pump1" in result.output


@pytest.mark.slow
def test_the_nonlinear_plant_runs_as_separate_processes(callable_file, tmp_path):
    # CAN server, plant and runtime as three processes over python-can-remote in wall time;
    # the plant's own pump takes a load step and the loop brings the level back.
    invoke("design", "pid", "--plant-file", callable_file, "-o", tmp_path / "pi.json")
    text = invoke("hil", "--processes", "--plant-file", callable_file, "--coeffs", tmp_path / "pi.json",
                  "--minutes", "5", "--disturbance", "Pump2:0.5@1", "--json", "--out", tmp_path / "bench")
    report = json.loads(text.strip().splitlines()[-1])
    assert report["runtime_exit"] == 0 and report["cleanup"] == {"alive_children": [], "bound_ports": []}
    assert report["cycles"] + report["skipped_deadlines"] == 151 and report["counters"]["integrity_errors"] == 0
    level2 = next(l for l in report["loops"] if l["signal"] == "Level2")
    assert level2["peak_deviation"] > 0.05  # the load step acted ...
    assert abs(level2["final_error"]) < 0.05  # ... and was rejected


def test_a_drill_names_the_plant_file_and_runs_on_it(linear_file, tmp_path):
    # The failure drill of the boiler's level transmitter, on your plant: its Level1
    # transmitter dies during a load step; its loop falls back and returns, the other runs on.
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    (tmp_path / "drill.toml").write_text(f"""
name = "level 1 transmitter fails"
minutes = 10
[plant]
file = "{linear_file.name}"
[controllers]
pi = "pi.json"
[[events]]
at_min = 2
disturbance = "Pump2"
delta = 0.5
[[events]]
at_min = 3
fault = "sensor_fail"
target = "Level1"
until_min = 5
[expect]
detected = [{{fault = "OUT_OF_RANGE", loop = "Pump1", within_cycles = 0}}]
modes = [{{loop = "Pump1", at_min = 4, mode = "FALLBACK"}}, {{loop = "Pump1", at_min = 8, mode = "AUTO"}}]
always_auto = ["Pump2"]
final_error = {{Level1 = 0.05, Level2 = 0.05}}
""")
    out = invoke("drill", tmp_path / "drill.toml", "--out", tmp_path / "drill-out", "--no-plot")
    assert "[FAIL]" not in out and "PASS;" in out


def test_a_drill_disturbance_on_an_unknown_input_is_refused_before_running(linear_file, tmp_path):
    invoke("design", "pid", "--plant-file", linear_file, "-o", tmp_path / "pi.json")
    (tmp_path / "drill.toml").write_text(f"""
minutes = 10
[plant]
file = "{linear_file.name}"
[controllers]
pi = "pi.json"
[[events]]
at_min = 2
disturbance = "Pump7"
delta = 0.5
""")
    result = CliRunner().invoke(cli, ["drill", str(tmp_path / "drill.toml"), "--no-plot", "--out", str(tmp_path / "o")])
    assert result.exit_code != 0 and "events[0].disturbance" in result.output and "Pump1, Pump2" in result.output


@pytest.mark.parametrize("method", [["lmi", "--method", "dof", "--region", "0.02,0.5,0.3"], ["mpc"], ["mu", "--points", "40"]])
def test_every_design_command_binds_to_a_user_dbc_through_its_map(linear_file, tmp_path, method):
    invoke("dbc", "--plant-file", linear_file, "-o", tmp_path / "mine.dbc")
    (tmp_path / "map.json").write_text(json.dumps(BINDING_MAP))
    invoke("design", *method, "--plant-file", linear_file, "--dbc", tmp_path / "mine.dbc", "--bindings",
           tmp_path / "map.json", "-o", tmp_path / "c.json", "--report", tmp_path / "r.json")
    signals = {b["signal"] for b in json.loads((tmp_path / "c.json").read_text())["bindings"]["inputs"]}
    assert signals == {"PlantSensors1.Level1", "PlantSensors1.Level2"}


@pytest.mark.slow
def test_the_process_bench_runs_on_a_user_dbc_too(linear_file, tmp_path):
    dbc, bindings = user_dbc(linear_file, tmp_path)
    invoke("design", "pid", "--plant-file", linear_file, "--dbc", dbc, "--bindings", bindings, "-o", tmp_path / "pi.json")
    text = invoke("hil", "--processes", "--plant-file", linear_file, "--dbc", dbc, "--bindings", bindings,
                  "--coeffs", tmp_path / "pi.json", "--minutes", "3", "--disturbance", "Pump2:0.5@1", "--json",
                  "--out", tmp_path / "bench")
    report = json.loads(text.strip().splitlines()[-1])
    assert report["runtime_exit"] == 0 and report["counters"]["integrity_errors"] == 0
    assert {l["signal"] for l in report["loops"]} == {"LT101", "LT102"}

