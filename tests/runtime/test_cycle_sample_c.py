"""The C cycle-sample codec (runtime._cycle_sample) packs and reads what protocol.zenoh_sample does, bit for bit.

The Zenoh bus packs every cycle's sample and reads every sample it receives with the compiled
functions; protocol.zenoh_sample stays the reference, and a sample the compiled reader refuses
is handed to the reference so that the SampleError naming the field is the reference's. So the
two must agree on every sample: the same bytes packed, the same counter and frames read, and
the same samples refused. Hostile samples are well-formed ones with one field changed (each of
the reader's refusals on its own: version, a count above the bound or unlike what follows, a
length above the bound or past the end, an ID beyond 29 bits or not the sender's), bodies of any
layout, all sealed with the key's CRC so the checks past the CRC are reached, and raw bytes,
truncated and bit-flipped samples, which the CRC or the size refuses.
"""

import struct
import zlib
from fractions import Fraction

import numpy as np
import pytest
from cantools.database.can import Message
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import zenoh_sample as reference
from protocol.zenoh_sample import SampleError, decode_cycle, key_crc, pack_cycle
from runtime import _cycle_sample
from runtime.inproc_bus import DataFrame, data_frame
from runtime.zenoh_incoming import Incoming

EXAMPLES = settings(derandomize=True, database=None, deadline=None, max_examples=400,
                    suppress_health_check=[HealthCheck.too_slow])
KEY = "fieldloop/zc/plant/cycle"
PREFIX = key_crc(KEY)
SENDS = frozenset((0x100, 0x101, 0x102, 0x700, 0x1ABCDEF, reference.MAX_FRAME_ID))

frame_ids = st.sampled_from(sorted(SENDS)) | st.integers(0, reference.MAX_FRAME_ID)
frames = st.lists(st.tuples(frame_ids, st.binary(max_size=reference.MAX_DATA_LENGTH)),
                  max_size=reference.MAX_FRAMES)
seqs = st.integers(0, 2**32 - 1)


def _ids(sends) -> bytes:
    return struct.pack(f"={len(sends)}I", *sorted(sends))


def _reference(payload: bytes, sends):
    """The reference's reading as the compiled reader returns it: (seq, frames), or None if refused."""
    try:
        sample = decode_cycle(KEY, payload, sends, PREFIX)
    except SampleError:
        return None
    return sample.seq, sample.frames


TAKES = frozenset((0x100, 0x102, 0x700))  # what a receiving node takes of them
STAMP = 1797946953.25


def _as_read(frame) -> tuple:
    """Everything a reader sees of a received frame."""
    return (type(frame), frame.arbitration_id, frame.data, frame.dlc, frame.timestamp, frame.channel,
            frame.is_extended_id, frame.is_remote_frame, frame.is_error_frame, frame.is_fd, frame.is_rx)


def _reference_frames(payload: bytes, sends):
    """The reference's reading as the compiled frames() returns it: the counter and a frame per
    taken ID, as the in-process bus builds one (runtime.inproc_bus.data_frame), or None."""
    sample = _reference(payload, sends)
    if sample is None:
        return None
    return sample[0], [_as_read(data_frame(i, data, STAMP)) for i, data in sample[1] if i in TAKES]


def _compiled_frames(payload: bytes, sends):
    read = _cycle_sample.frames(payload, None if sends is None else _ids(sends), PREFIX, _ids(TAKES), DataFrame, STAMP)
    return None if read is None else (read[0], [_as_read(frame) for frame in read[1]])


def _agree(payload: bytes) -> None:
    """Both compiled readings (decode and frames) read or refuse ``payload`` as the reference does."""
    for sends in (None, SENDS):
        assert _cycle_sample.decode(payload, None if sends is None else _ids(sends), PREFIX) == _reference(payload,
                                                                                                           sends)
        assert _compiled_frames(payload, sends) == _reference_frames(payload, sends)


def _sealed(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body, PREFIX))


def test_the_compiled_constants_are_the_protocols():
    assert _cycle_sample.FORMAT == reference.FORMAT
    assert _cycle_sample.MAX_FRAMES == reference.MAX_FRAMES
    assert _cycle_sample.MAX_DATA_LENGTH == reference.MAX_DATA_LENGTH
    assert _cycle_sample.MAX_SAMPLE_LENGTH == reference.MAX_SAMPLE_LENGTH


@EXAMPLES
@given(seq=seqs, frames=frames, prefix=st.integers(0, 2**32 - 1))
def test_a_sample_packs_to_the_references_bytes(seq, frames, prefix):
    assert _cycle_sample.pack(seq, frames, prefix) == pack_cycle(seq, frames, prefix)


@EXAMPLES
@given(seq=st.integers(0, 2**40), frames=frames)
def test_the_counter_is_packed_modulo_2_to_the_32_as_by_the_reference(seq, frames):
    assert _cycle_sample.pack(seq, frames, PREFIX) == pack_cycle(seq, frames, PREFIX)


def test_frames_given_as_any_bytes_like_pack_as_bytes():
    frames = [(0x100, bytearray(b"\x01\x02")), (0x101, memoryview(b"\x03"))]
    assert _cycle_sample.pack(1, frames, PREFIX) == pack_cycle(1, [(i, bytes(d)) for i, d in frames], PREFIX)


@EXAMPLES
@given(seq=seqs, frames=frames)
def test_a_packed_sample_reads_back_as_the_reference_reads_it(seq, frames):
    _agree(pack_cycle(seq, frames, PREFIX))


@EXAMPLES
@given(version=st.sampled_from([reference.FORMAT, reference.FORMAT, 0, 3, 255]), seq=seqs,
       count=st.none() | st.integers(0, 255), entries=st.lists(
           st.tuples(frame_ids | st.integers(reference.MAX_FRAME_ID + 1, 2**32 - 1),
                     st.none() | st.integers(0, 255), st.binary(max_size=80)), max_size=70),
       tail=st.sampled_from([b""] * 3) | st.binary(max_size=6))
def test_a_sealed_body_of_any_layout_is_read_or_refused_as_by_the_reference(version, seq, count, entries, tail):
    # None: the count, or a frame's length, that the body really holds (so some bodies are well formed)
    body = struct.pack("<BIB", version, seq, len(entries) if count is None else count)
    for frame_id, length, data in entries:
        body += struct.pack("<IB", frame_id, len(data) if length is None else length) + data
    _agree(_sealed(body + tail))


def _body(frames, count=None, version=reference.FORMAT, lengths=None) -> bytes:
    """A sample body holding ``frames``, with its count, version or a frame's length byte as given."""
    body = struct.pack("<BIB", version, 1, len(frames) if count is None else count)
    for k, (frame_id, data) in enumerate(frames):
        length = len(data) if lengths is None or lengths[k] is None else lengths[k]
        body += struct.pack("<IB", frame_id, length) + data
    return body


# Each one well formed but for one field, so that field's check alone refuses it.
@pytest.mark.parametrize("body, field", [
    (_body([(0x100, b"")] * (reference.MAX_FRAMES + 1)), "count"),  # 65 frames that are all there
    (_body([(0x100, b"")] * reference.MAX_FRAMES, count=reference.MAX_FRAMES + 1), "count"),
    (_body([(0x100, bytes(reference.MAX_DATA_LENGTH + 1))]), "length"),  # 65 data bytes that are all there
    (_body([(0x100, bytes(8))], lengths=[9]), "length"),
    (_body([(0x100, bytes(8))], lengths=[7]), "count"),  # a byte left after the frames
    (_body([(0x100, b"")], count=2), "count"),
    (_body([(0x100, b"")], version=1), "version"),
    (_body([(reference.MAX_FRAME_ID + 1, b"")]), "frame_id"),
    (_body([(0x555, b"")]), "frame_id"),  # not a frame the key's node sends
])
def test_a_sample_wrong_in_one_field_is_refused_by_both(body, field):
    payload = _sealed(body)
    assert _cycle_sample.decode(payload, _ids(SENDS), PREFIX) is None
    with pytest.raises(SampleError) as err:
        decode_cycle(KEY, payload, SENDS, PREFIX)
    assert err.value.field == field


@pytest.mark.parametrize("frames", [
    [(0x100, b"")] * reference.MAX_FRAMES,  # the most frames
    [(0x100, bytes(reference.MAX_DATA_LENGTH))] * reference.MAX_FRAMES,  # the largest sample
    [(reference.MAX_FRAME_ID, b"\xff")],  # the highest 29-bit ID
    [],
])
def test_a_sample_at_the_bounds_is_read_by_both(frames):
    payload = _sealed(_body(frames))
    assert len(payload) <= reference.MAX_SAMPLE_LENGTH
    _agree(payload)
    assert _cycle_sample.decode(payload, _ids(SENDS), PREFIX) == (1, tuple(frames))


@EXAMPLES
@given(seq=seqs, frames=frames.filter(bool), data=st.data())
def test_a_sample_with_one_field_changed_and_sealed_again_is_read_or_refused_as_by_the_reference(seq, frames, data):
    body = bytearray(pack_cycle(seq, frames, PREFIX)[:-4])
    # A byte of the header or of an entry (count, an ID, a length), not of a frame's data.
    fields, at = [0, 5], 6
    for _, payload in frames:
        fields += [at, at + 3, at + 4]
        at += 5 + len(payload)
    where = data.draw(st.sampled_from(fields), label="field")
    body[where] = data.draw(st.integers(0, 255).filter(lambda b: b != body[where]), label="value")
    _agree(_sealed(bytes(body)))


@EXAMPLES
@given(payload=st.binary(max_size=reference.MAX_SAMPLE_LENGTH + 16))
def test_raw_bytes_are_refused_as_by_the_reference(payload):
    _agree(payload)


@EXAMPLES
@given(seq=seqs, frames=frames, data=st.data())
def test_a_damaged_or_cut_sample_is_refused_as_by_the_reference(seq, frames, data):
    payload = bytearray(pack_cycle(seq, frames, PREFIX))
    if data.draw(st.booleans(), label="cut"):
        payload = payload[:data.draw(st.integers(0, len(payload) - 1), label="length")]
    else:
        bit = data.draw(st.integers(0, 8 * len(payload) - 1), label="bit")
        payload[bit // 8] ^= 1 << (bit % 8)
    _agree(bytes(payload))


def test_a_sample_under_another_keys_crc_is_refused():
    payload = pack_cycle(1, [(0x100, b"\x01")], key_crc("fieldloop/zc/runtime/cycle"))
    assert _cycle_sample.decode(payload, None, PREFIX) is None


@pytest.mark.parametrize("args, error, message", [
    ((1, [(0x100, b"")] * (reference.MAX_FRAMES + 1), PREFIX), ValueError, "frames: 65, at most 64"),
    ((1, [(0x100, b""), (reference.MAX_FRAME_ID + 1, b"")], PREFIX), ValueError,
     "frames[1]: not in 0..536870911"),
    ((1, [(-1, b"")], PREFIX), ValueError, "frames[0]: not in 0..536870911"),
    ((1, [(0x100, bytes(reference.MAX_DATA_LENGTH + 1))], PREFIX), ValueError, "frames[0]: 65 data bytes, at most 64"),
    ((1, [(0x100, b""), [0x101, b""]], PREFIX), TypeError, "frames[1]: a (frame ID, bytes) tuple"),
    ((1, [(0x100, "text")], PREFIX), TypeError, "a bytes-like object is required, not 'str'"),
    ((1, [(1.5, b"")], PREFIX), TypeError, "'float' object cannot be interpreted as an integer"),
    ((1, 7, PREFIX), TypeError, "'int' object is not iterable"),
    ((1, [], 2**32), ValueError, "prefix: not in 0..4294967295"),
    ((1, [], -1), ValueError, "prefix: not in 0..4294967295"),
    ((1, [], None), TypeError, "'NoneType' object cannot be interpreted as an integer"),
])
def test_pack_refuses_what_no_sample_can_carry_naming_it(args, error, message):
    with pytest.raises(error) as err:
        _cycle_sample.pack(*args)
    assert str(err.value) == message


def test_frame_ids_and_prefixes_of_any_integer_type_pack_as_ints():
    assert _cycle_sample.pack(3, [(np.uint32(0x100), b"\x01")], np.int64(PREFIX)) == pack_cycle(3, [(0x100, b"\x01")],
                                                                                                PREFIX)


@pytest.mark.parametrize("args, error, says", [
    ((bytearray(10), None, PREFIX), TypeError, "payload"),
    ((bytes(10), b"\x00\x01\x00", PREFIX), TypeError, "sends"),
    ((bytes(10), [0x100], PREFIX), TypeError, "sends"),
    ((bytes(10), None, 2**32), ValueError, "prefix"),
    ((bytes(10), None), TypeError, "decode"),
])
def test_decode_refuses_arguments_of_the_wrong_kind_naming_them(args, error, says):
    with pytest.raises(error) as err:
        _cycle_sample.decode(*args)
    assert says in str(err.value)


_SAMPLE = pack_cycle(1, [(0x100, b"\x01")], PREFIX)


@pytest.mark.parametrize("args, error, says", [
    ((bytearray(_SAMPLE), None, PREFIX, _ids(TAKES), DataFrame, STAMP), TypeError, "payload"),
    ((_SAMPLE, None, PREFIX, None, DataFrame, STAMP), TypeError, "takes"),
    ((_SAMPLE, None, PREFIX, b"\x00\x01", DataFrame, STAMP), TypeError, "takes"),
    ((_SAMPLE, None, PREFIX, _ids(TAKES), data_frame, STAMP), TypeError, "frame_type"),
    ((_SAMPLE, None, PREFIX, _ids(TAKES), tuple, STAMP), TypeError, "frame_type"),
    ((_SAMPLE, None, PREFIX, _ids(TAKES), type(_cycle_sample), STAMP), TypeError, "frame_type"),  # a C type
    ((_SAMPLE, None, PREFIX, _ids(TAKES), Fraction, STAMP), TypeError, "frame_type"),  # its own __new__
    ((_SAMPLE, None, PREFIX, _ids(TAKES), DataFrame, 1), TypeError, "stamp"),
    ((_SAMPLE, None, 2**32, _ids(TAKES), DataFrame, STAMP), ValueError, "prefix"),
    ((_SAMPLE, None, PREFIX, _ids(TAKES), DataFrame), TypeError, "frames"),
])
def test_frames_refuses_arguments_of_the_wrong_kind_naming_them(args, error, says):
    with pytest.raises(error) as err:
        _cycle_sample.frames(*args)
    assert says in str(err.value)


def test_the_frames_read_are_the_in_process_buses_read_only_frames():
    frame = _cycle_sample.frames(_SAMPLE, None, PREFIX, _ids(TAKES), DataFrame, STAMP)[1][0]
    with pytest.raises(AttributeError, match="read-only"):
        frame.data = b"\x02"
    assert frame.data == b"\x01" and frame.dlc == 1


def _message(frame_id: int) -> Message:
    """A DBC message without E2E: what the bus reads of one is its ID and its ID's kind."""
    return Message(frame_id=frame_id, name=f"M{frame_id:X}", length=8, signals=[], is_extended_frame=frame_id > 0x7FF)


def _entry(takes=()) -> Incoming:
    return Incoming(KEY, [_message(i) for i in sorted(SENDS)], [_message(i) for i in takes], STAMP)


@pytest.mark.parametrize("payload, field", [
    (b"\x02", "size"),
    (_sealed(struct.pack("<BIB", 3, 1, 0)), "version"),
    (_sealed(struct.pack("<BIB", 2, 1, 1)), "count"),
    (_sealed(struct.pack("<BIB", 2, 1, 1) + struct.pack("<IB", 0x100, 9) + b"\x00"), "length"),
    (_sealed(struct.pack("<BIB", 2, 1, 1) + struct.pack("<IB", 0x555, 0)), "frame_id"),
    (pack_cycle(1, [(0x100, b"")], 0), "crc"),
])
def test_the_bus_refuses_a_sample_with_the_references_error_naming_the_field(payload, field):
    for entry in (_entry(), _entry([0x1ABCDEF])):  # read in C, or in Python
        with pytest.raises(SampleError) as err:
            entry.decode(payload, STAMP)
        assert err.value.field == field and err.value.key == KEY


def test_the_bus_reads_a_good_sample_into_the_frames_its_node_takes_as_the_reference_does():
    payload = pack_cycle(9, [(0x101, b"\x01\x02"), (0x700, b"\x05"), (0x100, b"")], PREFIX)
    seq, frames = _entry(sorted(TAKES)).decode(payload, STAMP)
    assert (seq, [_as_read(m) for m in frames]) == _reference_frames(payload, SENDS)


def test_a_node_taking_a_29_bit_frame_reads_it_as_an_extended_can_message():
    payload = pack_cycle(9, [(0x1ABCDEF, b"\x01"), (0x700, b"\x05")], PREFIX)
    entry = _entry([0x1ABCDEF, 0x700])
    seq, frames = entry.decode(payload, STAMP)
    assert seq == 9 and [(m.arbitration_id, m.is_extended_id, m.data, m.timestamp) for m in frames] == [
        (0x1ABCDEF, True, b"\x01", STAMP), (0x700, False, b"\x05", STAMP)]
