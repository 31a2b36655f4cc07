"""The CRC-8s of fieldloop's integrity checks, computed by crcmod's C extension.

- CRC-8H2F, the checksum of AUTOSAR E2E profile 2 (Crc_CalculateCRC8H2F): poly 0x2F, init
  0xFF, xorout 0xFF, not reflected; check value 0xDF for b"123456789". The CAN E2E CRC
  (:mod:`protocol.e2e`, wire format 2): Hamming distance 4 for the 72 bits it covers, so every
  1-, 2- and 3-bit error of a frame is detected (``python -m bench.e2e_margins``).
- CRC-8 SAE J1850, the checksum of AUTOSAR E2E profile 1 (Crc_CalculateCRC8): poly 0x1D, init
  0xFF, xorout 0xFF, not reflected; check value 0x4B. Hamming distance 3 at CAN frame lengths;
  kept for the comparison with wire format 1 (``bench/e2e_margins.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import crcmod

BytesLike = bytes | bytearray | memoryview

# crcmod's initCrc is the shift-register start value XORed with xorOut, so the
# standard's init 0xFF becomes 0xFF ^ 0xFF = 0x00 here. Passing 0xFF would give
# 0xC8 for b"123456789", not the J1850 check value 0x4B.
_crc8: Callable[..., int] = crcmod.mkCrcFun(0x11D, initCrc=0x00, rev=False, xorOut=0xFF)
_crc8_h2f: Callable[..., int] = crcmod.mkCrcFun(0x12F, initCrc=0x00, rev=False, xorOut=0xFF)


def crc8_j1850(data: BytesLike) -> int:
    """CRC-8 SAE J1850 of ``data`` (0..255)."""
    return _crc8(data)


def crc8_j1850_update(crc: int, data: BytesLike) -> int:
    """Continue a CRC: ``crc8_j1850_update(crc8_j1850(a), b) == crc8_j1850(a + b)``.

    Lets callers precompute the CRC of a constant prefix (the E2E data ID).
    """
    return _crc8(data, crc)


def crc8_h2f(data: BytesLike) -> int:
    """CRC-8H2F (AUTOSAR, poly 0x2F) of ``data`` (0..255)."""
    return _crc8_h2f(data)


def crc8_h2f_update(crc: int, data: BytesLike) -> int:
    """Continue a CRC: ``crc8_h2f_update(crc8_h2f(a), b) == crc8_h2f(a + b)``."""
    return _crc8_h2f(data, crc)
