"""The Zenoh frame-sample codec: round trip, bounds before parsing, every corruption caught and
named by its field."""

import struct
import zlib

import pytest
from hypothesis import given, strategies as st

from protocol.zenoh_sample import (
    FORMAT, MAX_DATA_LENGTH, MAX_SAMPLE_LENGTH, MIN_SAMPLE_LENGTH, SampleError, decode_frame, encode_frame,
)

KEY = "fieldloop/b/plant/BoilerSensors"
SENSORS = 0x100
frames = st.binary(min_size=0, max_size=MAX_DATA_LENGTH)


def _resealed(key: str, body: bytes) -> bytes:
    """``body`` with a valid CRC for ``key``: what a sender that follows the format but lies
    in a field would put."""
    return body + struct.pack("<I", zlib.crc32(body, zlib.crc32(key.encode())))


@given(st.integers(0, 0x1FFFFFFF), st.integers(0, 2**32 - 1), frames)
def test_a_frame_round_trips(frame_id, seq, data):
    sample = decode_frame(KEY, encode_frame(KEY, frame_id, seq, data), frame_id)
    assert (sample.frame_id, sample.seq, sample.data) == (frame_id, seq, data)


@given(frames, st.data())
def test_any_single_byte_corruption_fails_the_crc(data, draw):
    payload = bytearray(encode_frame(KEY, SENSORS, 7, data))
    index = draw.draw(st.integers(0, len(payload) - 1))
    payload[index] ^= draw.draw(st.integers(1, 255))
    with pytest.raises(SampleError) as err:
        decode_frame(KEY, bytes(payload), SENSORS)
    assert err.value.field == "crc"


@given(frames, st.data())
def test_a_truncated_sample_is_refused(data, draw):
    payload = encode_frame(KEY, SENSORS, 7, data)
    cut = draw.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(SampleError) as err:
        decode_frame(KEY, payload[:cut], SENSORS)
    assert err.value.field in ("size", "crc")


@given(st.binary(min_size=MAX_SAMPLE_LENGTH + 1, max_size=4 * MAX_SAMPLE_LENGTH))
def test_an_oversized_sample_is_refused_by_its_size(payload):
    with pytest.raises(SampleError, match=r"size: sample of \d+ bytes") as err:
        decode_frame(KEY, payload)
    assert err.value.field == "size"


@given(st.binary(max_size=2 * MAX_SAMPLE_LENGTH))
def test_arbitrary_bytes_decode_or_raise_a_sample_error_only(payload):
    try:
        sample = decode_frame(KEY, payload)
    except SampleError as exc:
        assert exc.key == KEY and exc.field in ("size", "crc", "version", "length")
    else:
        assert len(sample.data) <= MAX_DATA_LENGTH


@given(st.sampled_from(["fieldloop/b/plant/BoilerActuatorFeedback", "fieldloop/c/plant/BoilerSensors",
                        "fieldloop/b/runtime/BoilerSensors"]))
def test_a_sample_under_another_key_fails_its_crc(other):
    with pytest.raises(SampleError) as err:
        decode_frame(other, encode_frame(KEY, SENSORS, 7, bytes(8)))
    assert err.value.field == "crc"


def test_a_well_sealed_frame_of_another_message_is_refused_by_its_frame_id():
    with pytest.raises(SampleError, match="frame 0x101 on the key of frame 0x100") as err:
        decode_frame(KEY, encode_frame(KEY, 0x101, 7, bytes(8)), SENSORS)
    assert err.value.field == "frame_id"


def test_another_format_version_is_refused_not_guessed_at():
    body = struct.pack("<BIIB", FORMAT + 1, SENSORS, 7, 8) + bytes(8)
    with pytest.raises(SampleError) as err:
        decode_frame(KEY, _resealed(KEY, body), SENSORS)
    assert err.value.field == "version"


def test_a_length_field_that_disagrees_with_the_payload_is_refused():
    body = struct.pack("<BIIB", FORMAT, SENSORS, 7, 6) + bytes(8)
    with pytest.raises(SampleError, match="says 6 data bytes, carries 8") as err:
        decode_frame(KEY, _resealed(KEY, body), SENSORS)
    assert err.value.field == "length"


def test_a_frame_longer_than_can_fd_allows_is_not_encoded():
    with pytest.raises(SampleError) as err:
        encode_frame(KEY, SENSORS, 1, bytes(MAX_DATA_LENGTH + 1))
    assert err.value.field == "length"


def test_an_empty_frame_is_the_smallest_sample():
    assert len(encode_frame(KEY, SENSORS, 1, b"")) == MIN_SAMPLE_LENGTH
