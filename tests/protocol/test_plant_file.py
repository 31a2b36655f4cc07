"""The fieldloop.plant/2 file: what it holds, what it refuses (naming the field), delays as states."""

import copy
import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import protocol.plant_file as plant_file
from protocol.errors import ConfigurationError
from protocol.plant_file import (
    CallableDynamics,
    LinearDynamics,
    PlantDescription,
    PlantFileError,
    PlantSignal,
    check_plant_description,
    delay_states,
    dump_plant_description,
    load_plant_description,
    parse_plant_description,
    plant_description_document,
    read_bounded,
)
from protocol.strict_json import StrictJsonError

REPO = Path(__file__).resolve().parents[2]
WOOD_BERRY = REPO / "examples" / "plants" / "wood_berry.json"


def _linear():
    """Two inputs, one output, two states, discrete with delays."""
    return {
        "format": "fieldloop.plant/2", "name": "toy", "Ts": 2.0,
        "inputs": [
            {"name": "Valve", "unit": "%", "min": 0, "max": 100, "u0": 40, "delay": 1, "description": "Inlet valve"},
            {"name": "Heater", "unit": "kW", "min": 0, "max": 5, "u0": 2.5},
        ],
        "outputs": [{"name": "Level", "unit": "m", "min": 0, "max": 2, "y0": 1, "delay": 2}],
        "time": "discrete",
        "A": [[0.9, 0.0], [0.1, 0.8]], "B": [[0.01, 0.0], [0.0, 0.02]], "C": [[1.0, 0.5]],
    }


def _callable():
    return {
        "format": "fieldloop.plant/2", "name": "tank", "Ts": 1.0,
        "inputs": [{"name": "Inflow", "unit": "m3/s", "min": 0, "max": 1, "u0": 0.5}],
        "outputs": [{"name": "Level", "unit": "m", "min": 0, "max": 4, "y0": 1}],
        "dynamics": "no_such_package.tank:f", "output": "no_such_package.tank:g", "x0": [1.0],
    }


def _write(tmp_path, document) -> Path:
    path = tmp_path / "plant.json"
    path.write_text(json.dumps(document), encoding="utf-8")  # NaN/Infinity written as such
    return path


def _load(tmp_path, document):
    return load_plant_description(_write(tmp_path, document))


# --- what a file holds ---------------------------------------------------------------------


def test_linear_file_gives_signals_in_model_order_with_their_units_ranges_and_delays(tmp_path):
    desc = _load(tmp_path, _linear())
    assert [s.name for s in desc.inputs] == ["Valve", "Heater"] and [s.name for s in desc.outputs] == ["Level"]
    assert desc.inputs[0] == PlantSignal("Valve", "%", 0.0, 100.0, 40.0, delay=1, description="Inlet valve")
    assert desc.outputs[0].delay == 2 and desc.outputs[0].unit == "m"
    assert desc.Ts == 2.0 and desc.time == "discrete" and desc.is_linear
    np.testing.assert_allclose(desc.u0, [40.0, 2.5])
    np.testing.assert_allclose(desc.y0, [1.0])


def test_linear_file_defaults_D_x0_and_state_names(tmp_path):
    desc = _load(tmp_path, _linear())
    np.testing.assert_array_equal(desc.dynamics.D, np.zeros((1, 2)))
    np.testing.assert_array_equal(desc.x0, np.zeros(2))
    assert desc.state_names == ("x1", "x2") and desc.description == ""


def test_arrays_of_a_description_are_read_only(tmp_path):
    desc = _load(tmp_path, _linear())
    for M in (desc.dynamics.A, desc.dynamics.B, desc.dynamics.C, desc.dynamics.D, desc.x0):
        assert not M.flags.writeable


def test_callable_plant_is_only_syntax_checked_never_imported(tmp_path):
    desc = _load(tmp_path, _callable())  # no_such_package does not exist: nothing imported it
    assert desc.dynamics == CallableDynamics("no_such_package.tank:f", "no_such_package.tank:g")
    assert desc.time == "continuous" and not desc.is_linear and desc.state_names == ("x1",)


def test_writing_and_reading_gives_the_same_description(tmp_path):
    for document in (_linear(), _callable(), {**_linear(), "x0": [1.0, -1.0], "state_names": ["a", "b"],
                                              "description": "with a description"}):
        desc = parse_plant_description(document)
        path = tmp_path / "out.json"
        dump_plant_description(desc, path)
        again = load_plant_description(path)
        assert plant_description_document(again) == plant_description_document(desc)
        assert again.inputs == desc.inputs and again.outputs == desc.outputs


def test_the_shipped_wood_berry_file_loads():
    desc = load_plant_description(WOOD_BERRY)
    assert desc.Ts == 60.0 and desc.time == "discrete"
    assert [(s.name, s.delay) for s in desc.inputs] == [("Reflux", 1), ("Steam", 3)]


def test_lmi_fields_are_read_past_not_interpreted(tmp_path):
    document = {**_linear(), "subsystems": [{"states": [0, 1], "inputs": [0, 1], "outputs": [0]}],
                "structure": [[1], [1]], "G": [[1.0, 0.0], [0.0, 1.0]], "H": [[[0.1, 0.0]]],
                "disturbance": {"Bw": [[1.0], [0.0]], "Cz": [[0.0, 1.0]]}}
    assert _load(tmp_path, document).name == "toy"


def test_plant_file_error_is_a_configuration_error_with_field_and_reason(tmp_path):
    with pytest.raises(ConfigurationError) as err:
        _load(tmp_path, {**_linear(), "Ts": -1.0})
    assert isinstance(err.value, PlantFileError)
    assert err.value.field == "$.Ts" and "sample period" in err.value.reason
    assert str(err.value).startswith(str(tmp_path))  # the file is named in the message


# --- refusals --------------------------------------------------------------------------------


def test_format_1_file_is_refused_naming_format_and_saying_what_format_2_adds(tmp_path):
    document = json.loads((REPO / "examples" / "plants" / "coupled_pendula.json").read_text())
    with pytest.raises(PlantFileError) as err:
        _load(tmp_path, document)
    assert err.value.field == "$.format"
    for added in ("units", "ranges", "operating point", "delays", "Ts"):
        assert added in err.value.reason


def test_delay_on_a_continuous_plant_is_refused_with_the_reason(tmp_path):
    document = {**_linear(), "time": "continuous"}
    with pytest.raises(PlantFileError) as err:
        _load(tmp_path, document)
    assert err.value.field == "$.inputs[0].delay" and "continuous" in err.value.reason


def _set(path, value, base=_linear):
    """``base()`` with the value at ``path`` (a tuple of keys and indices) replaced."""
    def mutate():
        doc = base()
        target = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return doc
    return mutate


def _drop(path, base=_linear):
    def mutate():
        doc = base()
        target = doc
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
        return doc
    return mutate


MALFORMED = {
    "not an object": (lambda: [1, 2], "$"),
    "unknown format": (_set(("format",), "fieldloop.plant/9"), "$.format"),
    "format 1 layout labelled 2": (lambda: {"format": "fieldloop.plant/2", "name": "a", "time": "discrete", "A": [[1]]}, "$.format"),
    "missing Ts": (_drop(("Ts",)), "$.Ts"),
    "missing A": (_drop(("A",)), "$.A"),
    "unknown field": (_set(("input_names",), ["a"]), "$.input_names"),
    "Ts zero": (_set(("Ts",), 0.0), "$.Ts"),
    "Ts a string": (_set(("Ts",), "60"), "$.Ts"),
    "Ts NaN": (_set(("Ts",), float("nan")), "$.Ts"),
    "Ts too large": (_set(("Ts",), 1e9), "$.Ts"),
    "name empty": (_set(("name",), ""), "$.name"),
    "name with a quote": (_set(("name",), 'a"b'), "$.name"),
    "inputs empty": (_set(("inputs",), []), "$.inputs"),
    "inputs not a list": (_set(("inputs",), {"name": "U"}), "$.inputs"),
    "too many outputs": (_set(("outputs",), [{"name": f"Y{k}", "unit": "", "min": 0, "max": 1, "y0": 0} for k in range(65)]), "$.outputs"),
    "input not an object": (_set(("inputs", 1), "Heater"), "$.inputs[1]"),
    "input missing unit": (_drop(("inputs", 1, "unit")), "$.inputs[1].unit"),
    "input with y0": (_set(("inputs", 1, "y0"), 1.0), "$.inputs[1].y0"),
    "input unknown key": (_set(("inputs", 1, "gain"), 1.0), "$.inputs[1].gain"),
    "name not an identifier": (_set(("inputs", 1, "name"), "Heater power"), "$.inputs[1].name"),
    "name starts with a digit": (_set(("inputs", 1, "name"), "2Heater"), "$.inputs[1].name"),
    "name too long": (_set(("inputs", 1, "name"), "H" * 31), "$.inputs[1].name"),
    "name reserved for E2E": (_set(("inputs", 1, "name"), "E2E_CRC"), "$.inputs[1].name"),
    "name used twice": (_set(("outputs", 0, "name"), "Valve"), "$.outputs[0].name"),
    "unit not a string": (_set(("inputs", 1, "unit"), 5), "$.inputs[1].unit"),
    "unit not ASCII": (_set(("inputs", 1, "unit"), "\u00b0C"), "$.inputs[1].unit"),
    "description with a backslash": (_set(("inputs", 0, "description"), "a\\b"), "$.inputs[0].description"),
    "max below min": (_set(("inputs", 1, "max"), -1.0), "$.inputs[1].max"),
    "max equal to min": (_set(("inputs", 1, "max"), 0.0), "$.inputs[1].max"),
    "max NaN": (_set(("inputs", 1, "max"), float("nan")), "$.inputs[1].max"),
    "min infinite": (_set(("inputs", 1, "min"), float("-inf")), "$.inputs[1].min"),
    "min a boolean": (_set(("inputs", 1, "min"), False), "$.inputs[1].min"),
    "min a huge integer": (_set(("inputs", 1, "min"), -10**400), "$.inputs[1].min"),
    "min beyond the magnitude limit": (_set(("inputs", 1, "min"), -1e16), "$.inputs[1].min"),
    "range too narrow for its magnitude": (_set(("inputs", 1), {"name": "Heater", "unit": "kW", "min": 1e6, "max": 1e6 + 1e-3, "u0": 1e6}), "$.inputs[1].max"),
    "u0 above max": (_set(("inputs", 1, "u0"), 6.0), "$.inputs[1].u0"),
    "y0 below min": (_set(("outputs", 0, "y0"), -0.5), "$.outputs[0].y0"),
    "delay negative": (_set(("inputs", 0, "delay"), -1), "$.inputs[0].delay"),
    "delay fractional": (_set(("inputs", 0, "delay"), 1.5), "$.inputs[0].delay"),
    "delay a float whole number": (_set(("inputs", 0, "delay"), 1.0), "$.inputs[0].delay"),
    "delay too long": (_set(("inputs", 0, "delay"), 1001), "$.inputs[0].delay"),
    "delay huge": (_set(("inputs", 0, "delay"), 10**400), "$.inputs[0].delay"),
    "time unknown": (_set(("time",), "sampled"), "$.time"),
    "A not square": (_set(("A",), [[0.9, 0.0]]), "$.A"),
    "A ragged": (_set(("A",), [[0.9, 0.0], [0.1]]), "$.A[1]"),
    "A empty": (_set(("A",), []), "$.A"),
    "A entry a string": (_set(("A",), [[0.9, "0"], [0.1, 0.8]]), "$.A[0][1]"),
    "A entry NaN": (_set(("A",), [[0.9, 0.0], [float("nan"), 0.8]]), "$.A[1][0]"),
    "A row not a list": (_set(("A",), [[0.9, 0.0], 0.8]), "$.A[1]"),
    "B columns": (_set(("B",), [[0.01], [0.0]]), "$.B"),
    "C rows": (_set(("C",), [[1.0, 0.5], [0.0, 1.0]]), "$.C"),
    "D shape": (_set(("D",), [[0.0]]), "$.D"),
    "x0 length": (_set(("x0",), [0.0]), "$.x0"),
    "x0 entry infinite": (_set(("x0",), [0.0, float("inf")]), "$.x0[1]"),
    "state names count": (_set(("state_names",), ["a"]), "$.state_names"),
    "state names repeated": (_set(("state_names",), ["a", "a"]), "$.state_names[1]"),
    "state name not a string": (_set(("state_names",), ["a", 2]), "$.state_names[1]"),
    "H not a list": (_set(("H",), {"a": 1}), "$.H"),
    "G entry a string": (_set(("G",), [["1"]]), "$.G[0][0]"),
    "subsystem index negative": (_set(("subsystems",), [{"states": [-1], "inputs": [], "outputs": []}]), "$.subsystems[0].states[0]"),
    "subsystem unknown key": (_set(("subsystems",), [{"states": [0], "inputs": [], "outputs": [], "x": 1}]), "$.subsystems[0].x"),
    "disturbance unknown key": (_set(("disturbance",), {"Bw": [[1.0]], "Q": [[1.0]]}), "$.disturbance.Q"),
    "callable with matrices": (_set(("A",), [[1.0]], _callable), "$.A"),
    "callable without x0": (_drop(("x0",), _callable), "$.x0"),
    "callable x0 empty": (_set(("x0",), [], _callable), "$.x0"),
    "callable discrete": (_set(("time",), "discrete", _callable), "$.time"),
    "callable without a colon": (_set(("dynamics",), "tank.f", _callable), "$.dynamics"),
    "callable with a bad module": (_set(("output",), "tank-model:g", _callable), "$.output"),
    "callable not a string": (_set(("output",), ["tank", "g"], _callable), "$.output"),
    "callable delay": (_set(("inputs", 0, "delay"), 1, _callable), "$.inputs[0].delay"),
}


@pytest.mark.parametrize("mutate, field", MALFORMED.values(), ids=MALFORMED.keys())
def test_malformed_file_is_refused_naming_its_field(tmp_path, mutate, field):
    with pytest.raises(PlantFileError) as err:
        _load(tmp_path, mutate())
    assert err.value.field == field


FILE_FAULTS = {
    "duplicate key": b'{"format": "fieldloop.plant/2", "name": "a", "name": "b"}',
    "not UTF-8": b'{"format": "\xff"}',
    "not JSON": b'{"format": ',
    "nested too deeply": b"[" * 100_000 + b"]" * 100_000,
}


@pytest.mark.parametrize("data", FILE_FAULTS.values(), ids=FILE_FAULTS.keys())
def test_file_that_is_not_strict_json_is_refused_at_the_root(tmp_path, data):
    path = tmp_path / "plant.json"
    path.write_bytes(data)
    with pytest.raises(PlantFileError) as err:
        load_plant_description(path)
    assert err.value.field == "$"


def test_file_larger_than_the_limit_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    monkeypatch.setattr(plant_file, "MAX_FILE_BYTES", 100)
    path = _write(tmp_path, _linear())
    assert os.path.getsize(path) > 100
    with pytest.raises(PlantFileError) as err:
        load_plant_description(path)
    assert err.value.field == "$" and "100" in err.value.reason


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_bounded_read_stops_at_the_limit_on_a_file_without_a_size():
    with pytest.raises(StrictJsonError):
        read_bounded("/dev/zero", 1000)


def test_missing_file_is_refused_at_the_root(tmp_path):
    with pytest.raises(PlantFileError) as err:
        load_plant_description(tmp_path / "absent.json")
    assert err.value.field == "$" and "cannot read" in err.value.reason


# --- descriptions built in code --------------------------------------------------------------


def test_description_built_in_code_is_checked_with_file_paths():
    desc = parse_plant_description(_linear())
    bad = PlantDescription(desc.name, desc.Ts, desc.inputs, (PlantSignal("Level", "m", 0, 2, 3.0),),
                           desc.x0, desc.state_names, desc.dynamics)
    with pytest.raises(PlantFileError) as err:
        check_plant_description(bad)
    assert err.value.field == "$.outputs[0].y0"


def test_writer_refuses_an_invalid_description(tmp_path):
    desc = parse_plant_description(_linear())
    bad = PlantDescription(desc.name, -1.0, desc.inputs, desc.outputs, desc.x0, desc.state_names, desc.dynamics)
    with pytest.raises(PlantFileError):
        dump_plant_description(bad, tmp_path / "bad.json")


# --- delays as states ------------------------------------------------------------------------


def _simulate(dyn: LinearDynamics, du: np.ndarray, steps: int) -> np.ndarray:
    x = np.zeros(dyn.A.shape[0])
    ys = []
    for _ in range(steps):
        ys.append(dyn.C @ x + dyn.D @ du)
        x = dyn.A @ x + dyn.B @ du
    return np.array(ys)


def test_delay_states_shift_the_step_response_by_the_input_and_output_delays():
    desc = parse_plant_description(_linear())
    undelayed = parse_plant_description(_set(("outputs", 0, "delay"), 0, _set(("inputs", 0, "delay"), 0))())
    dyn, names = delay_states(desc)
    base, _ = delay_states(undelayed)
    du = np.array([1.0, 0.0])
    shifted, reference = _simulate(dyn, du, 40), _simulate(base, du, 40)
    np.testing.assert_allclose(shifted[3:], reference[:-3], atol=1e-12)  # 1 + 2 samples
    np.testing.assert_allclose(shifted[:3], 0.0, atol=1e-12)
    assert names == ("x1", "x2", "Valve_z1", "Level_z1", "Level_z2")


def test_delay_states_of_a_plant_without_delays_are_its_own():
    desc = parse_plant_description({**_linear(), "time": "continuous", "inputs": [
        {**s, "delay": 0} for s in _linear()["inputs"]], "outputs": [{**_linear()["outputs"][0], "delay": 0}]})
    dyn, names = delay_states(desc)
    assert dyn is desc.dynamics and names == desc.state_names


def test_delay_states_keep_a_direct_feedthrough_behind_the_delays():
    document = {**_linear(), "D": [[2.0, 0.0]]}
    dyn, _ = delay_states(parse_plant_description(document))
    y = _simulate(dyn, np.array([1.0, 0.0]), 6)
    # input delay 1 + output delay 2: D acts from sample 3 on
    np.testing.assert_allclose(y[:3, 0], 0.0, atol=1e-12)
    assert y[3, 0] == pytest.approx(2.0, abs=1e-12)


# --- any input: a description or a PlantFileError naming a field ----------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


def _paths(value, prefix=()):
    """Every (key or index) path inside a JSON value."""
    yield prefix
    if isinstance(value, dict):
        for key, child in value.items():
            yield from _paths(child, prefix + (key,))
    elif isinstance(value, list):
        for index, child in enumerate(value):
            yield from _paths(child, prefix + (index,))


def _replaced(document, path, value):
    if not path:
        return value
    out = copy.deepcopy(document)
    target = out
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return out


def _parses_or_names_a_field(document):
    try:
        desc = parse_plant_description(document)
    except PlantFileError as exc:
        assert exc.field.startswith("$") and exc.reason
        return
    assert isinstance(desc, PlantDescription)
    check_plant_description(desc)


@settings(deadline=None)
@given(JSON_VALUES)
def test_any_json_value_gives_a_description_or_a_plant_file_error(document):
    _parses_or_names_a_field(document)


@settings(deadline=None)
@given(st.sampled_from([_linear, _callable]), st.data(), JSON_VALUES)
def test_a_valid_file_with_any_field_replaced_gives_a_description_or_a_plant_file_error(base, data, value):
    document = base()
    path = data.draw(st.sampled_from(list(_paths(document))))
    _parses_or_names_a_field(_replaced(document, path, value))


@settings(deadline=None)
@given(st.binary(max_size=100))
def test_any_bytes_give_a_description_or_a_plant_file_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("bytes") / "plant.json"
    path.write_bytes(data)
    with pytest.raises(PlantFileError):
        load_plant_description(path)  # 100 bytes cannot hold a whole valid plant (it needs about 200)
