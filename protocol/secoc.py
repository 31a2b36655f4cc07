"""Authenticated CAN frames in the style of AUTOSAR SecOC: a truncated AES-128-CMAC over the data
ID, the frame and a freshness value, so that only a holder of the key can make a frame the
receiver accepts, and only once.

Layout: a secured frame pair (AUTOSAR's "secured I-PDU collection"). The authentic frame
(``RuntimeCommand``) travels unchanged, E2E protected as before; the authentication frame
that follows it (``RuntimeCommandAuth``, 8 bytes) carries:

    bytes 0..3  SecOC_Freshness  freshness value, low 32 bits (Intel, as the DBC signal)
    bytes 4..7  SecOC_MAC        the first 4 bytes of the CMAC, in CMAC byte order

MAC input (AUTOSAR's DataToAuthenticator): the data ID (2 bytes, big-endian), the authentic
frame's bytes as sent (E2E CRC and counter included), the complete 64-bit freshness value
(8 bytes, big-endian).

Why a second frame: the command frame's 64 bits are all in use (a 32-bit value among them), and
squeezing a MAC and a freshness value into it would cost the value its range or resolution.
Commands are sporadic, so the second frame's 8 bytes cost no bus time that matters; in
exchange the MAC is 32 bits (a forgery succeeds with probability 2**-32 per attempt, and every
failed attempt is counted) and the freshness needs no resynchronisation protocol.

Freshness value: milliseconds since the Unix epoch at sending, strictly increasing per sender
(:class:`FreshnessCounter` adds 1 when two frames fall in one millisecond). A receiver takes
the full value to be the one nearest its own clock with the 32 bits received (so the clocks
may differ by up to 24 days), and accepts only values above the last one it accepted, which
starts at its own start time: nothing recorded before a receiver started can be replayed to
it, and neither side has to persist a counter. The price: the sender's clock must not run
behind the receiver's (commands would be refused until it catches up).

Everything here is pure apart from :meth:`SecOcKey.load`: the caller passes the time.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import struct
from dataclasses import dataclass

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from protocol.errors import ConfigurationError
from protocol.key_files import read_private_key

KEY_BYTES = 16  # AES-128
MAC_BYTES = 4  # truncated MAC on the wire: 32 bits
FRESHNESS_WIRE_BITS = 32  # low bits of the freshness value on the wire
# How far ahead of the receiver's clock a sender's may run, ms. A freshness value beyond it is
# refused as not fresh: accepted, it would lock out every correctly clocked sender until real
# time caught up, and frames recorded before a restart could be replayed within that lead.
MAX_LEAD_MS = 60_000
AUTH_FRAME_BYTES = 8
MAX_KEY_FILE_BYTES = 256  # 32 hex digits and some whitespace
_FRESHNESS_MASK = (1 << FRESHNESS_WIRE_BITS) - 1
_FRESHNESS_HALF = 1 << (FRESHNESS_WIRE_BITS - 1)
_HEAD = struct.Struct(">H")  # data ID
_TAIL = struct.Struct(">Q")  # complete freshness value


class SecOcKeyError(ConfigurationError):
    """A command key (file) is unusable; ``field`` is its path (or ``key``)."""


class SecOcKey:
    """One AES-128 key, ready to authenticate: the CMAC key schedule is computed once here and
    copied per frame. Its text never shows the key, only a fingerprint."""

    __slots__ = ("_cmac", "_fingerprint")

    def __init__(self, key: bytes) -> None:
        """``key``: 16 raw bytes."""
        if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
            raise SecOcKeyError("key", f"must be {KEY_BYTES} bytes")
        self._cmac = cmac.CMAC(algorithms.AES128(bytes(key)))
        # A fingerprint to name the key in logs: a hash, so it says nothing about the key.
        self._fingerprint = hashlib.sha256(b"fieldloop secoc key\0" + bytes(key)).hexdigest()[:16]

    @classmethod
    def from_hex(cls, text: str, source: str = "key") -> SecOcKey:
        """The key written as 32 hex digits (surrounding whitespace allowed)."""
        digits = text.strip()
        if len(digits) != 2 * KEY_BYTES or any(c not in "0123456789abcdefABCDEF" for c in digits):
            raise SecOcKeyError(source, f"must hold {2 * KEY_BYTES} hex digits (a {8 * KEY_BYTES}-bit key)")
        return cls(bytes.fromhex(digits))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SecOcKey:
        """The key in the file at ``path``: 32 hex digits, at most MAX_KEY_FILE_BYTES read; a file
        the group or others may access is refused (protocol.key_files)."""
        source = os.fspath(path)
        try:
            data = read_private_key(path, MAX_KEY_FILE_BYTES)
        except ConfigurationError as exc:
            raise SecOcKeyError(source, exc.reason) from None
        try:
            text = data.decode("ascii")
        except UnicodeDecodeError:
            raise SecOcKeyError(source, "not text: a key file holds 32 hex digits") from None
        return cls.from_hex(text, source)

    @property
    def fingerprint(self) -> str:
        """16 hex digits naming the key (not derived reversibly from it)."""
        return self._fingerprint

    def __repr__(self) -> str:
        return f"SecOcKey(fingerprint={self._fingerprint})"

    def authenticate(self, data_id: int, payload: bytes, freshness: int) -> bytes:
        """The truncated MAC (MAC_BYTES) of ``payload`` under ``data_id`` and the complete
        ``freshness`` value (ms, 64-bit)."""
        return self.mac(data_to_authenticator(data_id, payload, freshness))

    def mac(self, data: bytes | bytearray | memoryview) -> bytes:
        """Truncated CMAC of prepared authenticator input (see :func:`data_to_authenticator`).

        AUTOSAR truncates to the leading bytes; 32 bits are enough because a receiver answers
        each guess once, counts it, and never reveals the full MAC."""
        ctx = self._cmac.copy()
        ctx.update(data)
        return ctx.finalize()[:MAC_BYTES]


def data_to_authenticator(data_id: int, payload: bytes, freshness: int) -> bytes:
    """The MAC input: data ID (2 bytes), ``payload``, complete freshness value (8 bytes)."""
    return _HEAD.pack(data_id) + bytes(payload) + _TAIL.pack(freshness)


def reconstruct_freshness(low_bits: int, reference: int) -> int:
    """The freshness value nearest ``reference`` (ms) whose low FRESHNESS_WIRE_BITS bits are
    ``low_bits``."""
    step = (low_bits - reference) & _FRESHNESS_MASK
    if step >= _FRESHNESS_HALF:
        step -= 1 << FRESHNESS_WIRE_BITS
    return reference + step


def auth_frame(freshness: int, mac: bytes) -> bytes:
    """The authentication frame: freshness low bits (Intel), then the truncated MAC."""
    return (freshness & _FRESHNESS_MASK).to_bytes(4, "little") + bytes(mac)


def parse_auth_frame(frame: bytes) -> tuple[int, bytes] | None:
    """``(freshness low bits, truncated MAC)`` of an authentication frame; None if its length
    is wrong."""
    if len(frame) != AUTH_FRAME_BYTES:
        return None
    return int.from_bytes(frame[:4], "little"), bytes(frame[4:])


class FreshnessCounter:
    """Sender side: freshness values that only ever increase, from the sender's clock."""

    __slots__ = ("_last",)

    def __init__(self, last: int = 0) -> None:
        self._last = last

    def next(self, now_ms: int) -> int:
        """A freshness value above every earlier one: ``now_ms``, or the last one plus 1."""
        value = max(now_ms, self._last + 1)
        self._last = value
        return value


class SecOcStatus(enum.Enum):
    OK = "OK"
    BAD_MAC = "BAD_MAC"  # forged, corrupted, for another message, or a malformed frame
    REPLAYED = "REPLAYED"  # genuine MAC, freshness not above the last accepted one


@dataclass(frozen=True, slots=True)
class SecOcCounters:
    ok: int
    bad_mac: int
    replayed: int


class SecOcVerifier:
    """Receiver side for one authenticated message: the MAC must match, then the freshness must
    exceed the last accepted one (which starts at ``not_before``, ms). Counts every refusal."""

    __slots__ = ("_key", "_data_id", "_length", "_buffer", "_last", "_n_ok", "_n_bad_mac", "_n_replayed")

    def __init__(self, key: SecOcKey, data_id: int, length: int = 8, not_before: int = 0) -> None:
        """``length``: the authentic frame's bytes; ``not_before``: freshness values up to it
        are replays (the receiver's start time, ms since the epoch)."""
        if not 0 <= data_id <= 0xFFFF:
            raise ConfigurationError("data_id", f"must be 0..65535, got {data_id}")
        self._key = key
        self._data_id = data_id
        self._length = length
        # The MAC input, reused for every frame: only payload and freshness change.
        self._buffer = bytearray(_HEAD.size + length + _TAIL.size)
        _HEAD.pack_into(self._buffer, 0, data_id)
        self._last = not_before
        self._n_ok = self._n_bad_mac = self._n_replayed = 0

    @property
    def last_freshness(self) -> int:
        """The freshness value of the last accepted frame (``not_before`` before any)."""
        return self._last

    def verify(self, payload: bytes, freshness_low: int, mac: bytes, now_ms: int) -> SecOcStatus:
        """Check one authentic frame ``payload`` against its authentication frame's fields;
        ``now_ms``: the receiver's clock, to complete the freshness value."""
        if len(payload) != self._length or len(mac) != MAC_BYTES:
            self._n_bad_mac += 1
            return SecOcStatus.BAD_MAC
        freshness = reconstruct_freshness(freshness_low, now_ms)
        buffer = self._buffer
        buffer[_HEAD.size:_HEAD.size + self._length] = payload
        _TAIL.pack_into(buffer, _HEAD.size + self._length, freshness)
        if not hmac.compare_digest(self._key.mac(buffer), mac):  # constant time: no byte-wise oracle
            self._n_bad_mac += 1
            return SecOcStatus.BAD_MAC
        if freshness <= self._last or freshness > now_ms + MAX_LEAD_MS:
            self._n_replayed += 1
            return SecOcStatus.REPLAYED
        self._last = freshness
        self._n_ok += 1
        return SecOcStatus.OK

    def counters(self) -> SecOcCounters:
        return SecOcCounters(self._n_ok, self._n_bad_mac, self._n_replayed)
