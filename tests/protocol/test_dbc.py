"""The boiler/header DBC says what the protocol spec says."""

import pytest

from protocol.database import load_database

DB = load_database()
PROTECTED = ("BoilerSensors", "BoilerActuatorFeedback", "BoilerActuators", "RuntimeStatus", "RuntimeCommand", "CommandAck")
HEARTBEATS = ("Heartbeat_Plant", "Heartbeat_Runtime")

# name, frame id, length (bytes), sender, receiver
MESSAGES = [
    ("Sync", 0x080, 1, "Runtime", "Plant"),
    ("BoilerSensors", 0x100, 8, "Plant", "Runtime"),
    ("BoilerActuators", 0x200, 8, "Runtime", "Plant"),
    ("BoilerActuatorFeedback", 0x101, 8, "Plant", "Runtime"),
    ("RuntimeStatus", 0x300, 8, "Runtime", "Plant"),
    ("RuntimeCommand", 0x310, 8, "Operator", "Runtime"),
    ("CommandAck", 0x311, 8, "Runtime", "Operator"),
    ("RuntimeCommandAuth", 0x312, 8, "Operator", "Runtime"),
    ("Heartbeat_Plant", 0x701, 1, "Plant", "Runtime"),
    ("Heartbeat_Runtime", 0x702, 1, "Runtime", "Plant"),
]

# message, signal, start bit, length (bits), scale, offset, minimum, maximum, unit
SIGNALS = [
    ("Sync", "SyncCounter", 0, 8, 1, 0, 0, 255, None),
    ("BoilerSensors", "E2E_CRC", 0, 8, 1, 0, 0, 255, None),
    ("BoilerSensors", "E2E_Counter", 8, 4, 1, 0, 0, 15, None),
    ("BoilerSensors", "DrumLevel", 12, 11, 0.001, 0, 0, 2.047, "m"),
    ("BoilerSensors", "HeaderPressure", 23, 16, 0.0001, 4.0, 4.0, 10.5535, "MPa"),
    ("BoilerSensors", "SteamTemp", 39, 13, 0.1, 0, 0, 819.1, "degC"),
    ("BoilerSensors", "HeaderLoad", 52, 12, 0.25, 0, 0, 1023.75, "kpph"),
    ("BoilerActuators", "E2E_CRC", 0, 8, 1, 0, 0, 255, None),
    ("BoilerActuators", "E2E_Counter", 8, 4, 1, 0, 0, 15, None),
    ("BoilerActuators", "FeedwaterFlow", 12, 14, 0.01, 0, 0, 163.83, "kg/s"),
    ("BoilerActuators", "FiringRate", 26, 14, 0.0001, 0, 0, 1.6383, "1"),
    ("BoilerActuators", "SprayFlow", 40, 14, 0.0005, 0, 0, 8.1915, "kg/s"),
    ("BoilerActuatorFeedback", "E2E_CRC", 0, 8, 1, 0, 0, 255, None),
    ("BoilerActuatorFeedback", "E2E_Counter", 8, 4, 1, 0, 0, 15, None),
    ("BoilerActuatorFeedback", "FeedwaterFlowFb", 12, 14, 0.01, 0, 0, 163.83, "kg/s"),
    ("BoilerActuatorFeedback", "FiringRateFb", 26, 14, 0.0001, 0, 0, 1.6383, "1"),
    ("BoilerActuatorFeedback", "SprayFlowFb", 40, 14, 0.0005, 0, 0, 8.1915, "kg/s"),
    ("RuntimeCommand", "E2E_CRC", 0, 8, 1, 0, 0, 255, None),
    ("RuntimeCommand", "E2E_Counter", 8, 4, 1, 0, 0, 15, None),
    ("RuntimeCommand", "CommandSeq", 12, 8, 1, 0, 0, 255, None),
    ("RuntimeCommand", "Opcode", 20, 4, 1, 0, 0, 15, None),
    ("RuntimeCommand", "Target", 24, 4, 1, 0, 0, 15, None),
    ("RuntimeCommand", "Mode", 28, 3, 1, 0, 0, 3, None),
    ("RuntimeCommand", "Value", 32, 32, 1e-05, 0, -21474.83648, 21474.83647, None),
    ("CommandAck", "E2E_CRC", 0, 8, 1, 0, 0, 255, None),
    ("CommandAck", "E2E_Counter", 8, 4, 1, 0, 0, 15, None),
    ("CommandAck", "CommandSeq", 12, 8, 1, 0, 0, 255, None),
    ("CommandAck", "Result", 20, 2, 1, 0, 0, 3, None),
    ("CommandAck", "Reason", 24, 8, 1, 0, 0, 255, None),
    ("CommandAck", "Cycle", 32, 16, 1, 0, 0, 65535, "cycle"),
    ("RuntimeCommandAuth", "SecOC_Freshness", 0, 32, 1, 0, 0, 4294967295, None),
    ("RuntimeCommandAuth", "SecOC_MAC", 32, 32, 1, 0, 0, 4294967295, None),
    ("RuntimeStatus", "E2E_CRC", 0, 8, 1, 0, 0, 255, None),
    ("RuntimeStatus", "E2E_Counter", 8, 4, 1, 0, 0, 15, None),
    ("RuntimeStatus", "Loop1Mode", 12, 3, 1, 0, 0, 3, None),
    ("RuntimeStatus", "Loop2Mode", 15, 3, 1, 0, 0, 3, None),
    ("RuntimeStatus", "Loop3Mode", 18, 3, 1, 0, 0, 3, None),
    ("RuntimeStatus", "Loop1Faults", 24, 8, 1, 0, 0, 127, None),
    ("RuntimeStatus", "Loop2Faults", 32, 8, 1, 0, 0, 127, None),
    ("RuntimeStatus", "Loop3Faults", 40, 8, 1, 0, 0, 127, None),
    ("RuntimeStatus", "CycleCounter", 48, 16, 1, 0, 0, 65535, "cycle"),
    ("Heartbeat_Plant", "NodeState", 0, 8, 1, 0, 0, 127, None),
    ("Heartbeat_Runtime", "NodeState", 0, 8, 1, 0, 0, 127, None),
]

LOOP_MODES = {0: "OFF", 1: "MANUAL", 2: "AUTO", 3: "FALLBACK"}
NODE_STATES = {0: "BOOTUP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE_OPERATIONAL"}
ALL_SIGNALS = [(m.name, s.name) for m in DB.messages for s in m.signals]


def _data_id(message_name):
    attribute = DB.get_message_by_name(message_name).dbc.attributes.get("E2E_DataID")
    return None if attribute is None else attribute.value


def test_database_holds_exactly_the_specified_messages():
    assert sorted(m.name for m in DB.messages) == sorted(name for name, *_ in MESSAGES)


def test_nodes_are_plant_runtime_and_operator():
    assert sorted(node.name for node in DB.nodes) == ["Operator", "Plant", "Runtime"]


@pytest.mark.parametrize(("name", "frame_id", "length", "sender", "receiver"), MESSAGES)
def test_message_has_specified_id_length_and_nodes(
    name, frame_id, length, sender, receiver
):
    message = DB.get_message_by_name(name)
    assert (message.frame_id, message.length, message.senders) == (
        frame_id,
        length,
        [sender],
    )
    assert all(signal.receivers == [receiver] for signal in message.signals)


def test_frames_are_classic_can_with_standard_ids():
    for message in DB.messages:
        assert not message.is_fd
        assert not message.is_extended_frame
        assert message.length <= 8


def test_messages_hold_exactly_the_specified_signals():
    assert sorted(ALL_SIGNALS) == sorted((m, s) for m, s, *_ in SIGNALS)


@pytest.mark.parametrize(
    (
        "message",
        "signal",
        "start",
        "length",
        "scale",
        "offset",
        "minimum",
        "maximum",
        "unit",
    ),
    SIGNALS,
)
def test_signal_has_specified_layout_scaling_range_and_unit(
    message, signal, start, length, scale, offset, minimum, maximum, unit
):
    s = DB.get_message_by_name(message).get_signal_by_name(signal)
    assert (s.start, s.length, s.byte_order, s.is_signed) == (
        start,
        length,
        "little_endian",
        minimum < 0,  # only a signed signal reaches below zero
    )
    assert (s.scale, s.offset, s.minimum, s.maximum, s.unit) == (
        scale,
        offset,
        minimum,
        maximum,
        unit,
    )


@pytest.mark.parametrize("message", [m.name for m in DB.messages])
def test_no_two_signals_share_a_bit(message):
    owner = {}
    for signal in DB.get_message_by_name(message).signals:
        # Intel signals occupy consecutive bits from the start bit upwards.
        for bit in range(signal.start, signal.start + signal.length):
            assert bit not in owner, (
                f"{signal.name} overlaps {owner.get(bit)} at bit {bit}"
            )
            owner[bit] = signal.name
    assert max(owner) < 8 * DB.get_message_by_name(message).length


def test_actuator_bits_54_to_63_are_unused():
    used = {
        bit
        for s in DB.get_message_by_name("BoilerActuators").signals
        for bit in range(s.start, s.start + s.length)
    }
    assert used.isdisjoint(range(54, 64))


@pytest.mark.parametrize(("message", "signal"), ALL_SIGNALS)
def test_signal_minimum_and_maximum_encode_strictly(message, signal):
    m = DB.get_message_by_name(message)
    for end in ("minimum", "maximum"):
        values = {s.name: s.minimum for s in m.signals}
        values[signal] = getattr(m.get_signal_by_name(signal), end)
        m.encode(values, strict=True)


# Enum and bit-field ranges are narrower than their bits on purpose.
FULL_RANGE = [
    (m, s) for m, s in ALL_SIGNALS if not s.endswith(("Mode", "Faults", "NodeState"))
]


@pytest.mark.parametrize(("message", "signal"), FULL_RANGE)
def test_continuous_signal_maximum_is_the_largest_raw_value(message, signal):
    s = DB.get_message_by_name(message).get_signal_by_name(signal)
    bits = s.length - 1 if s.is_signed else s.length
    assert round((s.maximum - s.offset) / s.scale) == (1 << bits) - 1


def test_protected_messages_carry_distinct_e2e_data_ids():
    ids = [_data_id(name) for name in PROTECTED]
    assert None not in ids
    assert len(set(ids)) == len(ids)


def test_e2e_data_ids_share_the_high_byte_so_crcs_always_differ():
    # CRC is affine: two IDs differing only in the low byte give a nonzero CRC
    # difference of degree < 8, never a multiple of the polynomial.
    assert len({_data_id(name) >> 8 for name in PROTECTED}) == 1


@pytest.mark.parametrize("name", HEARTBEATS)
def test_heartbeats_are_not_e2e_protected(name):
    assert _data_id(name) is None
    assert [s.name for s in DB.get_message_by_name(name).signals] == ["NodeState"]


@pytest.mark.parametrize("signal", ["Loop1Mode", "Loop2Mode", "Loop3Mode"])
def test_loop_modes_have_the_mode_value_table(signal):
    choices = DB.get_message_by_name("RuntimeStatus").get_signal_by_name(signal).choices
    assert {int(k): str(v) for k, v in choices.items()} == LOOP_MODES


@pytest.mark.parametrize("name", HEARTBEATS)
def test_node_state_has_the_canopen_value_table(name):
    choices = DB.get_message_by_name(name).get_signal_by_name("NodeState").choices
    assert {int(k): str(v) for k, v in choices.items()} == NODE_STATES


@pytest.mark.parametrize("signal", ["Loop1Faults", "Loop2Faults", "Loop3Faults"])
def test_fault_bits_are_documented_in_the_signal_comment(signal):
    comment = DB.get_message_by_name("RuntimeStatus").get_signal_by_name(signal).comment
    for bit, fault in enumerate(
        [
            "SENSOR_TIMEOUT",
            "INTEGRITY",
            "OUT_OF_RANGE",
            "ACTUATOR_MISMATCH",
            "NUMERICAL",
        ]
    ):
        assert f"bit{bit} {fault}" in comment


def test_every_message_and_signal_has_a_comment():
    for message in DB.messages:
        assert message.comment
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name}"


def test_the_version_names_the_wire_format_the_e2e_code_speaks():
    from protocol.e2e import WIRE_FORMAT

    assert DB.version == f"fieldloop boiler_header {WIRE_FORMAT}"


def test_the_command_authentication_frame_carries_no_e2e_fields():
    # Its MAC covers it; an E2E_DataID would make the runtime read it as a sensor message.
    assert _data_id("RuntimeCommandAuth") is None
