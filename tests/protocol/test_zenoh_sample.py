"""The Zenoh cycle-sample codec: round trip, bounds before parsing, every corruption caught and
named by its field, and nothing but a SampleError out of any payload."""

import struct
import zlib

import pytest
from hypothesis import given, strategies as st

from protocol.zenoh_sample import (
    FORMAT, MAX_DATA_LENGTH, MAX_FRAME_ID, MAX_FRAMES, MAX_SAMPLE_LENGTH, MIN_SAMPLE_LENGTH, SampleError,
    decode_cycle, encode_cycle,
)

KEY = "fieldloop/b/plant/cycle"
PLANT_SENDS = frozenset({0x100, 0x101, 0x701})  # BoilerSensors, BoilerActuatorFeedback, Heartbeat_Plant
EXCHANGE = [(0x100, bytes(range(8))), (0x101, bytes(8)), (0x701, b"\x05")]
FIELDS = {"size", "crc", "version", "count", "length", "frame_id"}

frames = st.lists(st.tuples(st.integers(0, MAX_FRAME_ID), st.binary(max_size=MAX_DATA_LENGTH)), max_size=MAX_FRAMES)
plant_frames = st.lists(st.tuples(st.sampled_from(sorted(PLANT_SENDS)), st.binary(max_size=8)), min_size=1,
                        max_size=6)


def _sealed(key: str, body: bytes) -> bytes:
    """``body`` with a valid CRC for ``key``: what a sender that follows the format but lies
    in a field would put."""
    return body + struct.pack("<I", zlib.crc32(body, zlib.crc32(key.encode())))


def _refusal(payload: bytes, sends=PLANT_SENDS) -> SampleError:
    with pytest.raises(SampleError) as err:
        decode_cycle(KEY, payload, sends)
    return err.value


@given(st.integers(0, 2**32 - 1), frames)
def test_a_cycle_of_frames_round_trips_in_order(seq, sent):
    sample = decode_cycle(KEY, encode_cycle(KEY, seq, sent))
    assert sample.seq == seq and sample.frames == tuple(sent)


@given(plant_frames, st.data())
def test_any_single_byte_corruption_fails_the_crc(sent, draw):
    payload = bytearray(encode_cycle(KEY, 7, sent))
    index = draw.draw(st.integers(0, len(payload) - 1))
    payload[index] ^= draw.draw(st.integers(1, 255))
    assert _refusal(bytes(payload)).field == "crc"


@given(plant_frames, st.data())
def test_a_truncated_sample_is_refused(sent, draw):
    payload = encode_cycle(KEY, 7, sent)
    cut = draw.draw(st.integers(0, len(payload) - 1))
    assert _refusal(payload[:cut]).field in ("size", "crc")


@given(st.integers(MAX_SAMPLE_LENGTH + 1, 4 * MAX_SAMPLE_LENGTH), st.binary(max_size=64))
def test_an_oversized_sample_is_refused_by_its_size(size, start):
    err = _refusal(start + bytes(size - len(start)))
    assert err.field == "size" and err.key == KEY and "sample of" in str(err)


@given(st.binary(max_size=2 * MAX_SAMPLE_LENGTH))
def test_arbitrary_bytes_decode_or_raise_a_sample_error_only(payload):
    try:
        decode_cycle(KEY, payload, PLANT_SENDS)
    except SampleError as exc:
        assert exc.key == KEY and exc.field in FIELDS
    # any other exception fails the test


# Frame entries as a sender would write them, with IDs the key's node sends or any 32-bit one and
# data up to past the bound, so that well-formed frames are decoded too, not only refused.
_ENTRIES = st.lists(st.tuples(st.one_of(st.sampled_from(sorted(PLANT_SENDS)), st.integers(0, 2**32 - 1)),
                              st.binary(max_size=MAX_DATA_LENGTH + 8)), max_size=MAX_FRAMES + 2)


@st.composite
def _bodies(draw) -> tuple[int, bytes]:
    """(count, what follows it): frame entries with a count near theirs and a tail, or any bytes."""
    if draw(st.booleans()):
        return draw(st.integers(0, 255)), draw(st.binary(max_size=MAX_SAMPLE_LENGTH - MIN_SAMPLE_LENGTH + 16))
    entries = draw(_ENTRIES)
    rest = b"".join(struct.pack("<IB", frame_id, len(data)) + data for frame_id, data in entries)
    return max(0, min(255, len(entries) + draw(st.integers(-1, 1)))), rest + draw(st.binary(max_size=4))


@given(_bodies())
def test_any_well_sealed_body_decodes_within_bounds_or_raises_a_sample_error_only(body):
    # Past the CRC and the version: what a sender that seals whatever it likes gets from the parser.
    count, rest = body
    try:
        sample = decode_cycle(KEY, _sealed(KEY, struct.pack("<BIB", FORMAT, 7, count) + rest), PLANT_SENDS)
    except SampleError as exc:
        assert exc.key == KEY and exc.field in FIELDS
    else:
        assert len(sample.frames) <= MAX_FRAMES
        assert all(f in PLANT_SENDS and len(d) <= MAX_DATA_LENGTH for f, d in sample.frames)


@given(plant_frames, st.data())
def test_a_well_sealed_sample_with_a_lying_count_is_refused_by_its_count_or_length(sent, draw):
    body = bytearray(encode_cycle(KEY, 7, sent)[:-4])
    body[5] = draw.draw(st.integers(0, 255).filter(lambda n: n != len(sent)))
    assert _refusal(_sealed(KEY, bytes(body))).field in ("count", "length", "frame_id")


@given(st.sampled_from(["fieldloop/b/runtime/cycle", "fieldloop/c/plant/cycle", "fieldloop/b/operator/cycle"]))
def test_a_sample_under_another_key_fails_its_crc(other):
    with pytest.raises(SampleError) as err:
        decode_cycle(other, encode_cycle(KEY, 7, EXCHANGE))
    assert err.value.field == "crc"


def test_a_well_sealed_frame_of_a_message_the_node_does_not_send_is_refused_by_its_frame_id():
    err = _refusal(encode_cycle(KEY, 7, EXCHANGE + [(0x200, bytes(8))]))  # BoilerActuators: the runtime's
    assert err.field == "frame_id" and "frame 0x200" in err.reason


def test_another_format_version_is_refused_not_guessed_at():
    assert _refusal(_sealed(KEY, struct.pack("<BIB", FORMAT + 1, 7, 0))).field == "version"
    assert _refusal(_sealed(KEY, struct.pack("<BIIB", 1, 0x100, 7, 0))).field == "version"  # a one-frame sample


def test_a_count_above_the_bound_is_refused_before_any_frame_is_read():
    err = _refusal(_sealed(KEY, struct.pack("<BIB", FORMAT, 7, MAX_FRAMES + 1)))
    assert err.field == "count" and f"at most {MAX_FRAMES}" in err.reason


def test_bytes_after_the_last_frame_are_refused():
    err = _refusal(_sealed(KEY, encode_cycle(KEY, 7, EXCHANGE)[:-4] + b"\x00"))
    assert err.field == "count" and "1 bytes after its 3 frames" in err.reason


def test_a_length_beyond_the_payload_is_refused():
    body = struct.pack("<BIB", FORMAT, 7, 1) + struct.pack("<IB", 0x100, 8) + bytes(6)
    err = _refusal(_sealed(KEY, body))
    assert err.field == "length" and "says 8 data bytes" in err.reason


def test_a_frame_longer_than_can_fd_allows_is_refused_even_when_the_payload_holds_it():
    body = struct.pack("<BIB", FORMAT, 7, 1) + struct.pack("<IB", 0x100, MAX_DATA_LENGTH + 1)
    assert _refusal(_sealed(KEY, body + bytes(MAX_DATA_LENGTH + 1)), sends=None).field == "length"


def test_an_identifier_beyond_29_bits_is_refused():
    body = struct.pack("<BIB", FORMAT, 7, 1) + struct.pack("<IB", MAX_FRAME_ID + 1, 0)
    assert _refusal(_sealed(KEY, body), sends=None).field == "frame_id"


@pytest.mark.parametrize(("sent", "field"), [
    ([(0x100, b"")] * (MAX_FRAMES + 1), "count"),
    ([(0x100, bytes(MAX_DATA_LENGTH + 1))], "length"),
    ([(MAX_FRAME_ID + 1, b"")], "frame_id"),
    ([(-1, b"")], "frame_id"),
], ids=["too-many-frames", "too-long", "beyond-29-bits", "negative"])
def test_what_no_reader_would_accept_is_not_encoded(sent, field):
    with pytest.raises(SampleError) as err:
        encode_cycle(KEY, 1, sent)
    assert err.value.field == field


def test_the_bounds_are_an_empty_sample_and_a_full_one():
    assert len(encode_cycle(KEY, 1, [])) == MIN_SAMPLE_LENGTH
    full = [(0x100, bytes(MAX_DATA_LENGTH))] * MAX_FRAMES
    payload = encode_cycle(KEY, 1, full)
    assert len(payload) == MAX_SAMPLE_LENGTH and decode_cycle(KEY, payload).frames == tuple(full)
