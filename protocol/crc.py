"""The CRC-8s of fieldloop's integrity checks, computed by crcmod's C extension.

- CRC-8H2F, the checksum of AUTOSAR E2E profile 2 (Crc_CalculateCRC8H2F): poly 0x2F, init
  0xFF, xorout 0xFF, not reflected; check value 0xDF for b"123456789". The CAN E2E CRC
  (:mod:`protocol.e2e`, wire format 2): Hamming distance 4 for the 72 bits it covers, so every
  1-, 2- and 3-bit error of a frame is detected (``python -m bench.e2e_margins``).
- CRC-8 SAE J1850, the checksum of AUTOSAR E2E profile 1 (Crc_CalculateCRC8): poly 0x1D, init
  0xFF, xorout 0xFF, not reflected; check value 0x4B. Hamming distance 3 at CAN frame lengths;
  kept for the comparison with wire format 1 (``bench/e2e_margins.py``).

Per-frame paths (the compiled codec, the E2E checker) call :func:`crc8_loop` on the shift
register themselves: ``crc8_loop(data, crc ^ XOR_OUT, table) ^ XOR_OUT`` is the CRC of ``data``
continued from ``crc``. That is crcmod's C loop without the Python wrapper ``mkCrcFun``
returns, whose frame costs about three quarters of the loop's own time over an 8-byte frame
(``BENCHMARKS.md``, codec).
"""

from __future__ import annotations

from collections.abc import Callable

import crcmod

BytesLike = bytes | bytearray | memoryview

XOR_OUT = 0xFF  # both CRCs: init 0xFF, final XOR 0xFF, so a CRC value is the register ^ 0xFF


def _python_loop(data: BytesLike, register: int, table: bytes) -> int:
    """The table loop in Python: the same result as crcmod's C loop, slower."""
    for byte in data:
        register = table[register ^ byte]
    return register


crc8_loop: Callable[[BytesLike, int, bytes], int]
try:
    # crcmod keeps its C loop in a private module (the one mkCrcFun's functions call), with the
    # signature (data, register, table as bytes); crcmod-plus is pinned in constraints.txt. A
    # build without the extension gets the loop above, which the tests hold to the C loop.
    from crcmod._crcfunext import _crc8 as crc8_loop
except ImportError:  # pragma: no cover - the pinned wheel has the extension
    crc8_loop = _python_loop

# The 256 register values after shifting one byte through each CRC (non-reflected), from crcmod;
# crcmod spells a polynomial with its x^8 term.
H2F_TABLE = bytes(crcmod.Crc(0x100 | 0x2F, initCrc=0xFF, rev=False, xorOut=XOR_OUT).table)
J1850_TABLE = bytes(crcmod.Crc(0x100 | 0x1D, initCrc=0xFF, rev=False, xorOut=XOR_OUT).table)


def crc8_j1850(data: BytesLike) -> int:
    """CRC-8 SAE J1850 of ``data`` (0..255)."""
    return crc8_loop(data, 0xFF, J1850_TABLE) ^ XOR_OUT


def crc8_j1850_update(crc: int, data: BytesLike) -> int:
    """Continue a CRC: ``crc8_j1850_update(crc8_j1850(a), b) == crc8_j1850(a + b)``.

    Lets callers precompute the CRC of a constant prefix (the E2E data ID).
    """
    return crc8_loop(data, crc ^ XOR_OUT, J1850_TABLE) ^ XOR_OUT


def crc8_h2f(data: BytesLike) -> int:
    """CRC-8H2F (AUTOSAR, poly 0x2F) of ``data`` (0..255)."""
    return crc8_loop(data, 0xFF, H2F_TABLE) ^ XOR_OUT


def crc8_h2f_update(crc: int, data: BytesLike) -> int:
    """Continue a CRC: ``crc8_h2f_update(crc8_h2f(a), b) == crc8_h2f(a + b)``."""
    return crc8_loop(data, crc ^ XOR_OUT, H2F_TABLE) ^ XOR_OUT
