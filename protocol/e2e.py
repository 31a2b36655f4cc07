"""End-to-end (E2E) protection in the style of AUTOSAR E2E profile 1/11, wire format 2.

Frame layout (matches the DBC): byte 0 is the CRC, the low nibble of byte 1 is
a 4-bit alive counter (0..15, wraps). The CRC is CRC-8H2F (AUTOSAR E2E profile
2's polynomial 0x2F, :func:`protocol.crc.crc8_h2f`) over the two data-ID bytes
``[data_id & 0xFF, data_id >> 8]`` followed by payload bytes 1..end, i.e.
everything except the CRC byte itself. The data ID is never sent; it makes a
frame from one message fail the CRC of another (masquerade).

Wire format 2 (the DBCs' ``VERSION`` strings end in :data:`WIRE_FORMAT`) differs
from format 1 in the CRC, whose polynomial 0x1D (CRC-8 SAE J1850) has Hamming
distance 3 at these lengths and missed 0.48 % of 3-bit errors; 0x2F misses none
(``python -m bench.e2e_margins``). A format-1 peer fails nearly every CRC, so the
two never interoperate silently: the receiver times out. Format 2 also adds the
freshness rules of :class:`E2EChecker` (STALE, EARLY); they change no frame.

Written by hand on purpose: no maintained library implements E2E profile 1 on
top of cantools-packed bytes, and the logic is small enough to own and test.
Everything here is pure: bytes in, bytes or a status out, no clock, no I/O.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from protocol.crc import H2F_TABLE, XOR_OUT, crc8_h2f, crc8_h2f_update, crc8_loop
from protocol.errors import ConfigurationError

WIRE_FORMAT = 2  # the number the DBCs' VERSION strings end in
CRC_BYTE = 0
COUNTER_BYTE = 1
COUNTER_MASK = 0x0F
COUNTER_MODULO = 16
MIN_PROTECTED_LENGTH = 2  # CRC byte + counter byte

# Marks "no reference counter": after construction and after a TIMEOUT.
_NO_REFERENCE = -1


class E2EStatus(enum.Enum):
    """Result of checking one received frame, or of ending a receiver cycle."""

    OK = "OK"
    REPEATED = "REPEATED"
    WRONG_SEQUENCE = "WRONG_SEQUENCE"
    BAD_CRC = "BAD_CRC"
    BAD_LENGTH = "BAD_LENGTH"
    TIMEOUT = "TIMEOUT"
    STALE = "STALE"  # the accepted frame's counter with other content: one of the two is old
    EARLY = "EARLY"  # periodic stream: counter ahead of the cycles elapsed (not an error alone)


_OK, _REPEATED, _STALE, _EARLY = E2EStatus.OK, E2EStatus.REPEATED, E2EStatus.STALE, E2EStatus.EARLY
_WRONG_SEQUENCE, _BAD_CRC, _BAD_LENGTH = E2EStatus.WRONG_SEQUENCE, E2EStatus.BAD_CRC, E2EStatus.BAD_LENGTH


@dataclass(frozen=True, slots=True)
class E2ECounters:
    """How many times each status was returned by one checker.

    ``timeout`` counts receiver cycles that ended in TIMEOUT (one per cycle
    while the stream stays silent), not timeout episodes.
    """

    ok: int
    repeated: int
    wrong_sequence: int
    bad_crc: int
    bad_length: int
    timeout: int
    stale: int = 0
    early: int = 0

    def __getitem__(self, status: E2EStatus) -> int:
        """Count for ``status``, so the snapshot reads like a mapping."""
        count: int = getattr(self, status.name.lower())
        return count

    def as_dict(self) -> dict[E2EStatus, int]:
        """The counts keyed by status (allocates; for reports, not the loop)."""
        return {status: self[status] for status in E2EStatus}


def _check_data_id(data_id: int) -> None:
    if not 0 <= data_id <= 0xFFFF:
        raise ConfigurationError("data_id", f"must be 0..65535, got {data_id}")


def data_id_crc(data_id: int) -> int:
    """CRC state after the two data-ID bytes; constant per message, so precompute it."""
    _check_data_id(data_id)
    return crc8_h2f(bytes((data_id & 0xFF, data_id >> 8)))


def data_id_register(data_id: int) -> int:
    """The CRC's shift register after the two data-ID bytes (``data_id_crc ^ XOR_OUT``): what a
    check that runs the table loop itself (the checker, the compiled receive table) continues from."""
    return data_id_crc(data_id) ^ XOR_OUT


def compute_crc(payload: bytes, data_id: int) -> int:
    """E2E CRC of ``payload`` under ``data_id`` (byte 0 of ``payload`` is ignored)."""
    return crc8_h2f_update(data_id_crc(data_id), payload[1:])


def protect_with_prefix(payload: bytes, prefix_crc: int, counter: int) -> bytes:
    """``protect`` with the data-ID CRC precomputed by ``data_id_crc`` (hot path)."""
    frame = bytearray(payload)
    frame[COUNTER_BYTE] = (frame[COUNTER_BYTE] & 0xF0) | (counter & COUNTER_MASK)
    frame[CRC_BYTE] = crc8_h2f_update(prefix_crc, memoryview(frame)[1:])
    return bytes(frame)


def protect(payload: bytes, data_id: int, counter: int) -> bytes:
    """Copy of ``payload`` with the counter nibble and CRC byte written.

    ``counter`` is taken mod 16, so a free-running cycle count can be passed.
    The high nibble of byte 1 and bytes 2..end are left as they are.
    """
    if len(payload) < MIN_PROTECTED_LENGTH:
        raise ConfigurationError(
            "payload",
            f"E2E needs at least {MIN_PROTECTED_LENGTH} bytes, got {len(payload)}",
        )
    return protect_with_prefix(payload, data_id_crc(data_id), counter)


def crc_ok(payload: bytes, data_id: int) -> bool:
    """True when byte 0 of ``payload`` is its E2E CRC under ``data_id``."""
    if len(payload) < MIN_PROTECTED_LENGTH:
        return False
    return payload[CRC_BYTE] == compute_crc(payload, data_id)


class E2EChecker:
    """Receiver-side E2E state machine for one message stream.

    One instance per receiver per message. It has no clock: the owner calls
    ``check`` for every received frame and ``end_cycle`` once per receiver
    cycle, and timeouts are counted in cycles.

    ``check`` order: wrong length -> BAD_LENGTH; bad CRC -> BAD_CRC; otherwise
    delta = (counter - reference) mod 16: 0 -> REPEATED when the bytes are the
    reference frame's, STALE when they differ; 1..max_delta_counter -> OK (or
    EARLY, below), else WRONG_SEQUENCE. With the default max_delta_counter=1 any
    lost frame is a WRONG_SEQUENCE. The reference frame is the last frame that
    moved the reference counter (OK, EARLY, WRONG_SEQUENCE or a resync).

    Freshness. A 4-bit counter cannot tell a frame from one 16 or 32 frames
    older: such a replay lands on the next counter. Two rules make it count:

    - STALE: no sender repeats a counter with other content, so when that
      happens one of the two frames is old. The checker cannot tell which, so
      STALE withdraws this cycle's OK (for the timeout) and the owner must drop
      the value it took from this stream in this cycle (``runtime.can_io`` does).
    - EARLY (``periodic=True`` only: the sender sends once per receiver cycle
      and the owner calls ``end_cycle`` every cycle): in a cycle after an OK one
      the counter may advance by one step, after k cycles without an OK frame
      by k + 1 steps, at most ``max_delta_counter + 1`` (lost frames, one period
      of jitter). A frame further ahead is EARLY: not to be used, but the
      reference follows it, so a burst that piled up while the receiver stalled
      costs no error, and the genuine frame that an old one ran ahead of is then
      STALE. WRONG_SEQUENCE and STALE leave no steps for the rest of the cycle.

    So a single old frame injected into a live periodic stream is never the
    value of a cycle, whatever its age or its place in the cycle, as long as the
    genuine frames keep coming (tests and ``bench.e2e_margins``); it can still
    cost the stream a cycle. An old frame that replaces a lost genuine one
    cannot be told from it: 4 bits say no more.

    Resynchronisation (AUTOSAR's INITIAL state): with no reference counter,
    i.e. after construction or after a TIMEOUT, the first frame with a good
    CRC is OK whatever its counter, and its counter becomes the reference. A
    frame replayed into that moment cannot be told from a fresh one.

    WRONG_SEQUENCE still moves the reference to the received counter, so after
    a burst of lost frames the stream is OK again from the next frame on
    instead of staying out of sequence forever.

    BAD_LENGTH and BAD_CRC frames leave the reference untouched: their counter
    cannot be trusted. Payloads are kept by reference: pass ``bytes``.
    """

    __slots__ = (
        "_data_id",
        "_register",
        "_length",
        "_max_delta",
        "_timeout_cycles",
        "_periodic",
        "_max_steps",
        "_steps",
        "_reference",
        "_reference_frame",
        "_silent_cycles",
        "_ok_this_cycle",
        "_n_ok",
        "_n_repeated",
        "_n_wrong_sequence",
        "_n_bad_crc",
        "_n_bad_length",
        "_n_timeout",
        "_n_stale",
        "_n_early",
    )

    def __init__(
        self,
        data_id: int,
        length: int = 8,
        max_delta_counter: int = 1,
        timeout_cycles: int = 3,
        periodic: bool = False,
    ) -> None:
        """``length`` in bytes; ``timeout_cycles`` in receiver cycles (>= 1);
        ``periodic``: one frame per receiver cycle, so EARLY applies (class docstring)."""
        if length < MIN_PROTECTED_LENGTH:
            raise ConfigurationError(
                "length", f"must be at least {MIN_PROTECTED_LENGTH} bytes, got {length}"
            )
        # 15 is excluded: delta 15 is the previous frame again (counter - 1).
        if not 1 <= max_delta_counter <= COUNTER_MODULO - 2:
            raise ConfigurationError(
                "max_delta_counter",
                f"must be 1..{COUNTER_MODULO - 2}, got {max_delta_counter}",
            )
        if timeout_cycles < 1:
            raise ConfigurationError(
                "timeout_cycles", f"must be >= 1, got {timeout_cycles}"
            )
        self._data_id = data_id
        self._register = data_id_register(data_id)
        self._length = length
        self._max_delta = max_delta_counter
        self._timeout_cycles = timeout_cycles
        self._periodic = periodic
        self._max_steps = max_delta_counter + 1
        self._steps = self._max_steps  # counter steps still allowed this cycle
        self._reference = _NO_REFERENCE
        self._reference_frame = b""
        self._silent_cycles = 0
        self._ok_this_cycle = False
        self._n_ok = 0
        self._n_repeated = 0
        self._n_wrong_sequence = 0
        self._n_bad_crc = 0
        self._n_bad_length = 0
        self._n_timeout = 0
        self._n_stale = 0
        self._n_early = 0

    @property
    def data_id(self) -> int:
        return self._data_id

    @property
    def length(self) -> int:
        """Expected frame length in bytes."""
        return self._length

    @property
    def max_delta_counter(self) -> int:
        return self._max_delta

    @property
    def timeout_cycles(self) -> int:
        """Consecutive cycles without an OK frame that make a TIMEOUT."""
        return self._timeout_cycles

    @property
    def periodic(self) -> bool:
        """Whether the EARLY rule applies (one frame per receiver cycle)."""
        return self._periodic

    def check(self, payload: bytes) -> E2EStatus:
        """Status of one received frame; only OK frames should be used."""
        # Runs for every frame: statuses and byte positions are module constants (_OK, 0, 1,
        # 0x0F), not enum attributes, which would cost two lookups each; the CRC is crcmod's C
        # loop called on the register (protocol.crc), not through a wrapper's frame.
        if len(payload) != self._length:
            self._n_bad_length += 1
            return _BAD_LENGTH
        if payload[0] ^ 0xFF != crc8_loop(payload[1:], self._register, H2F_TABLE):
            self._n_bad_crc += 1
            return _BAD_CRC
        counter = payload[1] & 0x0F
        reference = self._reference
        # No reference: resynchronise, i.e. accept as if it were the next counter.
        delta = 1 if reference == _NO_REFERENCE else (counter - reference) & 0x0F
        if delta == 0:
            if payload == self._reference_frame:
                self._n_repeated += 1
                return _REPEATED
            self._steps = 0
            self._ok_this_cycle = False
            self._n_stale += 1
            return _STALE
        # Every other CRC-valid frame becomes the reference (see WRONG_SEQUENCE above).
        self._reference = counter
        self._reference_frame = payload
        if delta > self._max_delta:
            self._steps = 0
            self._n_wrong_sequence += 1
            return _WRONG_SEQUENCE
        if self._periodic:
            if delta > self._steps:
                self._steps = 0
                self._n_early += 1
                return _EARLY
            self._steps -= delta
        self._n_ok += 1
        self._ok_this_cycle = True
        return _OK

    def end_cycle(self) -> E2EStatus | None:
        """Close one receiver cycle: TIMEOUT or None.

        TIMEOUT once ``timeout_cycles`` consecutive cycles passed without an OK
        frame, and again every further silent cycle. A TIMEOUT drops the
        reference counter so the next good frame resynchronises.
        """
        if self._ok_this_cycle:
            self._ok_this_cycle = False
            self._silent_cycles = 0
            # From the last OK frame, not a running balance: a late frame grants no lasting slack.
            self._steps = 1
            return None
        # Saturate so a long silence does not grow the int.
        if self._silent_cycles < self._timeout_cycles:
            self._silent_cycles += 1
        self._steps = min(self._silent_cycles + 1, self._max_steps)
        if self._silent_cycles < self._timeout_cycles:
            return None
        self._reference = _NO_REFERENCE
        self._n_timeout += 1
        return E2EStatus.TIMEOUT

    def counters(self) -> E2ECounters:
        """Frozen snapshot of how often each status was returned so far."""
        return E2ECounters(
            ok=self._n_ok,
            repeated=self._n_repeated,
            wrong_sequence=self._n_wrong_sequence,
            bad_crc=self._n_bad_crc,
            bad_length=self._n_bad_length,
            timeout=self._n_timeout,
            stale=self._n_stale,
            early=self._n_early,
        )
