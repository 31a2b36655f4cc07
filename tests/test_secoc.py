"""Authenticated CAN commands (SecOC style): the key file, the MAC, the verifier, and the runtime's
CAN adapter refusing forged and replayed RuntimeCommand frames on a real (virtual) bus."""

import logging
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import database
from protocol.codec import MessageCodec
from protocol.errors import ConfigurationError
from protocol.secoc import (
    MAX_LEAD_MS,
    FreshnessCounter,
    SecOcKey,
    SecOcKeyError,
    SecOcStatus,
    SecOcVerifier,
    auth_frame,
    parse_auth_frame,
    reconstruct_freshness,
)
from runtime.can_io import CanIO
from runtime.commands import CanCommandSender, SetMode, SetManualOutput
from runtime.io_map import runtime_io
from runtime.modes import LoopMode
from runtime.runtime import Runtime

DETERMINISTIC = settings(derandomize=True, database=None, deadline=None)
KEY_HEX = "000102030405060708090a0b0c0d0e0f"
OTHER_HEX = "f0e0d0c0b0a090807060504030201000"
DATA_ID = 2565  # RuntimeCommand's E2E_DataID
NOW = 1_760_000_000_000  # ms since the epoch


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "command.key"
    path.write_text(KEY_HEX + "\n")
    path.chmod(0o600)
    return path


# --- key and MAC ------------------------------------------------------------------------------


def test_the_mac_is_aes_128_cmac_truncated_to_its_first_4_bytes():
    # RFC 4493, example 2: AES-128 key 2b7e1516..., a 16-byte message.
    key = SecOcKey(bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c"))
    assert key.mac(bytes.fromhex("6bc1bee22e409f96e93d7e117393172a")) == bytes.fromhex("070a16b4")


def test_a_key_file_holds_32_hex_digits(key_file):
    assert SecOcKey.load(key_file).fingerprint == SecOcKey.from_hex(KEY_HEX).fingerprint


@pytest.mark.parametrize("content", [KEY_HEX[:-2], KEY_HEX + "00", "zz" * 16, "", KEY_HEX + " " * 300])
def test_a_key_file_with_anything_else_is_refused_naming_the_file(tmp_path, content):
    path = tmp_path / "bad.key"
    path.write_text(content)
    path.chmod(0o600)
    with pytest.raises(SecOcKeyError) as raised:
        SecOcKey.load(path)
    assert raised.value.field == str(path) and "mode" not in raised.value.reason  # its content, not its mode


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o602, 0o644, 0o666])
def test_a_key_file_the_group_or_others_may_read_or_write_is_refused_naming_its_mode(key_file, mode):
    key_file.chmod(mode)
    with pytest.raises(SecOcKeyError) as raised:
        SecOcKey.load(key_file)
    assert raised.value.field == str(key_file) and f"mode {mode:04o}" in raised.value.reason
    assert KEY_HEX not in str(raised.value)


def test_a_key_is_never_shown_by_its_text():
    key = SecOcKey.from_hex(KEY_HEX)
    assert KEY_HEX not in repr(key) and KEY_HEX not in key.fingerprint


@DETERMINISTIC
@given(st.integers(-(1 << 31) + 1, (1 << 31) - 1))
def test_the_freshness_value_is_completed_from_its_low_32_bits_near_the_receivers_clock(offset):
    sent = NOW + offset
    assert reconstruct_freshness(sent & 0xFFFFFFFF, NOW) == sent


def test_a_senders_freshness_only_increases_even_when_its_clock_stands_or_steps_back():
    counter = FreshnessCounter()
    assert [counter.next(t) for t in (NOW, NOW, NOW - 5, NOW + 10)] == [NOW, NOW + 1, NOW + 2, NOW + 10]


@DETERMINISTIC
@given(st.binary(min_size=8, max_size=8), st.integers(NOW, NOW + (1 << 30)), st.integers(0, 127))
def test_any_frame_round_trips_and_any_single_bit_flip_is_refused(payload, freshness, bit):
    key = SecOcKey.from_hex(KEY_HEX)
    pair = payload + auth_frame(freshness, key.authenticate(DATA_ID, payload, freshness))

    def verify(frames: bytes) -> SecOcStatus:
        low, mac = parse_auth_frame(frames[8:])
        # The receiver's clock agrees with the sender's (within MAX_LEAD_MS).
        return SecOcVerifier(key, DATA_ID, not_before=NOW - 1).verify(frames[:8], low, mac, freshness)

    assert verify(pair) is SecOcStatus.OK
    flipped = bytearray(pair)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert verify(bytes(flipped)) is not SecOcStatus.OK


def test_the_verifier_counts_mac_failures_and_replays():
    key = SecOcKey.from_hex(KEY_HEX)
    verifier = SecOcVerifier(key, DATA_ID, not_before=NOW - 1)
    payload = bytes(8)
    mac = key.authenticate(DATA_ID, payload, NOW)
    statuses = [verifier.verify(payload, NOW & 0xFFFFFFFF, mac, NOW),
                verifier.verify(payload, NOW & 0xFFFFFFFF, mac, NOW),  # the same frame again
                verifier.verify(payload, NOW & 0xFFFFFFFF, bytes(4), NOW)]
    assert statuses == [SecOcStatus.OK, SecOcStatus.REPLAYED, SecOcStatus.BAD_MAC]
    assert (verifier.counters().ok, verifier.counters().replayed, verifier.counters().bad_mac) == (1, 1, 1)


def test_a_freshness_far_ahead_of_the_receivers_clock_is_refused_and_locks_nobody_out():
    key = SecOcKey.from_hex(KEY_HEX)
    verifier = SecOcVerifier(key, DATA_ID, not_before=NOW - 1)
    payload = bytes(8)
    ahead = NOW + MAX_LEAD_MS + 1_000  # a sender whose clock runs more than a minute fast
    assert verifier.verify(payload, ahead & 0xFFFFFFFF, key.authenticate(DATA_ID, payload, ahead), NOW) \
        is SecOcStatus.REPLAYED
    on_time = key.authenticate(DATA_ID, payload, NOW + 5)
    assert verifier.verify(payload, (NOW + 5) & 0xFFFFFFFF, on_time, NOW + 5) is SecOcStatus.OK


# --- the runtime's CAN adapter on a real bus ---------------------------------------------------


class Bench:
    """An operator bus and the runtime's adapter on one virtual channel."""

    def __init__(self, db, channel: str, command_key=None):
        self.operator = can.Bus(interface="virtual", channel=channel)
        self.runtime_bus = can.Bus(interface="virtual", channel=channel)
        self.rio = runtime_io(db)
        self.io = CanIO(self.runtime_bus, db, self.rio, command_key=command_key)
        self.y, self.fb = np.zeros(len(self.rio.inputs)), np.zeros(len(self.rio.outputs))

    def send(self, frames) -> None:
        for frame_id, data in frames:
            self.operator.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def read(self) -> list:
        self.io.read(self.y, self.fb)
        return [command for _, command in self.io.commands]

    def close(self) -> None:
        self.operator.shutdown()
        self.runtime_bus.shutdown()


@pytest.fixture
def bench(db, request, key_file):
    b = Bench(db, f"secoc-{request.node.name}", command_key=key_file)
    yield b
    b.close()


def test_a_genuine_command_is_accepted(db, bench, key_file):
    bench.send(CanCommandSender(db, key_file).frames(SetMode(2, LoopMode.MANUAL), seq=1))
    assert bench.read() == [SetMode(2, LoopMode.MANUAL)]
    assert bench.io.counters().commands_forged == bench.io.counters().commands_replayed == 0


def test_a_forged_command_with_a_wrong_mac_is_refused_and_counted(db, bench, key_file):
    command, (auth_id, auth) = CanCommandSender(db, key_file).frames(SetManualOutput(2, 1.0), seq=1)
    forged = auth[:4] + bytes(b ^ 0x01 for b in auth[4:])
    bench.send([command, (auth_id, forged)])
    assert bench.read() == []
    assert bench.io.counters().commands_forged == 1


def test_a_replayed_genuine_frame_pair_is_refused_and_counted(db, bench, key_file):
    recorded = CanCommandSender(db, key_file).frames(SetManualOutput(2, 1.0), seq=1)
    bench.send(recorded)
    assert bench.read() == [SetManualOutput(2, 1.0)]
    bench.send(recorded)  # captured off the bus and sent again, byte for byte
    assert bench.read() == []
    assert bench.io.counters().commands_replayed == 1


def test_a_command_recorded_before_the_runtime_started_is_refused_as_a_replay(db, bench, key_file):
    old = int(time.time() * 1000) - 60_000  # a minute before this runtime's adapter existed
    bench.send(CanCommandSender(db, key_file).frames(SetManualOutput(2, 1.0), seq=1, now_ms=old))
    assert bench.read() == []
    assert bench.io.counters().commands_replayed == 1


@pytest.mark.parametrize("sender_key", [None, OTHER_HEX])
def test_a_command_from_a_sender_without_the_key_is_refused_and_counted(db, bench, sender_key):
    key = None if sender_key is None else SecOcKey.from_hex(sender_key)
    bench.send(CanCommandSender(db, key).frames(SetManualOutput(2, 1.0), seq=1))  # E2E valid
    assert bench.read() + bench.read() == []  # nor when its authentication is waited for
    assert bench.io.counters().commands_forged == 1


def test_an_authentication_frame_in_the_next_read_still_authenticates(db, bench, key_file):
    command, auth = CanCommandSender(db, key_file).frames(SetMode(1, LoopMode.AUTO), seq=3)
    bench.send([command])
    assert bench.read() == []
    bench.send([auth])
    assert bench.read() == [SetMode(1, LoopMode.AUTO)]


def test_without_a_key_commands_work_unauthenticated_and_one_warning_says_so(db, caplog):
    with caplog.at_level(logging.WARNING, logger="runtime.can_io"):
        b = Bench(db, "secoc-no-key")
    try:
        assert [r.getMessage() for r in caplog.records if "not authenticated" in r.getMessage()] != []
        assert len(caplog.records) == 1
        b.send(CanCommandSender(db).frames(SetMode(2, LoopMode.MANUAL), seq=1))
        assert b.read() == [SetMode(2, LoopMode.MANUAL)]
    finally:
        b.close()


def test_a_key_on_a_dbc_without_the_authentication_frame_is_refused(key_file):
    text = (Path(database.__file__).with_name(database.DEFAULT_DBC)).read_text(encoding="utf-8")
    db = cantools.database.load_string(text.replace("BO_ 786 RuntimeCommandAuth", "BO_ 786 SomethingElse"),
                                       database_format="dbc", strict=True)
    bus = can.Bus(interface="virtual", channel="secoc-no-auth-frame")
    try:
        with pytest.raises(ConfigurationError, match="RuntimeCommandAuth"):
            CanIO(bus, db, runtime_io(db), command_key=key_file)
    finally:
        bus.shutdown()


def test_the_runtime_takes_the_key_file_for_its_can_adapter(db, baseline_coeffs, key_file):
    bus = can.Bus(interface="virtual", channel="secoc-runtime")
    try:
        with Runtime(bus, db, {"pi": baseline_coeffs}, 10, can_command_key=key_file) as runtime:
            assert runtime.io.commands_authenticated
    finally:
        bus.shutdown()


def test_the_command_frame_keeps_its_layout_and_data_id(db):
    # The MAC binds the data ID the DBC gives RuntimeCommand; the frame itself is unchanged.
    assert MessageCodec(db, "RuntimeCommand").data_id == DATA_ID
