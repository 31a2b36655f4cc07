"""Encoding physical values into protected frames and decoding them back."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.codec import MessageCodec, Receiver
from protocol.database import load_database, resolve_signal
from protocol.e2e import E2EChecker, E2EStatus, crc_ok
from protocol.errors import (
    ConfigurationError,
    DatabaseError,
    DecodeError,
    EncodeError,
    ProtocolError,
    UnknownSignalError,
)

DETERMINISTIC = settings(
    derandomize=True, database=None, deadline=None, max_examples=300
)
DB = load_database()
MESSAGES = [m.name for m in DB.messages]
CODECS = {name: MessageCodec(DB, name) for name in MESSAGES}
APPLICATION_SIGNALS = [
    (name, signal) for name in MESSAGES for signal in CODECS[name].signal_names
]

SENSORS = {
    "DrumLevel": 0.8,
    "HeaderPressure": 6.2,
    "SteamTemp": 540.0,
    "HeaderLoad": 250.0,
}
ACTUATORS = {"FeedwaterFlow": 80.0, "FiringRate": 0.8, "SprayFlow": 2.0}


def ref(message, signal):
    return resolve_signal(DB, f"{message}.{signal}")


def raw_limits(message, signal):
    r = ref(message, signal)
    return round((r.minimum - r.offset) / r.scale), round(
        (r.maximum - r.offset) / r.scale
    )


def minimum_values(message):
    return {s: ref(message, s).minimum for s in CODECS[message].signal_names}


@st.composite
def quantized_values(draw, message):
    """Values on the raw grid: raw integer drawn over the whole range, then scaled."""
    values = {}
    for signal in CODECS[message].signal_names:
        r = ref(message, signal)
        raw = draw(st.integers(*raw_limits(message, signal)))
        values[signal] = raw * r.scale + r.offset
    return values


@st.composite
def physical_values(draw, message):
    """Any value in range: floats for scaled signals, integers for enums and bit fields."""
    values = {}
    for signal in CODECS[message].signal_names:
        r = ref(message, signal)
        if r.scale == 1:
            values[signal] = draw(st.integers(int(r.minimum), int(r.maximum)))
        else:
            values[signal] = draw(st.floats(r.minimum, r.maximum))
    return values


def assert_within_half_step(message, decoded, expected):
    assert decoded.keys() == expected.keys()
    for signal, value in expected.items():
        step = ref(message, signal).scale
        # 1e-6 of a step absorbs float arithmetic; quantization itself is step/2.
        assert abs(decoded[signal] - value) <= step / 2 + step * 1e-6, signal


# round trip


@pytest.mark.parametrize("message", MESSAGES)
@DETERMINISTIC
@given(data=st.data())
def test_values_on_the_raw_grid_round_trip_within_half_a_step(message, data):
    values = data.draw(quantized_values(message))
    codec = CODECS[message]
    assert_within_half_step(
        message, codec.decode(codec.encode(values, counter=3)), values
    )


@pytest.mark.parametrize("message", MESSAGES)
@DETERMINISTIC
@given(data=st.data())
def test_any_value_in_range_decodes_to_its_quantized_value(message, data):
    values = data.draw(physical_values(message))
    codec = CODECS[message]
    assert_within_half_step(
        message, codec.decode(codec.encode(values, counter=3)), values
    )


@pytest.mark.parametrize(("message", "signal"), APPLICATION_SIGNALS)
@pytest.mark.parametrize("end", ["minimum", "maximum"])
def test_signal_minimum_and_maximum_round_trip(message, signal, end):
    values = minimum_values(message)
    values[signal] = getattr(ref(message, signal), end)
    codec = CODECS[message]
    assert codec.decode(codec.encode(values, counter=0))[signal] == pytest.approx(
        values[signal]
    )


def test_decoded_values_re_encode_to_the_same_frame():
    codec = CODECS["BoilerSensors"]
    frame = codec.encode(SENSORS, counter=1)
    assert codec.encode(codec.decode(frame), counter=1) == frame


# encode errors


@pytest.mark.parametrize(("message", "signal"), APPLICATION_SIGNALS)
@pytest.mark.parametrize("end", ["minimum", "maximum"])
def test_a_value_one_step_outside_the_range_raises_encode_error_naming_the_signal(
    message, signal, end
):
    r = ref(message, signal)
    values = minimum_values(message)
    values[signal] = r.minimum - r.scale if end == "minimum" else r.maximum + r.scale
    with pytest.raises(EncodeError, match=f"{message}.{signal}") as raised:
        CODECS[message].encode(values, counter=0)
    assert (raised.value.message, raised.value.signal) == (message, signal)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_value_raises_encode_error(value):
    with pytest.raises(EncodeError, match="BoilerSensors.SteamTemp"):
        CODECS["BoilerSensors"].encode({**SENSORS, "SteamTemp": value}, counter=0)


def test_a_value_that_is_not_a_number_raises_encode_error():
    with pytest.raises(EncodeError, match="not a number"):
        CODECS["BoilerSensors"].encode({**SENSORS, "SteamTemp": "hot"}, counter=0)


def test_a_fractional_value_of_an_integer_signal_raises_encode_error():
    values = {**minimum_values("RuntimeStatus"), "Loop2Mode": 1.5}
    with pytest.raises(
        EncodeError, match="RuntimeStatus.Loop2Mode: 1.5 is not an integer"
    ):
        CODECS["RuntimeStatus"].encode(values, counter=0)


def test_a_missing_signal_raises_encode_error_naming_it():
    values = dict(SENSORS)
    del values["HeaderLoad"]
    with pytest.raises(EncodeError, match="BoilerSensors.HeaderLoad: value missing"):
        CODECS["BoilerSensors"].encode(values, counter=0)


@pytest.mark.parametrize("extra", ["DrumLvl", "E2E_Counter", "E2E_CRC"])
def test_an_unexpected_signal_raises_encode_error_naming_it(extra):
    with pytest.raises(EncodeError, match=f"unexpected signals \\['{extra}'\\]"):
        CODECS["BoilerSensors"].encode({**SENSORS, extra: 1}, counter=0)


def test_a_protected_message_requires_a_counter():
    with pytest.raises(EncodeError, match="counter"):
        CODECS["BoilerSensors"].encode(SENSORS)


def test_encode_error_is_a_protocol_error():
    assert issubclass(EncodeError, ProtocolError)


# decode


@pytest.mark.parametrize("message", MESSAGES)
@pytest.mark.parametrize("delta", [-1, 1])
def test_a_payload_of_the_wrong_length_raises_decode_error_naming_the_message(
    message, delta
):
    codec = CODECS[message]
    payload = bytes(codec.length + delta)
    with pytest.raises(
        DecodeError,
        match=f"{message}: expected {codec.length} bytes, got {len(payload)}",
    ) as raised:
        codec.decode(payload)
    assert (raised.value.expected_length, raised.value.actual_length) == (
        codec.length,
        len(payload),
    )


def test_decode_returns_only_application_signals_in_dbc_order():
    codec = CODECS["BoilerSensors"]
    assert list(codec.decode(codec.encode(SENSORS, counter=0))) == list(SENSORS)


def test_decode_gives_enum_signals_as_integers():
    values = {**minimum_values("RuntimeStatus"), "Loop1Mode": 2}
    decoded = CODECS["RuntimeStatus"].decode(
        CODECS["RuntimeStatus"].encode(values, counter=0)
    )
    assert decoded["Loop1Mode"] == 2
    assert isinstance(decoded["Loop1Mode"], int)


def test_decode_accepts_a_bytearray():
    codec = CODECS["BoilerActuators"]
    frame = codec.encode(ACTUATORS, counter=0)
    assert codec.decode(bytearray(frame)) == codec.decode(frame)


def test_decode_does_not_check_integrity():
    codec = CODECS["BoilerActuators"]
    corrupted = (
        bytes([codec.encode(ACTUATORS, counter=0)[0] ^ 0xFF])
        + codec.encode(ACTUATORS, 0)[1:]
    )
    assert codec.decode(corrupted) == codec.decode(codec.encode(ACTUATORS, counter=0))


# E2E through the codec


def test_an_encoded_protected_frame_passes_the_e2e_check():
    codec = CODECS["BoilerSensors"]
    assert crc_ok(codec.encode(SENSORS, counter=7), codec.data_id)


def test_encode_writes_the_counter_mod_16():
    assert CODECS["BoilerActuators"].encode(ACTUATORS, counter=37)[1] & 0x0F == 37 % 16


def test_frames_encoded_with_a_running_cycle_count_stay_ok_across_the_wrap():
    codec = CODECS["BoilerSensors"]
    checker = E2EChecker(codec.data_id, codec.length)
    assert [
        checker.check(codec.encode(SENSORS, counter=cycle)) for cycle in range(40)
    ] == ([E2EStatus.OK] * 40)


def maximum_values(message):
    return {s: ref(message, s).maximum for s in CODECS[message].signal_names}


def test_unused_bits_are_sent_as_zero():
    frame = CODECS["BoilerActuators"].encode(maximum_values("BoilerActuators"), counter=15)
    assert int.from_bytes(frame, "little") >> 54 == 0


@pytest.mark.parametrize(
    ("message", "data_id"),
    [("BoilerSensors", 0x0A01), ("BoilerActuators", 0x0A02), ("RuntimeStatus", 0x0A03)],
)
def test_protected_codec_exposes_its_data_id(message, data_id):
    codec = CODECS[message]
    assert (codec.protected, codec.data_id) == (True, data_id)


# properties and unprotected messages


def test_codec_exposes_frame_id_length_and_signal_names():
    codec = CODECS["BoilerActuators"]
    assert (codec.name, codec.frame_id, codec.length) == ("BoilerActuators", 0x200, 8)
    assert codec.signal_names == ("FeedwaterFlow", "FiringRate", "SprayFlow")


def test_a_heartbeat_is_an_unprotected_one_byte_frame_holding_the_node_state():
    codec = CODECS["Heartbeat_Runtime"]
    assert (codec.protected, codec.data_id, codec.length) == (False, None, 1)
    assert codec.encode({"NodeState": 5}) == b"\x05"


def test_an_unprotected_message_ignores_the_counter():
    codec = CODECS["Heartbeat_Plant"]
    assert codec.encode({"NodeState": 127}, counter=9) == codec.encode(
        {"NodeState": 127}
    )


def test_a_codec_for_an_unknown_message_raises_unknown_signal_error():
    with pytest.raises(UnknownSignalError, match="BoilerSensor"):
        MessageCodec(DB, "BoilerSensor")


def test_a_dbc_range_wider_than_the_signal_bits_is_a_database_error(tmp_path):
    path = tmp_path / "wide.dbc"
    path.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: Plant\n\n'
        'BO_ 16 Probe: 1 Plant\n SG_ Level : 0|8@1+ (1,0) [0|300] "" Vector__XXX\n'
    )
    with pytest.raises(DatabaseError, match="Level"):
        MessageCodec(load_database(path), "Probe")


# Receiver


def test_receiver_decodes_an_ok_frame():
    receiver = Receiver(CODECS["BoilerSensors"])
    reception = receiver.receive(CODECS["BoilerSensors"].encode(SENSORS, counter=0))
    assert reception.status is E2EStatus.OK
    assert reception.values == pytest.approx(SENSORS)


def test_receiver_gives_no_values_for_a_frame_that_is_not_ok():
    codec = CODECS["BoilerSensors"]
    receiver = Receiver(codec)
    receiver.receive(codec.encode(SENSORS, counter=0))
    reception = receiver.receive(codec.encode(SENSORS, counter=0))
    assert (reception.status, reception.values) == (E2EStatus.REPEATED, None)
    assert receiver.counters().repeated == 1


def test_receiver_times_out_after_its_timeout_cycles():
    receiver = Receiver(CODECS["BoilerActuators"], timeout_cycles=2)
    assert [receiver.end_cycle() for _ in range(2)] == [None, E2EStatus.TIMEOUT]


def test_receiver_rejects_an_unprotected_message():
    with pytest.raises(ConfigurationError, match="Heartbeat_Plant"):
        Receiver(CODECS["Heartbeat_Plant"])
