"""One node's CAN frames of one cycle as one Zenoh sample: ``fieldloop/<bench>/<node>/cycle``.

Sample format 2, little-endian, 10 + sum(5 + n_i) bytes for frames of n_i data bytes::

    version   uint8    FORMAT (2); another version is refused, never guessed at
    seq       uint32   the sender's counter for this key, +1 per sample sent (wraps)
    count     uint8    frames that follow, 0..MAX_FRAMES
    count x:
      frame_id  uint32   the CAN identifier (11 or 29 bits) of a message the key's node sends
      length    uint8    n_i, 0..MAX_DATA_LENGTH
      data      n_i bytes  the frame's data exactly as the sender's CAN adapter made it
    crc       uint32   CRC-32 (zlib) over the key (UTF-8) and every byte above

**Why one sample per node and cycle.** A cycle's frames (the plant's sensors, feedback and
heartbeat; the runtime's actuators, status and heartbeat) are written together and read
together, so one sample carries them: one put and one receiving callback per node and cycle
instead of one per frame (BENCHMARKS.md, "Zenoh I/O round trip").

**Why the protected bytes, not physical values.** The payload holds the frames as they would be
on CAN, with the sender's E2E CRC and alive counter in them. The receiver's E2E checker then
works on what the sender protected: CRC under the message's data ID, sequence (the alive
counter), timeout and freshness, and the range of every signal when the codec decodes it, all
as on CAN and by the same code. A sample of physical values would have to be re-encoded on
the receiving side, and a frame whose E2E CRC the receiver computes itself protects nothing
end to end; it would also round every value through the DBC's scaling a second time.

**What the sample's own check adds.** The CRC-32 binds the payload to its key: a sample put
under another node's or bench's key fails it; so does one damaged between the sender's encoder
and the receiver's decoder. The receiver also refuses a frame ID that the key's node does not
send per the DBC (a well-sealed sample that lies about what it carries). ``seq`` is 32 bits
where the E2E counter has 4: the receiving bus counts lost samples with it (diagnostics); the
E2E rules keep using the counters in the frames.

**Why struct, not a serialization library** (CBOR, protobuf, msgpack): the format is three
fixed fields, a bounded list of (ID, bytes) and a CRC; a few lines of ``struct`` parse it with
every bound checked before anything is built, where a library would add a dependency and a
general parser to what hostile peers can reach.

Hostile input is bounded first: a payload longer than :data:`MAX_SAMPLE_LENGTH` or shorter
than :data:`MIN_SAMPLE_LENGTH` is refused before anything in it is read, a count above
:data:`MAX_FRAMES` before any frame is, and every refusal names the field (:class:`SampleError`).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Collection, Sequence
from dataclasses import dataclass

from protocol.errors import ProtocolError

FORMAT = 2
MAX_FRAMES = 64  # a node's frames of one cycle; a sender with more puts the rest in another sample
MAX_DATA_LENGTH = 64  # CAN FD's largest frame; classic CAN frames are 0..8 bytes
MAX_FRAME_ID = 0x1FFFFFFF  # 29-bit extended identifier
_HEADER = struct.Struct("<BIB")
_ENTRY = struct.Struct("<IB")
_CRC = struct.Struct("<I")
MIN_SAMPLE_LENGTH = _HEADER.size + _CRC.size
MAX_SAMPLE_LENGTH = MIN_SAMPLE_LENGTH + MAX_FRAMES * (_ENTRY.size + MAX_DATA_LENGTH)


class SampleError(ProtocolError, ValueError):
    """A Zenoh cycle sample refused: ``key`` is where it came, ``field`` the part that failed."""

    def __init__(self, key: str, field: str, reason: str):
        super().__init__(f"{key}: {field}: {reason}")
        self.key, self.field, self.reason = key, field, reason


Frame = tuple[int, bytes]  # (CAN ID, data): plain tuples, as a sample's frames are unpacked per cycle


@dataclass(frozen=True, slots=True)
class CycleSample:
    """A decoded sample: the sender's 32-bit counter and its frames, in the order sent."""

    seq: int
    frames: tuple[Frame, ...]


def key_crc(key: str) -> int:
    """CRC-32 state after the key; constant per key, so precompute it (hot path)."""
    return zlib.crc32(key.encode())


def encode_cycle(key: str, seq: int, frames: Sequence[tuple[int, bytes]], prefix: int | None = None) -> bytes:
    """The sample carrying ``frames`` ((CAN ID, data) pairs) on ``key``; ``prefix``:
    :func:`key_crc` of ``key``, if the caller keeps it. SampleError for more than
    :data:`MAX_FRAMES` frames, an ID beyond 29 bits or data beyond :data:`MAX_DATA_LENGTH`."""
    if len(frames) > MAX_FRAMES:
        raise SampleError(key, "count", f"{len(frames)} frames, at most {MAX_FRAMES}")
    for frame_id, data in frames:
        if not 0 <= frame_id <= MAX_FRAME_ID:
            raise SampleError(key, "frame_id", f"0x{frame_id:X} is no CAN identifier (0..0x{MAX_FRAME_ID:X})")
        if len(data) > MAX_DATA_LENGTH:
            raise SampleError(key, "length", f"frame of {len(data)} bytes, at most {MAX_DATA_LENGTH}")
    return pack_cycle(seq, frames, key_crc(key) if prefix is None else prefix)


def pack_cycle(seq: int, frames: Sequence[tuple[int, bytes]], prefix: int) -> bytes:
    """:func:`encode_cycle` for frames the caller has checked already (at most
    :data:`MAX_FRAMES`, IDs of 29 bits, data of at most :data:`MAX_DATA_LENGTH` bytes: a bus
    that checks each frame as it is sent), under the key whose :func:`key_crc` is ``prefix``."""
    parts = [_HEADER.pack(FORMAT, seq & 0xFFFFFFFF, len(frames))]
    for frame_id, data in frames:
        parts.append(_ENTRY.pack(frame_id, len(data)))
        parts.append(data)
    body = b"".join(parts)
    return body + _CRC.pack(zlib.crc32(body, prefix))


def decode_cycle(key: str, payload: bytes, sends: Collection[int] | None = None,
                 prefix: int | None = None) -> CycleSample:
    """The sample on ``key``, or :class:`SampleError` naming what failed: its size (bounded
    before anything is read), its CRC (damaged, or made for another key), its version, its
    frame count (above the bound, or not what the payload holds), a frame's length, or, with
    ``sends`` given (the frame IDs the key's node sends), a frame of a message it does not send."""
    size = len(payload)
    if not MIN_SAMPLE_LENGTH <= size <= MAX_SAMPLE_LENGTH:
        raise SampleError(key, "size", f"sample of {size} bytes, expected {MIN_SAMPLE_LENGTH}..{MAX_SAMPLE_LENGTH}")
    end = size - _CRC.size
    (crc,) = _CRC.unpack_from(payload, end)
    if zlib.crc32(memoryview(payload)[:end], key_crc(key) if prefix is None else prefix) != crc:
        raise SampleError(key, "crc", "sample CRC mismatch (damaged, or made for another key)")
    version, seq, count = _HEADER.unpack_from(payload)
    if version != FORMAT:
        raise SampleError(key, "version", f"sample format {version}, this reader knows {FORMAT}")
    if count > MAX_FRAMES:
        raise SampleError(key, "count", f"{count} frames, at most {MAX_FRAMES}")
    frames = []
    at = _HEADER.size
    unpack_entry = _ENTRY.unpack_from
    for index in range(count):
        if at + _ENTRY.size > end:
            raise SampleError(key, "count", f"says {count} frames, carries {index}")
        frame_id, length = unpack_entry(payload, at)
        at += _ENTRY.size
        if length > MAX_DATA_LENGTH or at + length > end:
            raise SampleError(key, "length", f"frame {index} says {length} data bytes, at most "
                                             f"{min(end - at, MAX_DATA_LENGTH)} fit")
        if frame_id > MAX_FRAME_ID:
            raise SampleError(key, "frame_id", f"0x{frame_id:X} is no CAN identifier (0..0x{MAX_FRAME_ID:X})")
        if sends is not None and frame_id not in sends:
            raise SampleError(key, "frame_id", f"frame 0x{frame_id:X}, a message this key's node does not send")
        frames.append((frame_id, payload[at:at + length]))
        at += length
    if at != end:
        raise SampleError(key, "count", f"{end - at} bytes after its {count} frames")
    return CycleSample(seq, tuple(frames))
