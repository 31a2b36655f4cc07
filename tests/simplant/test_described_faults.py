"""A described plant's node fails, saturates and keeps watch like the boiler's (linear_2x2,
exchanges every 1 s of plant time; faults name the description's signals)."""

from dataclasses import replace

import can
import pytest

from protocol.codec import MessageCodec, Receiver
from protocol.e2e import E2EStatus
from protocol.plant_dbc import plant_database
from simplant.described import described_node
from simplant.faults import FaultSchedule, FaultWindow
from simplant.plant_scenario import OutputStep, PlantScenario
from tests.simplant.described_plants import Controller, linear_2x2

SENSORS, FEEDBACK, HEARTBEAT = 0x100, 0x180, 0x701


@pytest.fixture
def plant():
    desc = linear_2x2()
    db, contract = plant_database(desc)
    return desc, db, contract


def _run(plant, bus_pair, times, command=None, **node_options):
    """Exchanges at ``times``; ``command`` (by input name) sent after the first. Returns the
    node, the runtime's side and the frames received at each exchange."""
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract, **node_options)
    runtime = Controller(bus_pair[1], db, desc, contract)
    frames = []
    for k, t in enumerate(times):
        node.advance_to(float(t))
        frames.append(runtime.receive())
        if k == 0 and command:
            runtime.command(command)
    return node, runtime, frames


def _signal(plant, qualified):
    message, _, signal = qualified.partition(".")
    return plant[1].get_message_by_name(message).get_signal_by_name(signal)


def test_a_failed_sensor_reads_below_its_declared_range(plant, bus_pair):
    faults = FaultSchedule((FaultWindow("sensor_fail", 2.0, 5.0, target="y1"),))
    node, runtime, frames = _run(plant, bus_pair, range(7), faults=faults)
    y1 = [runtime.readings(f)["y1"] for f in frames]
    y2 = [runtime.readings(f)["y2"] for f in frames]
    dbc_minimum = _signal(plant, "PlantSensors1.y1").minimum
    assert dbc_minimum < 0.0  # the generated DBC's headroom below the declared 0..10 m
    assert y1[2:5] == [pytest.approx(dbc_minimum)] * 3
    assert y1[:2] + y1[5:] == pytest.approx([3.0] * 4, abs=1e-3)  # alive before and after
    assert y2 == pytest.approx([4.0] * 7, abs=1e-3)  # the other transmitter is untouched


def test_a_frozen_sensor_repeats_its_last_reading_while_its_frames_keep_coming(plant, bus_pair):
    faults = FaultSchedule((FaultWindow("sensor_frozen", 3.0, 8.0, target="y1"),))
    node, runtime, frames = _run(plant, bus_pair, range(10), command={"u1": 2.0}, faults=faults)
    y1 = [runtime.readings(f)["y1"] for f in frames]
    assert y1[3:8] == [y1[2]] * 5 and y1[2] > 3.1  # the plant moved, the reading did not
    assert y1[8] == pytest.approx(node.history_y[8][0], abs=1e-3)  # thawed
    receiver = Receiver(MessageCodec(plant[1], "PlantSensors1"))
    statuses = [receiver.receive(bytes(m.data)).status for f in frames for m in f if m.arbitration_id == SENSORS]
    assert statuses == [E2EStatus.OK] * 10  # fresh frames, counter counting


def test_a_stuck_actuator_ignores_its_commands_and_its_feedback_says_where_it_is(plant, bus_pair):
    faults = FaultSchedule((FaultWindow("actuator_stuck", 0.0, target="u1"),))
    node, runtime, frames = _run(plant, bus_pair, range(4), command={"u1": 2.0, "u2": 3.0}, faults=faults)
    assert node.u == pytest.approx((1.0, 3.0), abs=1e-3)  # u1 stayed at u0; u2 followed
    assert runtime.feedback(frames[-1]) == pytest.approx({"u1": 1.0, "u2": 3.0}, abs=1e-3)


def test_an_actuator_stuck_at_a_position_moves_there_on_the_next_command(plant, bus_pair):
    faults = FaultSchedule((FaultWindow("actuator_stuck", 2.0, target="u2", position=0.5),))
    node, runtime, frames = _run(plant, bus_pair, range(2), command={"u2": 3.0}, faults=faults)
    assert node.u[1] == pytest.approx(3.0, abs=1e-3)
    node.advance_to(2.0)
    runtime.command({"u2": 3.0})
    node.advance_to(3.0)
    assert node.u[1] == 0.5 and runtime.feedback(runtime.receive())["u2"] == pytest.approx(0.5, abs=1e-3)


def test_frame_loss_silences_sensors_and_feedback_but_not_the_heartbeat(plant, bus_pair):
    faults = FaultSchedule((FaultWindow("frame_loss", 2.0, 4.0),))
    node, runtime, frames = _run(plant, bus_pair, range(6), faults=faults)
    ids = [sorted(m.arbitration_id for m in f) for f in frames]
    assert ids[2] == ids[3] == [HEARTBEAT]
    assert ids[0] == ids[1] == ids[4] == ids[5] == [SENSORS, FEEDBACK, HEARTBEAT]
    assert len(node.history_t) == 6  # the plant itself ran on


def test_a_frozen_frame_is_repeated_byte_for_byte(plant, bus_pair):
    faults = FaultSchedule((FaultWindow("frame_frozen", 2.0, 4.0),))
    node, runtime, frames = _run(plant, bus_pair, range(5), command={"u1": 2.0}, faults=faults)
    sensor = [bytes(m.data) for f in frames for m in f if m.arbitration_id == SENSORS]
    assert sensor[2] == sensor[3] == sensor[1] and sensor[4] != sensor[1]


def test_the_heartbeat_is_sent_only_when_the_contract_has_one(plant, bus_pair):
    desc, db, contract = plant
    _, _, with_heartbeat = _run(plant, bus_pair, range(3))
    _, _, without = _run((desc, db, replace(contract, heartbeat=None)), bus_pair, range(3))
    assert [sum(m.arbitration_id == HEARTBEAT for m in f) for f in with_heartbeat] == [1, 1, 1]
    assert not any(m.arbitration_id == HEARTBEAT for f in without for m in f)
    heartbeat = MessageCodec(db, "Heartbeat_Plant")
    assert heartbeat.decode(bytes(with_heartbeat[0][-1].data)) == {"NodeState": 5}  # OPERATIONAL


def test_actuators_go_to_their_safe_values_when_commands_stop(plant, bus_pair):
    # An exchange reads the frames, and checks the silence, at the plant time it starts from:
    # the command sent after the exchange at t = 0 is taken at plant time 0.
    node, runtime, _ = _run(plant, bus_pair, range(6), command={"u1": 2.0, "u2": 3.0},
                            watchdog_s=4.5, safe_u={"u1": 0.0})
    assert not node.watchdog_tripped and node.u == pytest.approx((2.0, 3.0), abs=1e-3)  # 4 s silent
    node.advance_to(6.0)  # 5 s silent
    assert node.watchdog_tripped and node.u[0] == 0.0
    assert node.u[1] == pytest.approx(3.0, abs=1e-3)  # no safe value: holds
    runtime.command({"u1": 1.5, "u2": 3.0})
    node.advance_to(7.0)
    assert not node.watchdog_tripped and node.u[0] == pytest.approx(1.5, abs=1e-3)
    assert node.watchdog_trips == 1


def test_an_unknown_safe_actuator_is_refused(plant, bus_pair):
    desc, db, contract = plant
    with pytest.raises(ValueError, match="u9"):
        described_node(bus_pair[0], db, desc, contract, safe_u={"u9": 1.0})


def test_a_transmitter_saturates_at_its_declared_range_not_the_wire_s(plant, bus_pair):
    scenario = PlantScenario(output_steps=(OutputStep(1.0, "y1", 8.0),))  # 3 m + 8 m, past 10 m
    node, runtime, frames = _run(plant, bus_pair, range(3), scenario=scenario)
    assert _signal(plant, "PlantSensors1.y1").maximum > 10.5  # the wire could carry more
    assert runtime.readings(frames[2])["y1"] == pytest.approx(10.0, abs=1e-3)
    assert node.history_y[2][0] == pytest.approx(11.0)  # the truth is not clipped
    assert node.counters().sensor_saturations == 2


def test_a_corrupted_command_is_counted_and_the_last_good_one_held(plant, bus_pair):
    desc, db, contract = plant
    node, runtime, _ = _run(plant, bus_pair, range(2), command={"u1": 2.0})
    codec = MessageCodec(db, "PlantActuators1")
    frame = bytearray(codec.encode({"u1": 4.0, "u2": 4.0}, 1))
    frame[3] ^= 0x01
    bus_pair[1].send(can.Message(arbitration_id=codec.frame_id, data=bytes(frame), is_extended_id=False))
    node.advance_to(2.0)
    assert node.u == pytest.approx((2.0, 2.0), abs=1e-3) and node.counters().integrity_errors == 1


def test_a_remote_frame_is_neither_a_command_nor_an_integrity_error(plant, bus_pair):
    node, _, _ = _run(plant, bus_pair, range(1))
    bus_pair[1].send(can.Message(arbitration_id=0x200, is_remote_frame=True, dlc=8, is_extended_id=False))
    node.advance_to(1.0)
    assert node.counters().integrity_errors == 0 and node.counters().frames_rx == 1


def test_in_sync_mode_the_plant_answers_each_sync_with_one_period(plant, bus_pair):
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract)
    sync = MessageCodec(db, "Sync")
    assert not node.serve_sync(desc.Ts, timeout_s=0.01)
    for k in range(3):
        bus_pair[1].send(can.Message(arbitration_id=sync.frame_id, data=bytes([k]), is_extended_id=False))
        assert node.serve_sync(desc.Ts, timeout_s=1.0)
    assert node.t == pytest.approx(3.0)
    ids = [m.arbitration_id for m in Controller(bus_pair[1], db, desc, contract).receive()]
    assert ids.count(SENSORS) == ids.count(FEEDBACK) == 3


def test_without_a_sync_message_there_is_no_sync_mode(plant, bus_pair):
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, replace(contract, sync=None))
    with pytest.raises(ValueError, match="no SYNC"):
        node.serve_sync(desc.Ts, timeout_s=0.01)


def test_a_contract_that_does_not_fit_the_plant_is_refused(plant, bus_pair):
    desc, db, contract = plant
    with pytest.raises(ValueError, match="contract has 1 sensors, plant 'triangular_2x2' has 2 outputs"):
        described_node(bus_pair[0], db, desc, replace(contract, sensors=contract.sensors[:1]))
