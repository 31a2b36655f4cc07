"""E2E protection (AUTOSAR profile 1 style, profile 2's CRC) and the receiver-side checker."""

import dataclasses

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.crc import crc8_h2f
from protocol.e2e import E2EChecker, E2ECounters, E2EStatus, crc_ok, protect
from protocol.errors import ConfigurationError, ProtocolError

DETERMINISTIC = settings(derandomize=True, database=None, deadline=None)
DATA_ID = 0x0A01
PAYLOAD = bytes.fromhex(
    "00a0123456789abc"
)  # byte 0 and the counter nibble get overwritten


def frame(counter, data_id=DATA_ID, payload=PAYLOAD):
    return protect(payload, data_id, counter)


def checker(**kwargs):
    return E2EChecker(DATA_ID, 8, **kwargs)


def synced_checker(counter=0, **kwargs):
    """A checker that has accepted one frame with ``counter``."""
    c = checker(**kwargs)
    assert c.check(frame(counter)) is E2EStatus.OK
    return c


# protect / crc_ok


def test_protect_writes_the_counter_into_the_low_nibble_of_byte_1():
    assert frame(9)[1] == 0xA9


def test_protect_leaves_the_high_nibble_and_the_data_bytes_alone():
    assert frame(9)[1] >> 4 == PAYLOAD[1] >> 4
    assert frame(9)[2:] == PAYLOAD[2:]


def test_protect_crc_covers_data_id_low_then_high_byte_then_bytes_1_on():
    protected = frame(3)
    assert protected[0] == crc8_h2f(bytes([0x01, 0x0A]) + protected[1:])


@pytest.mark.parametrize(("counter", "nibble"), [(15, 15), (16, 0), (17, 1), (255, 15)])
def test_protect_takes_the_counter_mod_16(counter, nibble):
    assert frame(counter)[1] & 0x0F == nibble


def test_protect_does_not_modify_its_input():
    payload = bytearray(PAYLOAD)
    protect(payload, DATA_ID, 5)
    assert payload == PAYLOAD


def test_protect_rejects_a_payload_without_room_for_crc_and_counter():
    with pytest.raises(ConfigurationError, match="payload"):
        protect(b"\x00", DATA_ID, 0)


@pytest.mark.parametrize("data_id", [-1, 0x10000])
def test_protect_rejects_a_data_id_outside_16_bits(data_id):
    with pytest.raises(ConfigurationError, match="data_id"):
        protect(PAYLOAD, data_id, 0)


@DETERMINISTIC
@given(st.binary(min_size=2, max_size=8), st.integers(0, 0xFFFF), st.integers(0, 15))
def test_a_protected_frame_has_a_good_crc(payload, data_id, counter):
    assert crc_ok(protect(payload, data_id, counter), data_id)


@DETERMINISTIC
@given(
    st.binary(min_size=8, max_size=8),
    st.integers(0, 15),
    st.integers(0, 0xFF),
    st.integers(0, 0xFF),
)
def test_a_frame_protected_under_one_data_id_fails_the_crc_under_another(
    payload, counter, low_a, low_b
):
    # Masquerade detection; guaranteed when the IDs differ only in the low byte.
    if low_a == low_b:
        low_b ^= 0x01
    a, b = 0x0A00 | low_a, 0x0A00 | low_b
    protected = protect(payload, a, counter)
    assert not crc_ok(protected, b)
    assert E2EChecker(b).check(protected) is E2EStatus.BAD_CRC


def test_crc_ok_is_false_for_a_frame_too_short_to_hold_a_crc():
    assert not crc_ok(b"\x00", DATA_ID)


# E2EChecker.check


@DETERMINISTIC
@given(st.integers(0, 15))
def test_the_first_frame_is_ok_whatever_its_counter(counter):
    assert checker().check(frame(counter)) is E2EStatus.OK


def test_the_next_counter_is_ok():
    c = synced_checker(4)
    assert c.check(frame(5)) is E2EStatus.OK


def test_counter_wrap_from_15_to_0_is_ok():
    c = synced_checker(15)
    assert c.check(frame(0)) is E2EStatus.OK


def test_a_repeated_counter_is_repeated():
    c = synced_checker(4)
    assert c.check(frame(4)) is E2EStatus.REPEATED


def test_a_skipped_counter_is_wrong_sequence():
    c = synced_checker(4)
    assert c.check(frame(6)) is E2EStatus.WRONG_SEQUENCE


def test_a_counter_going_backwards_is_wrong_sequence():
    c = synced_checker(4)
    assert c.check(frame(3)) is E2EStatus.WRONG_SEQUENCE


def test_the_stream_resyncs_on_the_frame_after_a_wrong_sequence():
    c = synced_checker(4)
    c.check(frame(9))
    assert c.check(frame(10)) is E2EStatus.OK


def test_max_delta_counter_tolerates_that_many_minus_one_lost_frames():
    c = synced_checker(4, max_delta_counter=3)
    assert c.check(frame(7)) is E2EStatus.OK
    assert c.check(frame(11)) is E2EStatus.WRONG_SEQUENCE


@DETERMINISTIC
@given(st.integers(0, 63))
def test_a_flipped_bit_anywhere_in_the_frame_is_bad_crc(bit):
    corrupted = bytearray(frame(5))
    corrupted[bit // 8] ^= 1 << (bit % 8)
    assert checker().check(bytes(corrupted)) is E2EStatus.BAD_CRC


@pytest.mark.parametrize("length", [0, 1, 7, 9])
def test_a_frame_of_the_wrong_length_is_bad_length(length):
    assert (
        checker().check(frame(0, payload=bytes(max(length, 2)))[:length])
        is E2EStatus.BAD_LENGTH
    )


def test_bad_crc_and_bad_length_frames_leave_the_reference_counter_alone():
    c = synced_checker(4)
    corrupted = bytearray(frame(9))
    corrupted[7] ^= 0x80
    assert c.check(bytes(corrupted)) is E2EStatus.BAD_CRC
    assert c.check(frame(9)[:7]) is E2EStatus.BAD_LENGTH
    assert c.check(frame(5)) is E2EStatus.OK


# E2EChecker.end_cycle


def test_silence_for_timeout_cycles_is_timeout_and_not_before():
    c = synced_checker(0, timeout_cycles=3)
    assert c.end_cycle() is None  # the cycle in which the frame arrived
    assert [c.end_cycle() for _ in range(3)] == [None, None, E2EStatus.TIMEOUT]


def test_a_checker_that_never_received_a_frame_times_out():
    c = checker(timeout_cycles=2)
    assert [c.end_cycle() for _ in range(2)] == [None, E2EStatus.TIMEOUT]


def test_timeout_repeats_every_cycle_while_silent():
    c = checker(timeout_cycles=2)
    assert [c.end_cycle() for _ in range(5)] == [None] + [E2EStatus.TIMEOUT] * 4


def test_an_ok_frame_every_cycle_never_times_out():
    c = checker(timeout_cycles=1)
    for counter in range(40):
        assert c.check(frame(counter)) is E2EStatus.OK
        assert c.end_cycle() is None


def test_an_ok_frame_restarts_the_silence_count():
    c = synced_checker(0, timeout_cycles=3)
    c.end_cycle()
    c.end_cycle()
    c.end_cycle()
    c.check(frame(1))
    assert [c.end_cycle() for _ in range(4)] == [None, None, None, E2EStatus.TIMEOUT]


def test_frames_that_are_not_ok_do_not_hold_off_a_timeout():
    c = synced_checker(0, timeout_cycles=2)
    c.end_cycle()
    statuses = []
    for _ in range(2):
        c.check(frame(0))  # a sender stuck on one counter
        statuses.append(c.end_cycle())
    assert statuses == [None, E2EStatus.TIMEOUT]


def test_the_first_frame_after_a_timeout_resyncs_as_ok():
    c = synced_checker(0, timeout_cycles=1)
    c.end_cycle()
    assert c.end_cycle() is E2EStatus.TIMEOUT
    assert (
        c.check(frame(7)) is E2EStatus.OK
    )  # 7 would be WRONG_SEQUENCE without the resync
    assert c.end_cycle() is None


# counters


def test_counters_count_each_status_returned():
    c = checker(timeout_cycles=1)
    c.check(frame(0))  # OK
    c.check(frame(1))  # OK
    c.check(frame(1))  # REPEATED
    c.check(frame(5))  # WRONG_SEQUENCE
    c.check(frame(6)[:4])  # BAD_LENGTH
    c.check(bytes([frame(6)[0] ^ 0xFF]) + frame(6)[1:])  # BAD_CRC
    c.end_cycle()  # None: OK frames arrived this cycle
    c.end_cycle()  # TIMEOUT
    c.end_cycle()  # TIMEOUT
    assert c.counters() == E2ECounters(
        ok=2, repeated=1, wrong_sequence=1, bad_crc=1, bad_length=1, timeout=2
    )


def test_counters_can_be_read_by_status():
    c = synced_checker(0)
    counters = c.counters()
    assert counters[E2EStatus.OK] == 1
    assert counters.as_dict() == {
        status: int(status is E2EStatus.OK) for status in E2EStatus
    }


def test_a_counters_snapshot_is_frozen_and_does_not_follow_the_checker():
    c = synced_checker(0)
    snapshot = c.counters()
    c.check(frame(1))
    assert snapshot.ok == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        snapshot.ok = 5


# configuration


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"length": 1}, "length"),
        ({"max_delta_counter": 0}, "max_delta_counter"),
        ({"max_delta_counter": 15}, "max_delta_counter"),
        ({"timeout_cycles": 0}, "timeout_cycles"),
        ({"data_id": 0x10000}, "data_id"),
    ],
)
def test_checker_rejects_configuration_outside_the_protocol(kwargs, field):
    arguments = {"data_id": DATA_ID, **kwargs}
    with pytest.raises(ConfigurationError) as raised:
        E2EChecker(**arguments)
    assert raised.value.field == field
    assert isinstance(raised.value, ProtocolError)
