"""The DBC generated from a plant description, and the binding map of a user's own DBC."""

import json
from pathlib import Path

import cantools
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldloop_cli.dbc_command import dbc
from protocol.bus_contract import (
    BindingMapError,
    BusContract,
    contract_from_binding_map,
    load_binding_map,
)
from protocol.codec import MessageCodec
from protocol.database import E2E_SIGNALS, e2e_data_id, feedback_signals, load_database, resolve_signal
from protocol.plant_dbc import (
    HEADROOM_COUNTS,
    RUNTIME_MESSAGES,
    SIGNAL_BITS,
    plant_contract,
    plant_database,
    plant_dbc_text,
    signal_conversion,
)
from protocol.plant_file import (
    PlantFileError, PlantSignal, load_plant_description, parse_plant_description, plant_description_document,
)
from runtime.io_map import runtime_io

REPO = Path(__file__).resolve().parents[2]
WOOD_BERRY = REPO / "examples" / "plants" / "wood_berry.json"
BOILER = load_database()


def _signal(name, lo, hi, nominal, unit="u", description=""):
    return {"name": name, "unit": unit, "min": lo, "max": hi, "y0": nominal, "description": description}


def _plant(m=4, p=7):
    """m inputs and p outputs (more than one frame of each), ranges of different signs and sizes."""
    inputs = [{"name": f"Valve{j}", "unit": "%", "min": -50.0 * j, "max": 100.0 + j, "u0": 10.0,
               "description": f"Valve {j} position"} for j in range(m)]
    outputs = [_signal(f"Temp{i}", 250.0 + i, 550.0 * (i + 1), 300.0 + i, "degC", f"Temperature {i}") for i in range(p)]
    return parse_plant_description({
        "format": "fieldloop.plant/2", "name": "many", "Ts": 1.0, "inputs": inputs, "outputs": outputs,
        "time": "continuous", "A": [[-1.0]], "B": [[1.0] * m], "C": [[1.0]] * p,
    })


@pytest.fixture(scope="module")
def many():
    desc = _plant()
    db, contract = plant_database(desc)
    return desc, db, contract


def _plant_messages(db):
    return [m for m in db.messages if m.name not in RUNTIME_MESSAGES]


def _signals_of(desc, contract):
    """(PlantSignal, qualified name) for every sensor, actuator and feedback signal."""
    return ([(s, q) for s, q in zip(desc.outputs, contract.sensors)]
            + [(s, q) for s, q in zip(desc.inputs, contract.actuators)]
            + [(s, q) for s, q in zip(desc.inputs, contract.feedback)])


# --- layout ----------------------------------------------------------------------------------


def test_plant_frames_are_classic_8_byte_frames_with_the_boiler_e2e_layout(many):
    _, db, _ = many
    for message in _plant_messages(db):
        assert message.length == 8 and not message.is_extended_frame and not message.is_fd
        assert e2e_data_id(message) is not None  # also checks CRC 0|8 and counter 8|4, Intel, unsigned
        crc, counter = message.get_signal_by_name("E2E_CRC"), message.get_signal_by_name("E2E_Counter")
        assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4)


def test_application_signals_are_16_bit_intel_unsigned_three_per_frame(many):
    _, db, _ = many
    for message in _plant_messages(db):
        application = [s for s in message.signals if s.name not in E2E_SIGNALS]
        assert 1 <= len(application) <= 3
        assert [s.start for s in application] == [12, 28, 44][:len(application)]
        for s in application:
            assert (s.length, s.byte_order, s.is_signed) == (SIGNAL_BITS, "little_endian", False)


def test_signals_that_do_not_fit_one_frame_take_more_frames(many):
    _, db, contract = many
    names = [m.name for m in _plant_messages(db)]
    assert names == ["PlantSensors1", "PlantSensors2", "PlantSensors3", "PlantActuatorFeedback1",
                     "PlantActuatorFeedback2", "PlantActuators1", "PlantActuators2"]
    assert contract.sensors[3] == "PlantSensors2.Temp3" and contract.actuators[3] == "PlantActuators2.Valve3"


def test_frame_ids_sort_sensors_before_feedback_before_actuators_and_below_the_runtime_status(many):
    _, db, _ = many
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids["PlantSensors1"] == 0x100 and ids["PlantActuatorFeedback1"] == 0x180 and ids["PlantActuators1"] == 0x200
    assert ids["Sync"] < ids["PlantSensors3"] < ids["PlantActuatorFeedback1"] < ids["PlantActuators2"] < ids["RuntimeStatus"]
    assert len(set(ids.values())) == len(ids)


def test_largest_plant_fits_with_distinct_frame_ids_and_data_ids():
    desc = _plant(m=64, p=64)
    db, _ = plant_database(desc)
    assert len(_plant_messages(db)) == 22 * 3
    assert len({m.frame_id for m in db.messages}) == len(db.messages)
    ids = [e2e_data_id(m) for m in db.messages if e2e_data_id(m) is not None]
    assert len(set(ids)) == len(ids)


def test_all_data_ids_share_the_runtime_high_byte_and_differ_in_the_low_byte(many):
    _, db, _ = many
    ids = [e2e_data_id(m) for m in db.messages if e2e_data_id(m) is not None]
    assert {i >> 8 for i in ids} == {e2e_data_id(BOILER.get_message_by_name("RuntimeStatus")) >> 8}
    assert len({i & 0xFF for i in ids}) == len(ids) and 0 not in {i & 0xFF for i in ids}


def test_generated_text_reads_back_strictly_as_the_same_database(many):
    desc, db, _ = many
    again = cantools.database.load_string(plant_dbc_text(desc), database_format="dbc", strict=True)
    assert [(m.name, m.frame_id, [s.name for s in m.signals]) for m in again.messages] == \
        [(m.name, m.frame_id, [s.name for s in m.signals]) for m in db.messages]


# --- ranges, scaling, round trip -------------------------------------------------------------


def test_sensor_and_feedback_ranges_have_headroom_on_each_side(many):
    desc, db, contract = many
    for signal, qualified in _signals_of(desc, contract):
        if qualified in contract.actuators:
            continue
        ref = resolve_signal(db, qualified)
        span = signal.maximum - signal.minimum
        headroom = HEADROOM_COUNTS * span / (2**16 - 1 - 2 * HEADROOM_COUNTS)
        assert ref.minimum == pytest.approx(signal.minimum - headroom, rel=1e-12, abs=1e-9 * span)
        assert ref.maximum == pytest.approx(signal.maximum + headroom, rel=1e-12, abs=1e-9 * span)
        assert headroom / span == pytest.approx(0.0714, abs=1e-4)  # 7.1 % of the span
        assert ref.scale == pytest.approx(span / 57343, rel=1e-12)


def test_actuator_commands_declare_exactly_the_actuator_range_on_the_feedback_grid(many):
    desc, db, contract = many
    for signal, command, fb in zip(desc.inputs, contract.actuators, contract.feedback):
        ref, fb_ref = resolve_signal(db, command), resolve_signal(db, fb)
        assert (ref.minimum, ref.maximum) == (signal.minimum, signal.maximum)
        assert (ref.scale, ref.offset) == (fb_ref.scale, fb_ref.offset)


def test_declared_limits_encode_to_whole_raw_codes_inside_the_headroom(many):
    desc, _, _ = many
    for signal in desc.outputs + desc.inputs:
        scale, offset, _, _ = signal_conversion(signal)
        assert (signal.minimum - offset) / scale == pytest.approx(HEADROOM_COUNTS, abs=1e-6)
        assert (signal.maximum - offset) / scale == pytest.approx(2**16 - 1 - HEADROOM_COUNTS, abs=1e-6)


def test_values_at_the_declared_limits_round_trip_through_cantools(many):
    desc, db, contract = many
    for signal, qualified in _signals_of(desc, contract):
        message_name, name = qualified.split(".")
        message = db.get_message_by_name(message_name)
        ref = resolve_signal(db, qualified)
        # The limits are raw codes (a float rounding apart); any other value is within half a code.
        for value, tolerance in ((signal.minimum, 1e-6), (signal.maximum, 1e-6), (signal.nominal, 0.5)):
            values = {s.name: (value if s.name == name else (s.minimum if s.name not in E2E_SIGNALS else 0))
                      for s in message.signals}
            decoded = message.decode(message.encode(values, strict=True))
            assert decoded[name] == pytest.approx(value, abs=ref.scale * tolerance)


def test_values_at_the_declared_limits_round_trip_through_the_e2e_codec(many):
    desc, db, contract = many
    for signal, qualified in _signals_of(desc, contract):
        message_name, name = qualified.split(".")
        codec = MessageCodec(db, message_name)
        others = {n: resolve_signal(db, f"{message_name}.{n}").maximum for n in codec.signal_names}
        for value in (signal.minimum, signal.maximum):
            decoded = codec.decode(codec.encode({**others, name: value}, counter=3))
            assert decoded[name] == pytest.approx(value, abs=resolve_signal(db, qualified).scale * 1e-6)


# --- what the runtime sees -------------------------------------------------------------------


def test_runtime_io_lists_the_plant_outputs_as_inputs_and_the_plant_inputs_as_outputs_in_model_order(many):
    desc, db, contract = many
    io = runtime_io(db)
    assert io.inputs == contract.sensors
    assert [q.split(".")[1] for q in io.inputs] == [s.name for s in desc.outputs]
    assert io.outputs == contract.actuators
    assert [q.split(".")[1] for q in io.outputs] == [s.name for s in desc.inputs]
    assert io.feedback == contract.feedback


def test_feedback_of_attributes_link_each_feedback_signal_to_its_actuator(many):
    _, db, contract = many
    assert feedback_signals(db) == dict(zip(contract.actuators, contract.feedback))


def test_plant_heartbeat_and_sync_are_in_the_contract_and_the_dbc(many):
    _, db, contract = many
    assert contract.heartbeat == "Heartbeat_Plant" and contract.sync == "Sync"
    assert db.get_message_by_name("Heartbeat_Plant").senders == ["Plant"]
    assert db.get_message_by_name("Sync").senders == ["Runtime"]


def _message_facts(message):
    return (
        message.frame_id, message.length, message.senders, message.comment, e2e_data_id(message),
        [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum,
          s.unit, s.receivers, s.comment, dict(s.choices or {})) for s in message.signals],
    )


@pytest.mark.parametrize("name", RUNTIME_MESSAGES)
def test_runtime_messages_are_identical_to_the_boiler_dbc(many, name):
    _, db, _ = many
    assert _message_facts(db.get_message_by_name(name)) == _message_facts(BOILER.get_message_by_name(name))


def test_units_and_comments_come_from_the_description(many):
    desc, db, contract = many
    sensor = db.get_message_by_name("PlantSensors1").get_signal_by_name("Temp0")
    assert sensor.unit == "degC" and sensor.comment.startswith("Temperature 0;")
    assert "declared range 250.0..550.0 degC" in sensor.comment
    feedback = resolve_signal(db, contract.feedback[1])
    assert feedback.unit == "%"
    assert "many" in db.nodes[0].comment


def test_wood_berry_contract_carries_its_two_compositions_and_two_flows():
    desc = load_plant_description(WOOD_BERRY)
    db, contract = plant_database(desc)
    assert contract == BusContract(
        sensors=("PlantSensors1.xD", "PlantSensors1.xB"),
        actuators=("PlantActuators1.Reflux", "PlantActuators1.Steam"),
        feedback=("PlantActuatorFeedback1.RefluxFb", "PlantActuatorFeedback1.SteamFb"),
        heartbeat="Heartbeat_Plant", sync="Sync",
    )
    assert resolve_signal(db, "PlantSensors1.xD").unit == "mol%"
    assert "delayed 1 sample" in db.get_message_by_name("PlantActuators1").get_signal_by_name("Reflux").comment


def test_dbc_command_writes_a_dbc_the_database_loader_reads(tmp_path):
    out = tmp_path / "wb.dbc"
    result = CliRunner().invoke(dbc, ["--plant-file", str(WOOD_BERRY), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "PlantSensors1.xD" in result.output
    db = load_database(out)
    assert runtime_io(db).outputs == ("PlantActuators1.Reflux", "PlantActuators1.Steam")


def test_dbc_command_names_the_field_of_a_bad_plant_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**json.loads(WOOD_BERRY.read_text()), "Ts": -1}), encoding="utf-8")
    result = CliRunner().invoke(dbc, ["--plant-file", str(bad), "-o", str(tmp_path / "x.dbc")])
    assert result.exit_code != 0 and "$.Ts" in result.output and not (tmp_path / "x.dbc").exists()


# --- the binding map of a user's own DBC -----------------------------------------------------


def _boiler_plant():
    """Two of the boiler's loops, described with the transmitter and actuator ranges (each
    transmitter's strictly inside its DBC signal's: the DBC's ends are failure readings)."""
    return parse_plant_description({
        "format": "fieldloop.plant/2", "name": "boiler", "Ts": 6.0,
        "inputs": [{"name": "Feedwater", "unit": "kg/s", "min": 0, "max": 120, "u0": 55.27},
                   {"name": "Firing", "unit": "1", "min": 0, "max": 1, "u0": 0.4}],
        "outputs": [{"name": "Level", "unit": "m", "min": 0.05, "max": 2, "y0": 1},
                    {"name": "Pressure", "unit": "MPa", "min": 4.5, "max": 10, "y0": 6.306}],
        "time": "continuous", "A": [[-1.0]], "B": [[1.0, 1.0]], "C": [[1.0], [1.0]],
    })


def test_a_transmitter_range_reaching_the_dbc_signals_end_is_refused():
    mapping = _boiler_map()
    doc = plant_description_document(_boiler_plant())
    doc["outputs"][0]["min"] = 0.0  # BoilerSensors.DrumLevel starts at 0: no room below
    with pytest.raises(BindingMapError, match=r"\$\.sensors\.Level: .*no room"):
        contract_from_binding_map(load_database(), parse_plant_description(doc), mapping)


def _boiler_map():
    return {
        "sensors": {"Level": "BoilerSensors.DrumLevel", "Pressure": "BoilerSensors.HeaderPressure"},
        "actuators": {"Feedwater": "BoilerActuators.FeedwaterFlow", "Firing": "BoilerActuators.FiringRate"},
        "heartbeat": "Heartbeat_Plant", "sync": "Sync",
    }


def test_binding_map_on_the_boiler_dbc_gives_the_contract_with_the_dbc_feedback():
    contract = contract_from_binding_map(BOILER, _boiler_plant(), _boiler_map())
    assert contract == BusContract(
        sensors=("BoilerSensors.DrumLevel", "BoilerSensors.HeaderPressure"),
        actuators=("BoilerActuators.FeedwaterFlow", "BoilerActuators.FiringRate"),
        feedback=("BoilerActuatorFeedback.FeedwaterFlowFb", "BoilerActuatorFeedback.FiringRateFb"),
        heartbeat="Heartbeat_Plant", sync="Sync",
    )


def test_binding_map_of_a_generated_dbc_gives_its_own_contract(many):
    desc, db, contract = many
    mapping = {"sensors": {s.name: q for s, q in zip(desc.outputs, contract.sensors)},
               "actuators": {s.name: q for s, q in zip(desc.inputs, contract.actuators)},
               "feedback": {s.name: q for s, q in zip(desc.inputs, contract.feedback)},
               "heartbeat": "Heartbeat_Plant", "sync": "Sync"}
    assert contract_from_binding_map(db, desc, mapping) == plant_contract(desc)


def _with(key, value):
    def mutate():
        mapping = _boiler_map()
        mapping[key] = value
        return mapping
    return mutate


def _with_entry(key, name, value):
    def mutate():
        mapping = _boiler_map()
        mapping[key] = {**mapping.get(key, {}), name: value}
        return mapping
    return mutate


def _without_entry(key, name):
    def mutate():
        mapping = _boiler_map()
        del mapping[key][name]
        return mapping
    return mutate


BAD_MAPS = {
    "not an object": (lambda: ["BoilerSensors.DrumLevel"], "$"),
    "no sensors": (lambda: {k: v for k, v in _boiler_map().items() if k != "sensors"}, "$.sensors"),
    "unknown key": (_with("loops", {}), "$.loops"),
    "sensors not an object": (_with("sensors", ["BoilerSensors.DrumLevel"]), "$.sensors"),
    "output unbound": (_without_entry("sensors", "Pressure"), "$.sensors.Pressure"),
    "input unbound": (_without_entry("actuators", "Firing"), "$.actuators.Firing"),
    "not a plant signal": (_with_entry("sensors", "Flow", "BoilerSensors.HeaderLoad"), "$.sensors.Flow"),
    "value not a string": (_with_entry("sensors", "Level", 5), "$.sensors.Level"),
    "no dot": (_with_entry("sensors", "Level", "DrumLevel"), "$.sensors.Level"),
    "unknown message": (_with_entry("sensors", "Level", "Drum.Level"), "$.sensors.Level"),
    "unknown signal": (_with_entry("sensors", "Level", "BoilerSensors.Level"), "$.sensors.Level"),
    "not E2E protected": (_with_entry("sensors", "Level", "Sync.SyncCounter"), "$.sensors.Level"),
    "sensor sent by the runtime": (_with_entry("sensors", "Level", "BoilerActuators.SprayFlow"), "$.sensors.Level"),
    "sensor is feedback": (_with_entry("sensors", "Level", "BoilerActuatorFeedback.SprayFlowFb"), "$.sensors.Level"),
    "actuator sent by the plant": (_with_entry("actuators", "Firing", "BoilerSensors.SteamTemp"), "$.actuators.Firing"),
    "actuator is the runtime status": (_with_entry("actuators", "Firing", "RuntimeStatus.CycleCounter"), "$.actuators.Firing"),
    "range too small": (_with_entry("sensors", "Level", "BoilerActuators.FiringRate"), "$.sensors.Level"),
    "unit differs": (_with_entry("sensors", "Pressure", "BoilerSensors.SteamTemp"), "$.sensors.Pressure"),
    "bound twice": (_with_entry("actuators", "Firing", "BoilerActuators.FeedwaterFlow"), "$.actuators.Firing"),
    "feedback not the linked one": (_with_entry("feedback", "Firing", "BoilerActuatorFeedback.SprayFlowFb"), "$.feedback.Firing"),
    "feedback refused though linked": (_with_entry("feedback", "Firing", None), "$.feedback.Firing"),
    "feedback of no input": (_with_entry("feedback", "Spray", None), "$.feedback.Spray"),
    "no heartbeat though the DBC has one": (_with("heartbeat", None), "$.heartbeat"),
    "heartbeat of the runtime": (_with("heartbeat", "Heartbeat_Runtime"), "$.heartbeat"),
    "heartbeat not a heartbeat": (_with("heartbeat", "BoilerSensors"), "$.heartbeat"),
    "heartbeat not a string": (_with("heartbeat", 1793), "$.heartbeat"),
    "sync not the runtime's": (_with("sync", "RuntimeStatus"), "$.sync"),
}


@pytest.mark.parametrize("mutate, field", BAD_MAPS.values(), ids=BAD_MAPS.keys())
def test_bad_binding_map_is_refused_naming_its_key(mutate, field):
    with pytest.raises(BindingMapError) as err:
        contract_from_binding_map(BOILER, _boiler_plant(), mutate())
    assert err.value.field == field


def test_binding_map_refuses_a_dbc_without_the_runtime_messages():
    text = (REPO / "protocol" / "boiler_header.dbc").read_text(encoding="utf-8")
    db = cantools.database.load_string(text.replace("BO_ 785 CommandAck", "BO_ 785 CommandAnswer"),
                                       database_format="dbc")
    with pytest.raises(BindingMapError) as err:
        contract_from_binding_map(db, _boiler_plant(), _boiler_map())
    assert err.value.field == "$" and "CommandAck" in err.value.reason


def test_binding_map_file_is_read_strictly_and_bounded(tmp_path):
    path = tmp_path / "map.json"
    path.write_text(json.dumps(_boiler_map()), encoding="utf-8")
    assert load_binding_map(path) == _boiler_map()
    path.write_bytes(b'{"sensors": {}, "sensors": {}}')
    with pytest.raises(BindingMapError) as err:
        load_binding_map(path)
    assert err.value.field == "$" and "duplicate" in err.value.reason
    path.write_bytes(b" " * (1024 * 1024 + 1))
    with pytest.raises(BindingMapError) as err:
        load_binding_map(path)
    assert err.value.field == "$"


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=30)
    | st.sampled_from(["BoilerSensors.DrumLevel", "BoilerActuators.FiringRate", "Heartbeat_Plant", "Sync",
                       "BoilerActuatorFeedback.FiringRateFb", "Level", "Firing"]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(
        st.sampled_from(["sensors", "actuators", "feedback", "heartbeat", "sync", "Level", "Pressure",
                         "Feedwater", "Firing"]) | st.text(max_size=8), children, max_size=5),
    max_leaves=20,
)


@settings(deadline=None)
@given(JSON_VALUES)
def test_any_binding_map_gives_a_contract_or_a_binding_map_error(mapping):
    try:
        contract = contract_from_binding_map(BOILER, _boiler_plant(), mapping)
    except BindingMapError as exc:
        assert exc.field.startswith("$") and exc.reason
        return
    assert len(contract.sensors) == 2 and len(contract.actuators) == 2


@settings(deadline=None)
@given(st.sampled_from(["sensors", "actuators", "feedback", "heartbeat", "sync"]), JSON_VALUES)
def test_a_valid_binding_map_with_any_entry_replaced_gives_a_contract_or_a_binding_map_error(key, value):
    mapping = {**_boiler_map(), key: value}
    try:
        contract_from_binding_map(BOILER, _boiler_plant(), mapping)
    except BindingMapError as exc:
        assert exc.field.startswith("$") and exc.reason


@settings(deadline=None)
@given(st.binary(max_size=64))
def test_any_bytes_give_a_binding_map_or_a_binding_map_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("map") / "map.json"
    path.write_bytes(data)
    try:
        assert isinstance(load_binding_map(path), dict)
    except BindingMapError as exc:
        assert exc.field.startswith("$")


def test_signal_conversion_keeps_resolution_of_the_span_over_57343_codes():
    signal = PlantSignal("P", "MPa", 4.0, 10.0, 6.3)
    scale, offset, low, high = signal_conversion(signal)
    assert scale == pytest.approx(6.0 / 57343, rel=1e-12)
    assert np.isclose(low, 4.0 - 4096 * scale) and np.isclose(high, low + 65535 * scale)


def _one_signal_plant(lo, hi):
    return parse_plant_description({
        "format": "fieldloop.plant/2", "name": "one", "Ts": 1.0,
        "inputs": [{"name": "U", "unit": "", "min": lo, "max": hi, "u0": lo}],
        "outputs": [{"name": "Y", "unit": "", "min": lo, "max": hi, "y0": hi}],
        "time": "continuous", "A": [[-1.0]], "B": [[1.0]], "C": [[1.0]],
    })


@settings(deadline=None, max_examples=50)
@given(st.floats(-1e15, 1e15), st.floats(-30, 15))
def test_any_valid_range_round_trips_at_its_limits(lo, log_span):
    hi = lo + 10.0**log_span
    try:
        desc = _one_signal_plant(lo, hi)
    except PlantFileError:  # too narrow for its magnitude, or past the magnitude limit: refused by the reader
        return
    db, contract = plant_database(desc)
    for qualified in (contract.sensors[0], contract.actuators[0], contract.feedback[0]):
        codec = MessageCodec(db, qualified.split(".")[0])
        name = qualified.split(".")[1]
        scale = resolve_signal(db, qualified).scale
        for value in (desc.outputs[0].minimum, desc.outputs[0].maximum):
            decoded = codec.decode(codec.encode({name: value}, counter=0))[name]
            assert decoded == pytest.approx(value, abs=scale * 1e-6)
