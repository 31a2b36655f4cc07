"""CRC-8 SAE J1850, the checksum of AUTOSAR E2E profile 1 (Crc_CalculateCRC8).

Parameters: poly 0x1D, init 0xFF, xorout 0xFF, not reflected; check value
0x4B for b"123456789". Computed by crcmod's C extension.
"""

from __future__ import annotations

from collections.abc import Callable

import crcmod

BytesLike = bytes | bytearray | memoryview

# crcmod's initCrc is the shift-register start value XORed with xorOut, so the
# standard's init 0xFF becomes 0xFF ^ 0xFF = 0x00 here. Passing 0xFF would give
# 0xC8 for b"123456789", not the J1850 check value 0x4B.
_crc8: Callable[..., int] = crcmod.mkCrcFun(0x11D, initCrc=0x00, rev=False, xorOut=0xFF)


def crc8_j1850(data: BytesLike) -> int:
    """CRC-8 SAE J1850 of ``data`` (0..255)."""
    return _crc8(data)


def crc8_j1850_update(crc: int, data: BytesLike) -> int:
    """Continue a CRC: ``crc8_j1850_update(crc8_j1850(a), b) == crc8_j1850(a + b)``.

    Lets callers precompute the CRC of a constant prefix (the E2E data ID).
    """
    return _crc8(data, crc)
