"""Importing plants (.mat, python-control, transfer matrices with dead times) and design reading
fieldloop.plant/2 files (delays as states, LMI fields, callable plants linearized)."""

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import scipy.signal
from click.testing import CliRunner

import design.plant_import as plant_import
from design.plant_import import (
    DefaultedFieldsWarning,
    PlantImportError,
    from_control,
    from_mat,
    from_state_space,
    from_transfer_matrix,
)
from design.plant_model import PlantModelError, load_plant, load_plant_file
from fieldloop_cli.import_command import import_group
from protocol.plant_file import (
    PlantSignal,
    delay_states,
    dump_plant_description,
    load_plant_description,
    plant_description_document,
)

REPO = Path(__file__).resolve().parents[2]
WOOD_BERRY_FILE = REPO / "examples" / "plants" / "wood_berry.json"
MINUTE = 60.0  # s: the literature gives the Wood-Berry time constants and dead times in minutes

# Wood and Berry (1973): gains in mol% per lb/min, time constants and dead times in min.
WB_GAIN = [[12.8, -18.9], [6.6, -19.4]]
WB_TAU = [[16.7, 21.0], [10.9, 14.4]]
WB_DEAD = [[1.0, 3.0], [7.0, 3.0]]
WB_INPUTS = [PlantSignal("Reflux", "lb/min", 0.0, 4.0, 1.95, description="Reflux flow R"),
             PlantSignal("Steam", "lb/min", 0.0, 4.0, 1.71, description="Reboiler steam flow S")]
WB_OUTPUTS = [PlantSignal("xD", "mol%", 90.0, 100.0, 96.25,
                          description="Distillate (overhead) methanol composition; analyzer span 90-100 mol%"),
              PlantSignal("xB", "mol%", 0.0, 5.0, 0.5, description="Bottoms methanol composition; analyzer span 0-5 mol%")]


def _wood_berry():
    num = [[[WB_GAIN[i][j]] for j in range(2)] for i in range(2)]
    den = [[[WB_TAU[i][j] * MINUTE, 1.0] for j in range(2)] for i in range(2)]
    dead = [[WB_DEAD[i][j] * MINUTE for j in range(2)] for i in range(2)]
    return from_transfer_matrix(num, den, dead, 1.0 * MINUTE, name="wood_berry", inputs=WB_INPUTS, outputs=WB_OUTPUTS)


def _steps(A, B, C, D, j, steps, size=1.0):
    """Output deviations y(0..steps-1) after a step of ``size`` in input j at k = 0."""
    du = np.zeros(B.shape[1])
    du[j] = size
    x = np.zeros(A.shape[0])
    out = []
    for _ in range(steps):
        out.append(C @ x + D @ du)
        x = A @ x + B @ du
    return np.array(out)


def _fopdt_step(gain, tau_s, dead_s, t):
    return np.where(t >= dead_s, gain * (1.0 - np.exp(-(t - dead_s) / tau_s)), 0.0)


# --- transfer matrices with dead times: Wood-Berry ----------------------------------------


def test_wood_berry_dead_times_factor_into_input_delays_of_1_and_3_samples():
    desc = _wood_berry()
    assert desc.Ts == 60.0 and desc.time == "discrete"
    assert [s.delay for s in desc.inputs] == [1, 3] and [s.delay for s in desc.outputs] == [0, 0]
    # what remains is G21's 7 - 1 = 6 samples: one chain of 6 states beside the 4 lags
    assert len(desc.state_names) == 10 and desc.state_names[-1] == "Reflux_dead6"


@pytest.mark.parametrize("j", [0, 1], ids=["reflux step", "steam step"])
def test_wood_berry_step_responses_match_the_analytic_fopdt_responses_at_the_sample_instants(j):
    dyn, _ = delay_states(_wood_berry())
    t = np.arange(120) * MINUTE
    y = _steps(dyn.A, dyn.B, dyn.C, dyn.D, j, t.size, size=0.1)
    for i in range(2):
        expected = _fopdt_step(0.1 * WB_GAIN[i][j], WB_TAU[i][j] * MINUTE, WB_DEAD[i][j] * MINUTE, t)
        np.testing.assert_allclose(y[:, i], expected, rtol=1e-9, atol=1e-12)


def test_shipped_wood_berry_file_is_the_literature_transfer_matrix():
    shipped, rebuilt = load_plant_description(WOOD_BERRY_FILE), _wood_berry()
    assert shipped.inputs == rebuilt.inputs and shipped.outputs == rebuilt.outputs
    assert shipped.Ts == rebuilt.Ts and shipped.state_names == rebuilt.state_names
    for key in "ABCD":
        np.testing.assert_allclose(getattr(shipped.dynamics, key), getattr(rebuilt.dynamics, key), rtol=1e-12, atol=1e-15)


def test_design_reads_wood_berry_with_its_delays_as_states():
    plant, desc = load_plant(WOOD_BERRY_FILE)
    assert desc is not None and plant.time == "discrete" and plant.Ts == 60.0
    assert plant.input_names == ("Reflux", "Steam") and plant.output_names == ("xD", "xB")
    assert plant.A.shape == (14, 14)  # 4 lags, 6 dead-time states, 1 + 3 input-delay states
    t = np.arange(80) * MINUTE
    y = _steps(plant.A_nominal, plant.B, plant.C, plant.D, 0, t.size)
    np.testing.assert_allclose(y[:, 1], _fopdt_step(6.6, 10.9 * MINUTE, 7 * MINUTE, t), rtol=1e-9, atol=1e-12)


def test_a_general_rational_element_is_exact_at_the_sample_instants():
    num, den, Ts = [2.0, 1.0], [50.0, 15.0, 1.0], 4.0  # (2s + 1)/(50s^2 + 15s + 1), 8 s dead time
    desc = from_transfer_matrix([[num]], [[den]], [[8.0]], Ts, inputs=[PlantSignal("U", "", -1, 1, 0)],
                                outputs=[PlantSignal("Y", "", -10, 10, 0)])
    dyn, _ = delay_states(desc)
    t = np.arange(40) * Ts
    _, continuous = scipy.signal.step((num, den), T=t)  # exact for a step (matrix exponentials)
    expected = np.concatenate([np.zeros(2), continuous[:-2]])  # 8 s = 2 samples later
    np.testing.assert_allclose(_steps(dyn.A, dyn.B, dyn.C, dyn.D, 0, t.size)[:, 0], expected, rtol=1e-8, atol=1e-10)


def test_a_zero_element_adds_no_states_and_constrains_no_delay():
    desc = from_transfer_matrix([[[1.0], [0.0]], [[0.0], [2.0]]], [[[10.0, 1.0], [1.0]], [[1.0], [5.0, 1.0]]],
                                [[2.0, 0.0], [0.0, 3.0]], 1.0, inputs=[PlantSignal("U1", "", -1, 1, 0), PlantSignal("U2", "", -1, 1, 0)],
                                outputs=[PlantSignal("Y1", "", -9, 9, 0), PlantSignal("Y2", "", -9, 9, 0)])
    assert [s.delay for s in desc.inputs] == [2, 3] and len(desc.state_names) == 2


def test_dead_time_that_is_not_a_whole_number_of_samples_is_refused():
    with pytest.raises(PlantImportError) as err:
        from_transfer_matrix([[[1.0]]], [[[10.0, 1.0]]], [[90.0]], 60.0)
    assert err.value.field == "delays_s[0][0]" and "whole number of samples" in err.value.reason


def test_improper_element_is_refused():
    with pytest.raises(PlantImportError) as err:
        from_transfer_matrix([[[1.0, 0.0, 0.0]]], [[[1.0, 1.0]]], [[0.0]], 1.0)
    assert err.value.field == "num[0][0]" and "improper" in err.value.reason


def test_transfer_matrix_without_signals_takes_the_defaults_with_a_warning():
    with pytest.warns(DefaultedFieldsWarning) as caught:
        desc = from_transfer_matrix([[[1.0]]], [[[10.0, 1.0]]], [[2.0]], 1.0)
    assert desc.inputs[0] == PlantSignal("u1", "", -1.0, 1.0, 0.0, delay=2)
    assert "input names" in str(caught[0].message) and "output units ('')" in str(caught[0].message)


# --- .mat files --------------------------------------------------------------------------------


def _full_mat():
    return {
        "A": np.array([[0.9, 0.1], [0.0, 0.8]]), "B": np.array([[0.5, 0.0], [0.0, 0.2]]),
        "C": np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), "D": np.zeros((3, 2)), "Ts": 5.0,
        "InputName": np.array(["Fuel", "Air"], dtype=object), "OutputName": np.array(["T1", "T2", "Tsum"], dtype=object),
        "StateName": np.array(["hot", "cold"], dtype=object),
        "InputUnit": np.array(["kg/s", "kg/s"], dtype=object), "OutputUnit": np.array(["degC", "degC", "degC"], dtype=object),
        "u0": [1.0, 10.0], "y0": [300.0, 200.0, 500.0], "x0": [0.0, 0.0],
        "umin": [0.0, 0.0], "umax": [2.0, 20.0], "ymin": [0.0, 0.0, 0.0], "ymax": [600.0, 400.0, 1000.0],
        "InputDelay": [2, 0], "OutputDelay": [0, 1, 0], "name": "furnace",
    }


def test_mat_file_with_every_variable_imports_without_defaults(tmp_path):
    path = tmp_path / "furnace.mat"
    scipy.io.savemat(path, _full_mat())
    with warnings.catch_warnings():
        warnings.simplefilter("error", DefaultedFieldsWarning)
        desc = from_mat(path)
    assert desc.name == "furnace" and desc.time == "discrete" and desc.Ts == 5.0
    assert desc.inputs == (PlantSignal("Fuel", "kg/s", 0.0, 2.0, 1.0, delay=2), PlantSignal("Air", "kg/s", 0.0, 20.0, 10.0))
    assert [(s.name, s.unit, s.delay) for s in desc.outputs] == [("T1", "degC", 0), ("T2", "degC", 1), ("Tsum", "degC", 0)]
    assert desc.state_names == ("hot", "cold")
    np.testing.assert_allclose(desc.dynamics.A, _full_mat()["A"])
    np.testing.assert_allclose(desc.dynamics.C, _full_mat()["C"])


def test_mat_round_trip_through_a_plant_file_keeps_the_description(tmp_path):
    path = tmp_path / "furnace.mat"
    scipy.io.savemat(path, _full_mat())
    desc = from_mat(path)
    dump_plant_description(desc, tmp_path / "furnace.json")
    assert plant_description_document(load_plant_description(tmp_path / "furnace.json")) == plant_description_document(desc)


def test_char_matrix_names_are_read_without_their_padding(tmp_path):
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {**_full_mat(), "InputName": ["Fuel", "Ai"]})  # a char matrix, rows padded
    assert [s.name for s in from_mat(path).inputs] == ["Fuel", "Ai"]


def test_minimal_mat_file_takes_documented_defaults_and_warns_listing_them(tmp_path):
    path = tmp_path / "tank.mat"
    scipy.io.savemat(path, {"A": np.array([[-0.1]]), "B": np.array([[0.1]]), "C": np.array([[1.0]])})
    with pytest.warns(DefaultedFieldsWarning) as caught:
        desc = from_mat(path, Ts=2.0)
    assert desc.name == "tank" and desc.time == "continuous" and desc.Ts == 2.0
    assert desc.inputs[0] == PlantSignal("u1", "", -1.0, 1.0, 0.0) and desc.outputs[0].name == "y1"
    fields = caught[0].message.fields
    for expected in ("D (zeros)", "input names", "input units ('')", "output operating point (0)",
                     "input minimum (nominal - max(1, |nominal|))"):
        assert expected in fields


def test_default_range_spreads_around_a_given_operating_point(tmp_path):
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {"A": np.array([[-0.1]]), "B": np.array([[0.1]]), "C": np.array([[1.0]]), "u0": [50.0], "y0": [-0.5]})
    with pytest.warns(DefaultedFieldsWarning):
        desc = from_mat(path, Ts=1.0)
    assert (desc.inputs[0].minimum, desc.inputs[0].maximum) == (0.0, 100.0)
    assert (desc.outputs[0].minimum, desc.outputs[0].maximum) == (-1.5, 0.5)


def test_names_that_are_not_dbc_identifiers_are_made_identifiers_and_warned_about(tmp_path):
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {**_full_mat(), "InputName": np.array(["fuel flow", "2nd air"], dtype=object)})
    with pytest.warns(DefaultedFieldsWarning) as caught:
        desc = from_mat(path)
    assert [s.name for s in desc.inputs] == ["fuel_flow", "s2nd_air"]
    assert "input name 'fuel flow' as 'fuel_flow'" in caught[0].message.fields


def test_arguments_override_the_file(tmp_path):
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, _full_mat())
    inputs = [PlantSignal("F", "t/h", 0, 7.2, 3.6), PlantSignal("A", "t/h", 0, 72, 36)]
    desc = from_mat(path, name="other", inputs=inputs)
    assert desc.name == "other" and desc.inputs == tuple(inputs)


MAT_FAULTS = {
    "no A": ({"B": [[1.0]], "C": [[1.0]]}, {}, "A"),
    "continuous without Ts": ({"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]]}, {}, "Ts"),
    "unspecified Ts": ({"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "Ts": -1.0}, {}, "Ts"),
    "Ts argument differs": ({"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "Ts": 2.0}, {"Ts": 3.0}, "Ts"),
    "delay on a continuous model": ({"A": [[-1.0]], "B": [[1.0]], "C": [[1.0]], "InputDelay": [0.5]}, {"Ts": 1.0}, "InputDelay"),
    "fractional delay": ({"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "Ts": 1.0, "InputDelay": [0.5]}, {}, "InputDelay"),
    "wrong count of names": ({"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "Ts": 1.0, "InputName": np.array(["a", "b"], dtype=object)}, {}, "InputName"),
    "complex A": ({"A": [[0.5 + 1j]], "B": [[1.0]], "C": [[1.0]], "Ts": 1.0}, {}, "A"),
    "string A": ({"A": "zero", "B": [[1.0]], "C": [[1.0]], "Ts": 1.0}, {}, "A"),
    "B rows": ({"A": [[0.5]], "B": [[1.0], [1.0]], "C": [[1.0]], "Ts": 1.0}, {}, "$.B"),
    "u0 outside the range": ({"A": [[0.5]], "B": [[1.0]], "C": [[1.0]], "Ts": 1.0, "u0": [5.0], "umin": [0.0], "umax": [1.0]}, {}, "$.inputs[0].u0"),
    "NaN in C": ({"A": [[0.5]], "B": [[1.0]], "C": [[np.nan]], "Ts": 1.0}, {}, "$.C[0][0]"),
}


@pytest.mark.parametrize("variables, arguments, field", MAT_FAULTS.values(), ids=MAT_FAULTS.keys())
def test_bad_mat_file_is_refused_naming_the_variable(tmp_path, variables, arguments, field):
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, variables)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultedFieldsWarning)
        with pytest.raises(PlantImportError) as err:
            from_mat(path, **arguments)
    assert err.value.field == field


def test_file_that_is_not_a_mat_file_is_refused_at_the_root(tmp_path):
    path = tmp_path / "m.mat"
    path.write_bytes(b"MATLAB 7.3 MAT-file, but really just text" + bytes(200))
    with pytest.raises(PlantImportError) as err:
        from_mat(path)
    assert err.value.field == "$"


def test_mat_file_larger_than_the_limit_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    path = tmp_path / "m.mat"
    scipy.io.savemat(path, _full_mat())
    monkeypatch.setattr(plant_import, "MAX_FILE_BYTES", 100)
    with pytest.raises(PlantImportError) as err:
        from_mat(path)
    assert err.value.field == "$" and "100" in err.value.reason


def test_import_command_writes_a_plant_file_and_prints_the_defaults(tmp_path):
    path = tmp_path / "tank.mat"
    scipy.io.savemat(path, {"A": np.array([[-0.1]]), "B": np.array([[0.1]]), "C": np.array([[1.0]])})
    out = tmp_path / "tank.json"
    result = CliRunner().invoke(import_group, ["plant", str(path), "-o", str(out), "--ts", "2"])
    assert result.exit_code == 0, result.output
    assert "defaulted" in result.stderr and "wrote" in result.stdout
    assert load_plant_description(out).Ts == 2.0


def test_import_command_names_the_field_of_a_refusal(tmp_path):
    path = tmp_path / "tank.mat"
    scipy.io.savemat(path, {"A": np.array([[-0.1]]), "B": np.array([[0.1]]), "C": np.array([[1.0]])})
    result = CliRunner().invoke(import_group, ["plant", str(path), "-o", str(tmp_path / "t.json")])
    assert result.exit_code != 0 and "Ts:" in result.output


# --- python-control ----------------------------------------------------------------------------


def test_control_state_space_takes_its_labels_and_needs_ts_when_continuous():
    control = pytest.importorskip("control")
    system = control.ss([[-0.5]], [[1.0, 2.0]], [[1.0]], [[0.0, 0.0]], inputs=["Fuel", "Air"], outputs=["T"], states=["heat"])
    with pytest.raises(PlantImportError) as err:
        from_control(system)
    assert err.value.field == "Ts"
    with pytest.warns(DefaultedFieldsWarning):
        desc = from_control(system, Ts=1.0, name="furnace")
    assert [s.name for s in desc.inputs] == ["Fuel", "Air"] and desc.state_names == ("heat",)
    assert desc.time == "continuous"
    np.testing.assert_allclose(desc.dynamics.B, [[1.0, 2.0]])


def test_control_discrete_state_space_keeps_its_sample_period():
    control = pytest.importorskip("control")
    system = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.25)
    with pytest.warns(DefaultedFieldsWarning) as caught:
        desc = from_control(system)
    assert desc.time == "discrete" and desc.Ts == 0.25
    assert desc.inputs[0].name == "u1" and "input names" in caught[0].message.fields  # u[0] is a default label


def test_control_transfer_matrix_is_realized_with_the_same_frequency_response():
    control = pytest.importorskip("control")
    system = control.tf([[[12.8], [-18.9]], [[6.6], [-19.4]]],
                        [[[1002.0, 1.0], [1260.0, 1.0]], [[654.0, 1.0], [864.0, 1.0]]],
                        inputs=["Reflux", "Steam"], outputs=["xD", "xB"])
    with pytest.warns(DefaultedFieldsWarning):
        desc = from_control(system, Ts=60.0)
    A, B, C, D = (getattr(desc.dynamics, k) for k in "ABCD")
    for w in (1e-4, 1e-3, 1e-2):
        realized = C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D
        np.testing.assert_allclose(realized, system(1j * w), rtol=1e-10)


def test_control_discrete_transfer_function_keeps_its_dc_gain():
    control = pytest.importorskip("control")
    system = control.tf([1.0], [1.0, -0.5], 2.0)
    with pytest.warns(DefaultedFieldsWarning):
        desc = from_control(system)
    A, B, C, D = (getattr(desc.dynamics, k) for k in "ABCD")
    assert desc.Ts == 2.0 and (C @ np.linalg.solve(np.eye(A.shape[0]) - A, B) + D)[0, 0] == pytest.approx(2.0)


def test_something_that_is_not_a_control_system_is_refused():
    pytest.importorskip("control")
    with pytest.raises(PlantImportError) as err:
        from_control(np.eye(2))
    assert err.value.field == "system"


def test_state_space_in_code_with_complete_signals_warns_about_nothing():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DefaultedFieldsWarning)
        desc = from_state_space([[-1.0]], [[1.0]], [[2.0]], time="continuous", Ts=0.5,
                                inputs=[PlantSignal("U", "V", 0, 10, 5)], outputs=[PlantSignal("Y", "V", 0, 20, 10)])
    assert desc.dynamics.D.shape == (1, 1)


# --- design reads fieldloop.plant/2 ----------------------------------------------------------


def _toy_document(**changes):
    document = {
        "format": "fieldloop.plant/2", "name": "toy", "Ts": 2.0,
        "inputs": [{"name": "U1", "unit": "", "min": -1, "max": 1, "u0": 0, "delay": 1},
                   {"name": "U2", "unit": "", "min": -1, "max": 1, "u0": 0}],
        "outputs": [{"name": "Y1", "unit": "", "min": -9, "max": 9, "y0": 0},
                    {"name": "Y2", "unit": "", "min": -9, "max": 9, "y0": 0, "delay": 2}],
        "time": "discrete", "A": [[0.9, 0.05], [0.02, 0.8]], "B": [[1.0, 0.0], [0.0, 1.0]],
        "C": [[1.0, 0.0], [0.0, 1.0]],
    }
    document.update(changes)
    return document


def _load_plant(tmp_path, document):
    path = tmp_path / "plant.json"
    path.write_text(json.dumps(document), encoding="utf-8")
    return load_plant(path)


def test_design_plant_of_a_format_2_file_has_the_signal_names_and_the_delays_as_states(tmp_path):
    plant, desc = _load_plant(tmp_path, _toy_document())
    dyn, names = delay_states(desc)
    assert plant.input_names == ("U1", "U2") and plant.output_names == ("Y1", "Y2") and plant.state_names == names
    np.testing.assert_allclose(plant.A_nominal, dyn.A)
    np.testing.assert_allclose(plant.B, dyn.B)
    assert plant.Ts == 2.0 and plant.time == "discrete"


def test_delay_states_join_the_subsystem_that_owns_their_signal(tmp_path):
    subsystems = [{"states": [0], "inputs": [0], "outputs": [0]}, {"states": [1], "inputs": [1], "outputs": [1]}]
    plant, _ = _load_plant(tmp_path, _toy_document(subsystems=subsystems))
    # state 2 delays input U1 (subsystem 0); states 3, 4 delay output Y2 (subsystem 1)
    assert plant.subsystems[0].states == (0, 2) and plant.subsystems[1].states == (1, 3, 4)


def test_given_interconnection_gets_zero_rows_and_columns_for_the_delay_states(tmp_path):
    plant, _ = _load_plant(tmp_path, _toy_document(
        subsystems=[{"states": [0], "inputs": [0], "outputs": [0]}, {"states": [1], "inputs": [1], "outputs": [1]}],
        G=[[1.0, 0.0], [0.0, 1.0]], H=[[[0.0, 0.05]], [[0.02, 0.0]]],
        disturbance={"Bw": [[1.0], [0.0]], "Cz": [[0.0, 1.0]]}))
    assert plant.G.shape == (5, 2) and not plant.G[2:].any()
    assert plant.H[0].shape == (1, 5) and not plant.H[0][:, 2:].any()
    assert plant.disturbance.Bw.shape == (5, 1) and plant.disturbance.Cz.shape == (1, 5)


def test_continuous_format_2_plant_keeps_ts_in_the_description_only(tmp_path):
    document = _toy_document(time="continuous", A=[[-1.0, 0.0], [0.0, -2.0]])
    for signal in document["inputs"] + document["outputs"]:
        signal.pop("delay", None)
    plant, desc = _load_plant(tmp_path, document)
    assert plant.time == "continuous" and plant.Ts is None and desc.Ts == 2.0
    np.testing.assert_allclose(plant.A_nominal, [[-1.0, 0.0], [0.0, -2.0]])


def test_format_1_file_still_loads_without_a_description():
    plant, desc = load_plant(REPO / "examples" / "plants" / "coupled_pendula.json")
    assert desc is None and plant.name == "coupled_pendula"


def test_bad_format_2_file_is_a_plant_model_error_naming_the_field(tmp_path):
    path = tmp_path / "plant.json"
    path.write_text(json.dumps(_toy_document(Ts="2")), encoding="utf-8")
    with pytest.raises(PlantModelError) as err:
        load_plant_file(path)
    assert err.value.path == "$.Ts"


# A tank: area 2 m^2, outflow k sqrt(h) with k = 0.5 m^2.5/s; at h = 1 m the inflow is 0.5 m^3/s.
TANK_AREA, TANK_K = 2.0, 0.5


def tank_dynamics(t, x, u):
    return np.array([(u[0] - TANK_K * math.sqrt(max(x[0], 0.0))) / TANK_AREA])


def tank_output(x, u):
    return np.array([x[0]])


def _tank(**changes):
    document = {
        "format": "fieldloop.plant/2", "name": "tank", "Ts": 1.0,
        "inputs": [{"name": "Inflow", "unit": "m3/s", "min": 0, "max": 1, "u0": 0.5}],
        "outputs": [{"name": "Level", "unit": "m", "min": 0, "max": 4, "y0": 1.0}],
        "dynamics": "tests.design.test_plant_import:tank_dynamics",
        "output": "tests.design.test_plant_import:tank_output", "x0": [1.0], "state_names": ["h"],
    }
    document.update(changes)
    return document


def test_callable_plant_is_linearized_at_its_operating_point(tmp_path):
    plant, desc = _load_plant(tmp_path, _tank())
    assert plant.time == "continuous" and plant.state_names == ("h",) and plant.input_names == ("Inflow",)
    # d/dh of -k sqrt(h)/area at h = 1: -k / (2 area)
    np.testing.assert_allclose(plant.A_nominal, [[-TANK_K / (2 * TANK_AREA)]], rtol=1e-6)
    np.testing.assert_allclose(plant.B, [[1 / TANK_AREA]], rtol=1e-6)
    np.testing.assert_allclose(plant.C, [[1.0]], rtol=1e-9)


def test_callable_plant_off_its_steady_state_is_refused(tmp_path):
    with pytest.raises(PlantModelError) as err:
        _load_plant(tmp_path, _tank(x0=[2.0]))
    assert err.value.path == "$.x0" and "steady state" in err.value.reason


def test_callable_plant_whose_outputs_are_not_the_declared_y0_is_refused(tmp_path):
    document = _tank()
    document["outputs"][0]["y0"] = 1.5
    with pytest.raises(PlantModelError) as err:
        _load_plant(tmp_path, document)
    assert err.value.path == "$.outputs[0].y0"


def test_callable_plant_naming_a_missing_module_is_refused_naming_the_field(tmp_path):
    with pytest.raises(PlantModelError) as err:
        _load_plant(tmp_path, _tank(dynamics="tests.design.no_such_module:f"))
    assert err.value.path == "$.dynamics"
