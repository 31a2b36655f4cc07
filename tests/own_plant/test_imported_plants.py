"""Plants that arrive from elsewhere, through the same chain: the Wood-Berry column (discrete,
with its dead times as delays), a MATLAB .mat file and a python-control model. Each is
designed (SIMC PI) and run in HIL over a virtual CAN bus, every loop settling to its step."""

import json

import numpy as np
import pytest
import scipy.io

from design.plant_import import from_control
from protocol.plant_file import PlantSignal, dump_plant_description, load_plant_description
from tests.conftest import REPO
from tests.own_plant.test_own_plant import assert_every_step_settled, hil_json, invoke

WOOD_BERRY = REPO / "examples" / "plants" / "wood_berry.json"


def test_the_wood_berry_column_with_its_dead_times_designs_and_runs(tmp_path):
    desc = load_plant_description(WOOD_BERRY)
    assert desc.time == "discrete" and desc.Ts == 60.0
    assert [s.delay for s in desc.inputs] == [1, 3]  # reflux 1 min, steam 3 min; G21's other 6 as states
    out = invoke("design", "pid", "--plant-file", WOOD_BERRY, "-o", tmp_path / "pi.json")
    assert "xD<-Reflux, xB<-Steam" in out  # the RGA pairing (lambda_11 = 2.01)
    assert_every_step_settled(hil_json(WOOD_BERRY, tmp_path / "pi.json", tmp_path / "out"))


def test_a_mat_file_imports_designs_and_runs(tmp_path):
    # What MATLAB's ss, ssdata and save write: the matrices, the names, the operating point
    # and the ranges (a continuous model: the controllers' period comes from the command).
    scipy.io.savemat(tmp_path / "model.mat", {
        "A": np.array([[-0.2, 0.05], [0.1, -0.1]]), "B": np.array([[1.0, 0.0], [0.2, 0.5]]),
        "C": np.eye(2), "D": np.zeros((2, 2)),
        "InputName": np.array(["Heater", "Fan"], dtype=object), "OutputName": np.array(["Temp", "Humidity"], dtype=object),
        "InputUnit": np.array(["kW", "1"], dtype=object), "OutputUnit": np.array(["degC", "pct"], dtype=object),
        "u0": np.array([5.0, 4.0]), "y0": np.array([40.0, 50.0]),
        "umin": np.array([0.0, 0.0]), "umax": np.array([20.0, 10.0]),
        "ymin": np.array([0.0, 0.0]), "ymax": np.array([100.0, 100.0]),
    })
    invoke("import", "plant", tmp_path / "model.mat", "--ts", "1", "-o", tmp_path / "plant.json")
    plant = load_plant_description(tmp_path / "plant.json")
    assert [s.name for s in plant.outputs] == ["Temp", "Humidity"] and plant.outputs[0].unit == "degC"
    invoke("design", "pid", "--plant-file", tmp_path / "plant.json", "-o", tmp_path / "pi.json")
    assert_every_step_settled(hil_json(tmp_path / "plant.json", tmp_path / "pi.json", tmp_path / "out"))


def test_a_python_control_transfer_function_model_imports_designs_and_runs(tmp_path):
    control = pytest.importorskip("control")
    G = control.tf([[[2.0], [0.4]], [[0.3], [1.5]]], [[[10.0, 1.0], [8.0, 1.0]], [[12.0, 1.0], [6.0, 1.0]]])
    inputs = [PlantSignal("Valve1", "pct", 0.0, 100.0, 50.0), PlantSignal("Valve2", "pct", 0.0, 100.0, 50.0)]
    outputs = [PlantSignal("Flow1", "m3/h", 0.0, 400.0, 120.0), PlantSignal("Flow2", "m3/h", 0.0, 400.0, 150.0)]
    desc = from_control(G, Ts=1.0, name="two_valves", inputs=inputs, outputs=outputs)
    dump_plant_description(desc, tmp_path / "plant.json")
    assert json.loads((tmp_path / "plant.json").read_text())["format"] == "fieldloop.plant/2"
    invoke("design", "pid", "--plant-file", tmp_path / "plant.json", "-o", tmp_path / "pi.json")
    assert_every_step_settled(hil_json(tmp_path / "plant.json", tmp_path / "pi.json", tmp_path / "out"))
