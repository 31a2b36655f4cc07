"""The plant bus node's wiring is checked against the DBC when the node is built, and the
boiler wiring's fault naming carries over to the multi-boiler node, qualified."""

import pytest

from protocol.codec import MessageCodec
from protocol.errors import UnknownSignalError
from simplant.faults import FaultSchedule, FaultWindow
from simplant.multi_boiler_node import MultiBoilerNode, load_multi_boiler_database
from simplant.node import WIRING, PlantNode
from simplant.node_wiring import NodeWiring, message_plan
from simplant.plant_node import PlantBusNode


def test_a_sensor_message_with_a_signal_bound_to_nothing_is_refused(db):
    without_load = NodeWiring(WIRING.sensors, WIRING.actuators)  # HeaderLoad shares BoilerSensors
    with pytest.raises(ValueError, match=r"BoilerSensors: signals \['HeaderLoad'\] are bound to nothing"):
        message_plan(db, without_load)


def test_a_signal_the_dbc_lacks_is_named(db):
    wiring = NodeWiring(WIRING.sensors, WIRING.actuators, disturbances=("BoilerSensors.NoSuchSignal",))
    with pytest.raises(UnknownSignalError, match="NoSuchSignal"):
        message_plan(db, wiring)


def test_both_boiler_nodes_are_plant_bus_nodes(db, bus_pair):
    assert isinstance(PlantNode(bus_pair[0], db), PlantBusNode)
    assert isinstance(MultiBoilerNode(bus_pair[0], load_multi_boiler_database()), PlantBusNode)


def test_multi_boiler_faults_name_qualified_signals(bus_pair):
    mdb = load_multi_boiler_database()
    faults = FaultSchedule((FaultWindow("sensor_fail", 0.0, target="UB2Sensors.DrumLevel"),))
    node = MultiBoilerNode(bus_pair[0], mdb, faults=faults)
    node.advance_to(6.0)
    frames = {m.arbitration_id: bytes(m.data) for m in iter(lambda: bus_pair[1].recv(timeout=0.0), None)}
    levels = {}
    for message in ("UB1Sensors", "UB2Sensors"):
        codec = MessageCodec(mdb, message)
        levels[message] = codec.decode(frames[codec.frame_id])["DrumLevel"]
    assert levels["UB2Sensors"] == mdb.get_message_by_name("UB2Sensors").get_signal_by_name("DrumLevel").minimum
    assert levels["UB1Sensors"] == pytest.approx(1.0, abs=1e-3)
