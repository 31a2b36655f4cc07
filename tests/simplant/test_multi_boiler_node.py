"""protocol/multi_boiler.dbc and the multi-boiler bus node."""

from pathlib import Path

import can
import numpy as np
import pytest

from protocol.codec import MessageCodec, Receiver
from protocol.database import e2e_data_id, feedback_signals, load_database
from protocol.e2e import E2EStatus
from runtime.io_map import runtime_io
from simplant.boiler_header import KPPH_TO_KG_S
from simplant.multi_boiler import CO_BOILERS, INPUT_NAMES, OUTPUT_NAMES, input_index
from simplant.multi_boiler_node import (
    ACTUATOR_SIGNALS,
    FEEDBACK_SIGNALS,
    SENSOR_SIGNALS,
    MultiBoilerNode,
    load_multi_boiler_database,
)
from simplant.node import LoadStep, Scenario

PROTECTED = [
    "HeaderSensors", "UB1Sensors", "UB2Sensors", "UB3Sensors", "CO1Sensors", "CO2Sensors", "OffGasSensors",
    "UB1ActuatorFeedback", "UB2ActuatorFeedback", "UB3ActuatorFeedback", "CO1ActuatorFeedback",
    "CO2ActuatorFeedback", "UB1Actuators", "UB2Actuators", "UB3Actuators", "CO1Actuators",
    "CO2Actuators", "COFiring", "RuntimeStatus", "RuntimeCommand", "CommandAck",
]
DBC = Path(__file__).resolve().parents[2] / "protocol" / "multi_boiler.dbc"


@pytest.fixture(scope="module")
def db():
    return load_multi_boiler_database()


@pytest.fixture
def buses(request):
    channel = f"mb-node-{request.node.name}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    yield plant_bus, other
    plant_bus.shutdown()
    other.shutdown()


def _frames(bus):
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


def test_dbc_loads_strictly_with_the_protocol_loader():
    db = load_database(DBC)
    unprotected = ["Sync", "RuntimeCommandAuth", "Heartbeat_Plant", "Heartbeat_Runtime"]
    assert sorted(m.name for m in db.messages) == sorted(PROTECTED + unprotected)
    assert sorted(n.name for n in db.nodes) == ["Operator", "Plant", "Runtime"]
    assert all(not m.is_fd and not m.is_extended_frame for m in db.messages)


def test_every_protected_message_has_a_distinct_data_id_with_the_shared_high_byte(db):
    ids = [e2e_data_id(db.get_message_by_name(name)) for name in PROTECTED]
    assert len(set(ids)) == len(ids)
    assert all(i >> 8 == 0x0B for i in ids)
    assert e2e_data_id(db.get_message_by_name("Heartbeat_Plant")) is None


@pytest.mark.parametrize("name", PROTECTED)
def test_every_protected_message_round_trips_through_the_e2e_codec(db, name):
    codec = MessageCodec(db, name)
    values = {}
    for s in db.get_message_by_name(name).signals:
        if s.name in codec.signal_names:
            values[s.name] = s.minimum if s.scale == 1 else round((s.minimum + s.maximum) / 2 / s.scale) * s.scale + 0.0
    frame = codec.encode(values, counter=7)
    receiver = Receiver(codec)
    reception = receiver.receive(frame)
    assert reception.status is E2EStatus.OK
    assert reception.values == pytest.approx(values)
    corrupted = bytearray(codec.encode(values, counter=8))
    corrupted[3] ^= 0x10
    assert receiver.receive(bytes(corrupted)).status is E2EStatus.BAD_CRC


def test_every_actuator_has_a_feedback_signal_and_the_runtime_sees_all_of_them(db):
    links = feedback_signals(db)
    assert set(links) == {signal for signal, _ in ACTUATOR_SIGNALS}
    assert {links[a] for a, _ in ACTUATOR_SIGNALS} == {f for f, _ in FEEDBACK_SIGNALS}
    rio = runtime_io(db)
    assert set(rio.outputs) == set(links)
    assert set(rio.inputs) == {s.signal for s in SENSOR_SIGNALS} | {"HeaderSensors.HeaderLoad", "OffGasSensors.Available"}


def test_node_at_the_operating_point_stays_there_and_sends_every_frame(db, buses):
    plant_bus, other = buses
    node = MultiBoilerNode(plant_bus, db)
    y0 = node.outputs()
    node.advance_to(60.0)
    assert node.outputs() == pytest.approx(y0, rel=1e-9, abs=1e-9)
    frames = _frames(other)
    assert len(frames) == 7 + 5 + 1  # sensors (the off-gas frame too), actuator feedback, heartbeat
    header = MessageCodec(db, "HeaderSensors")
    values = header.decode(bytes(next(f for f in frames if f.arbitration_id == header.frame_id).data))
    assert values["HeaderPressure"] == pytest.approx(6.306, abs=1e-4)
    assert values["HeaderLoad"] == pytest.approx(node.header_load() / KPPH_TO_KG_S, abs=0.125)


def _send_commands(db, bus, commands, counter):
    for message in ("UB1Actuators", "UB2Actuators", "UB3Actuators", "CO1Actuators", "CO2Actuators", "COFiring"):
        codec = MessageCodec(db, message)
        values = {}
        for signal, name in ACTUATOR_SIGNALS:
            if signal.startswith(message + "."):
                values[signal.partition(".")[2]] = round(commands[INPUT_NAMES.index(name)], 4)
        bus.send(can.Message(arbitration_id=codec.frame_id, data=codec.encode(values, counter), is_extended_id=False))


def test_co_burners_keep_their_range_and_slew_rate_whatever_the_command(db, buses):
    plant_bus, other = buses
    node = MultiBoilerNode(plant_bus, db)
    commands = np.array(node.command)
    co1, co2 = (input_index(b, "firing_rate") for b in CO_BOILERS)
    commands[co1], commands[co2] = 1.6, 0.0  # beyond both ends
    start = node.u.copy()
    _send_commands(db, other, commands, counter=0)
    node.advance_to(60.0)
    assert node.u[co1] == pytest.approx(start[co1] + 0.16, abs=1e-12)  # one minute at 0.16/min
    assert node.u[co2] == pytest.approx(max(start[co2] - 0.16, 0.25), abs=1e-12)
    node.advance_to(600.0)
    assert node.u[co1] == 1.0 and node.u[co2] == 0.25
    assert node.counters().co_firing_limited_steps > 0
    fb = MessageCodec(db, "CO1ActuatorFeedback")
    last = [f for f in _frames(other) if f.arbitration_id == fb.frame_id][-1]
    assert fb.decode(bytes(last.data))["FiringRateFb"] == pytest.approx(1.0)


def test_node_applies_a_good_command_and_holds_it_over_a_corrupted_frame(db, buses):
    plant_bus, other = buses
    node = MultiBoilerNode(plant_bus, db)
    commands = np.array(node.command)
    i = input_index("ub2", "spray_flow")
    commands[i] = 3.0
    _send_commands(db, other, commands, counter=0)
    node.advance_to(6.0)
    assert node.u[i] == 3.0
    codec = MessageCodec(db, "UB2Actuators")
    frame = bytearray(codec.encode({"FeedwaterFlow": 50.0, "FiringRate": 0.5, "SprayFlow": 1.0}, 1))
    frame[4] ^= 0x01
    other.send(can.Message(arbitration_id=codec.frame_id, data=bytes(frame), is_extended_id=False))
    node.advance_to(12.0)
    assert node.u[i] == 3.0
    assert node.counters().integrity_errors == 1


def test_natural_gas_used_is_the_integral_of_the_gas_flow(db, buses):
    plant_bus, _ = buses
    node = MultiBoilerNode(plant_bus, db)
    node.advance_to(600.0)
    assert node.natural_gas_used() == pytest.approx(np.full(3, 0.4 * 600.0), rel=1e-12)  # steady


def test_natural_gas_integral_does_not_depend_on_the_integration_step(db, buses):
    plant_bus, other = buses
    scenario = Scenario((LoadStep(30.0, 100.0),))
    used = []
    for step in (0.5, 0.125):
        node = MultiBoilerNode(plant_bus, db, scenario=scenario, step_s=step)
        commands = np.array(node.command)
        commands[input_index("ub1", "firing_rate")] = 0.45
        _send_commands(db, other, commands, counter=0)
        for k in range(1, 51):
            node.advance_to(6.0 * k)
        used.append(node.natural_gas_used())
        assert len(node.history_gas) == 50 and node.history_gas[-1] == pytest.approx(used[-1])
    assert used[0][0] > 0.4 * 300.0 + 5.0  # the step in firing shows
    assert used[0] == pytest.approx(used[1], rel=1e-5)


def test_sensor_frames_carry_the_model_outputs_in_bus_units(db, buses):
    plant_bus, other = buses
    node = MultiBoilerNode(plant_bus, db)
    node.advance_to(6.0)
    frames = {f.arbitration_id: bytes(f.data) for f in _frames(other)}
    y = node.outputs()
    for s in SENSOR_SIGNALS:
        message, _, signal = s.signal.partition(".")
        codec = MessageCodec(db, message)
        value = codec.decode(frames[codec.frame_id])[signal]
        resolution = db.get_message_by_name(message).get_signal_by_name(signal).scale
        assert value == pytest.approx(y[OUTPUT_NAMES.index(s.output)] * s.scale, abs=resolution)
