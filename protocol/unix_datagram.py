"""One CAN frame as one fixed-size datagram: the wire format of the unix bus (fieldloop/unix_bus.py).

Format 1, little-endian, 16 bytes for a classic frame and 72 for a CAN FD frame::

    version   uint8     FORMAT (1); another version is refused, never guessed at
    flags     uint8     bit 0 extended id, 1 remote, 2 error, 3 FD, 4 bitrate switch,
                        5 error state indicator; every other bit must be 0
    length    uint8     data bytes (classic 0..8; FD one of 0..8, 12, 16, 20, 24, 32, 48, 64);
                        a remote frame's requested length (0..8), which carries no data
    reserved  uint8     0
    id        uint32    arbitration id: < 2**11 standard, < 2**29 extended
    data      8 or 64   the frame's data, zeros after ``length``

No timestamp is sent: the receiver stamps each frame when it arrives, as python-can's other
interfaces do. A datagram is bounded by its size before anything in it is read: only
:data:`CLASSIC_SIZE` and :data:`FD_SIZE` are frames, and the size must agree with the FD flag.
Every refusal is a :class:`DatagramError` naming the field. The encoding is canonical: a
datagram that decodes re-encodes to the same bytes (padding and reserved bits are checked).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from protocol.errors import ProtocolError

FORMAT = 1
_HEADER = struct.Struct("<BBBBI")
CLASSIC_DATA, FD_DATA = 8, 64
CLASSIC_SIZE = _HEADER.size + CLASSIC_DATA
FD_SIZE = _HEADER.size + FD_DATA

FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
_KNOWN_FLAGS = FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR | FLAG_FD | FLAG_BRS | FLAG_ESI
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
_ZEROS = bytes(FD_DATA)


class DatagramError(ProtocolError, ValueError):
    """A frame that cannot be encoded, or a datagram refused: ``field`` names the part."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"unix bus datagram: {field}: {reason}")
        self.field, self.reason = field, reason


@dataclass(frozen=True, slots=True)
class FrameDatagram:
    """A decoded frame. ``length``: len(data), or a remote frame's requested length."""

    arbitration_id: int
    flags: int
    length: int
    data: bytes


def _check(arbitration_id: int, flags: int, length: int) -> None:
    if flags & ~_KNOWN_FLAGS:
        raise DatagramError("flags", f"unknown bits 0x{flags & ~_KNOWN_FLAGS:02X}")
    limit = 1 << (29 if flags & FLAG_EXTENDED else 11)
    if not 0 <= arbitration_id < limit:
        raise DatagramError("id", f"0x{arbitration_id:X} does not fit {29 if flags & FLAG_EXTENDED else 11} bits")
    if flags & FLAG_FD:
        if flags & FLAG_REMOTE:
            raise DatagramError("flags", "CAN FD has no remote frames")
        if length not in FD_LENGTHS:
            raise DatagramError("length", f"{length} is not a CAN FD frame length")
    else:
        if flags & (FLAG_BRS | FLAG_ESI):
            raise DatagramError("flags", "bitrate switch and error state indicator are CAN FD bits")
        if not 0 <= length <= CLASSIC_DATA:
            raise DatagramError("length", f"{length} bytes, a classic frame carries 0..{CLASSIC_DATA}")


def encode_datagram(arbitration_id: int, data: bytes, flags: int = 0, remote_length: int = 0) -> bytes:
    """The datagram carrying one frame; ``remote_length``: a remote frame's requested length
    (its ``data`` must be empty). :class:`DatagramError` names what does not fit."""
    remote = flags & FLAG_REMOTE
    if remote and data:
        raise DatagramError("data", "a remote frame carries no data")
    length = remote_length if remote else len(data)
    _check(arbitration_id, flags, length)
    room = FD_DATA if flags & FLAG_FD else CLASSIC_DATA
    return _HEADER.pack(FORMAT, flags, length, 0, arbitration_id) + bytes(data) + _ZEROS[: room - len(data)]


def decode_datagram(datagram: bytes) -> FrameDatagram:
    """The frame in ``datagram``, or :class:`DatagramError` naming what failed: its size (checked
    before anything is read), version, reserved byte, flags, id, length, or padding."""
    size = len(datagram)
    if size != CLASSIC_SIZE and size != FD_SIZE:
        raise DatagramError("size", f"{size} bytes, a frame is {CLASSIC_SIZE} (classic) or {FD_SIZE} (FD)")
    version, flags, length, reserved, arbitration_id = _HEADER.unpack_from(datagram)
    if version != FORMAT:
        raise DatagramError("version", f"format {version}, this reader knows {FORMAT}")
    if reserved:
        raise DatagramError("reserved", f"must be 0, got {reserved}")
    if bool(flags & FLAG_FD) != (size == FD_SIZE):
        raise DatagramError("size", f"{size} bytes with the FD flag {'set' if flags & FLAG_FD else 'clear'}")
    _check(arbitration_id, flags, length)
    carried = 0 if flags & FLAG_REMOTE else length
    body = datagram[_HEADER.size:]
    if body[carried:] != _ZEROS[: len(body) - carried]:
        raise DatagramError("data", f"bytes after the frame's {carried} must be 0")
    return FrameDatagram(arbitration_id, flags, length, bytes(body[:carried]))
