"""One CAN frame as one Zenoh sample: ``fieldloop/<bench>/<node>/<Message>`` -> the frame's bytes.

Sample format 1, little-endian, 10 + n + 4 bytes (n = the frame's data length, 0..64)::

    version   uint8    FORMAT (1); another version is refused, never guessed at
    frame_id  uint32   the CAN identifier of the message the key names
    seq       uint32   the sender's counter for this message, +1 per frame sent (wraps)
    length    uint8    n
    data      n bytes  the frame's data exactly as the sender's CAN adapter made it
    crc       uint32   CRC-32 (zlib) over the key (UTF-8) and every byte above

**Why the protected bytes, not physical values.** The payload is the frame as it would be on
CAN, with the sender's E2E CRC and alive counter in it. The receiver's E2E checker then
works on what the sender protected: CRC under the message's data ID, sequence (the alive
counter), timeout and freshness, and the range of every signal when the codec decodes it, all
as on CAN and by the same code. A sample of physical values would have to be re-encoded on
the receiving side, and a frame whose E2E CRC the receiver computes itself protects nothing
end to end; it would also round every value through the DBC's scaling a second time.

**What the sample's own check adds.** The CRC-32 binds the payload to its key: a sample put
under another message's key (masquerade) fails it, as a frame under the wrong CAN ID fails its
E2E CRC; so does one damaged between the sender's encoder and the receiver's decoder. ``seq``
is 32 bits where the E2E counter has 4: the receiving bus counts lost samples with it
(diagnostics); the E2E rules keep using the counter in the data.

Hostile input is bounded first: a payload longer than :data:`MAX_SAMPLE_LENGTH` or shorter
than :data:`MIN_SAMPLE_LENGTH` is refused before anything in it is read, and every refusal
names the field (:class:`SampleError`).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from protocol.errors import ProtocolError

FORMAT = 1
MAX_DATA_LENGTH = 64  # CAN FD's largest frame; classic CAN frames are 0..8 bytes
_HEADER = struct.Struct("<BIIB")
_CRC = struct.Struct("<I")
MIN_SAMPLE_LENGTH = _HEADER.size + _CRC.size
MAX_SAMPLE_LENGTH = MIN_SAMPLE_LENGTH + MAX_DATA_LENGTH


class SampleError(ProtocolError, ValueError):
    """A Zenoh frame sample refused: ``key`` is where it came, ``field`` the part that failed."""

    def __init__(self, key: str, field: str, reason: str):
        super().__init__(f"{key}: {field}: {reason}")
        self.key, self.field, self.reason = key, field, reason


@dataclass(frozen=True, slots=True)
class FrameSample:
    """A decoded sample: the frame's CAN ID, the sender's 32-bit counter, the frame's data."""

    frame_id: int
    seq: int
    data: bytes


def key_crc(key: str) -> int:
    """CRC-32 state after the key; constant per message key, so precompute it (hot path)."""
    return zlib.crc32(key.encode())


def encode_frame(key: str, frame_id: int, seq: int, data: bytes, prefix: int | None = None) -> bytes:
    """The sample carrying ``data`` (a CAN frame's bytes) on ``key``; ``prefix``: :func:`key_crc`
    of ``key``, if the caller keeps it."""
    if len(data) > MAX_DATA_LENGTH:
        raise SampleError(key, "length", f"frame of {len(data)} bytes, at most {MAX_DATA_LENGTH}")
    body = _HEADER.pack(FORMAT, frame_id, seq & 0xFFFFFFFF, len(data)) + bytes(data)
    crc = zlib.crc32(body, key_crc(key) if prefix is None else prefix)
    return body + _CRC.pack(crc)


def decode_frame(key: str, payload: bytes, frame_id: int | None = None, prefix: int | None = None) -> FrameSample:
    """The sample on ``key``, or :class:`SampleError` naming what failed: its size (bounded
    before anything is read), its CRC (damaged, or made for another key), its version, its
    length field, or, with ``frame_id`` given, a frame of another message than the key's."""
    size = len(payload)
    if not MIN_SAMPLE_LENGTH <= size <= MAX_SAMPLE_LENGTH:
        raise SampleError(key, "size", f"sample of {size} bytes, expected {MIN_SAMPLE_LENGTH}..{MAX_SAMPLE_LENGTH}")
    body = memoryview(payload)[:-_CRC.size]
    (crc,) = _CRC.unpack_from(payload, size - _CRC.size)
    if zlib.crc32(body, key_crc(key) if prefix is None else prefix) != crc:
        raise SampleError(key, "crc", "sample CRC mismatch (damaged, or made for another key)")
    version, sent_id, seq, length = _HEADER.unpack_from(payload)
    if version != FORMAT:
        raise SampleError(key, "version", f"sample format {version}, this reader knows {FORMAT}")
    if length != size - MIN_SAMPLE_LENGTH:
        raise SampleError(key, "length", f"says {length} data bytes, carries {size - MIN_SAMPLE_LENGTH}")
    if frame_id is not None and sent_id != frame_id:
        raise SampleError(key, "frame_id", f"frame 0x{sent_id:X} on the key of frame 0x{frame_id:X}")
    return FrameSample(sent_id, seq, bytes(body[_HEADER.size:]))
