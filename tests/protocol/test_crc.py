"""CRC-8H2F (AUTOSAR E2E profile 2, the CAN E2E CRC) and CRC-8 SAE J1850 (profile 1, the Zenoh
samples' CRC)."""

import crcmod
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.crc import (
    H2F_TABLE,
    J1850_TABLE,
    XOR_OUT,
    _python_loop,
    crc8_h2f,
    crc8_h2f_update,
    crc8_j1850,
    crc8_j1850_update,
    crc8_loop,
)

DETERMINISTIC = settings(derandomize=True, database=None, deadline=None)


def test_check_value_of_123456789_is_0x4b():
    assert crc8_j1850(b"123456789") == 0x4B


# Test vectors of the AUTOSAR CRC library specification (Crc_CalculateCRC8).
@pytest.mark.parametrize(
    ("data", "crc"),
    [
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("332255AABBCCDDEEFF", 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_matches_autosar_crc8_test_vectors(data, crc):
    assert crc8_j1850(bytes.fromhex(data)) == crc


@DETERMINISTIC
@given(st.binary(max_size=16), st.binary(max_size=16))
def test_update_continues_a_crc_over_concatenated_data(head, tail):
    assert crc8_j1850_update(crc8_j1850(head), tail) == crc8_j1850(head + tail)


def test_h2f_check_value_of_123456789_is_0xdf():
    assert crc8_h2f(b"123456789") == 0xDF


# Test vectors of the AUTOSAR CRC library specification (Crc_CalculateCRC8H2F).
@pytest.mark.parametrize(
    ("data", "crc"),
    [
        ("00000000", 0x12),
        ("F20183", 0xC2),
        ("0FAA0055", 0xC6),
        ("00FF5511", 0x77),
        ("332255AABBCCDDEEFF", 0x11),
        ("926B55", 0x33),
        ("FFFFFFFF", 0x6C),
    ],
)
def test_h2f_matches_autosar_crc8h2f_test_vectors(data, crc):
    assert crc8_h2f(bytes.fromhex(data)) == crc


@DETERMINISTIC
@given(st.binary(max_size=16), st.binary(max_size=16))
def test_h2f_update_continues_a_crc_over_concatenated_data(head, tail):
    assert crc8_h2f_update(crc8_h2f(head), tail) == crc8_h2f(head + tail)


@DETERMINISTIC
@given(st.binary(max_size=16), st.integers(0, 255))
def test_the_per_frame_loop_gives_crcmods_public_crc(data, crc):
    # The hot paths call the C loop on the shift register; mkCrcFun's function is the reference.
    h2f = crcmod.mkCrcFun(0x12F, initCrc=0x00, rev=False, xorOut=0xFF)
    j1850 = crcmod.mkCrcFun(0x11D, initCrc=0x00, rev=False, xorOut=0xFF)
    assert crc8_loop(data, crc ^ XOR_OUT, H2F_TABLE) ^ XOR_OUT == h2f(data, crc) == crc8_h2f_update(crc, data)
    assert crc8_loop(data, crc ^ XOR_OUT, J1850_TABLE) ^ XOR_OUT == j1850(data, crc) == crc8_j1850_update(crc, data)


@DETERMINISTIC
@given(st.binary(max_size=16), st.integers(0, 255))
def test_the_python_fallback_loop_gives_the_c_loops_register(data, register):
    assert _python_loop(data, register, H2F_TABLE) == crc8_loop(data, register, H2F_TABLE)


def test_the_loop_takes_a_memoryview_slice():
    frame = bytearray(b"\x00123456789")
    assert crc8_h2f_update(crc8_h2f(b""), memoryview(frame)[1:]) == crc8_h2f(b"123456789") == 0xDF
