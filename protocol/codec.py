"""Encoding and decoding one CAN message: physical values <-> E2E-protected bytes.

cantools does all the bit packing and scaling. Range checks are done here,
against per-signal bounds precomputed from the DBC, and cantools is then called
with ``strict=False``: same guarantees as ``strict=True``, about half the time,
and errors that name the message and signal the fieldloop way.

Integrity is not checked by ``MessageCodec.decode``: an ``E2EChecker`` does it
so the runtime can count statuses. The receive pattern is::

    status = checker.check(payload)
    if status is E2EStatus.OK:
        values = codec.decode(payload)

``Receiver`` bundles exactly that. A receiver that keeps one value per cycle
must also drop the value it took in the current cycle when a later frame of
the stream is STALE (see ``E2EChecker``: one of the two frames is old).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import cast

from cantools.database.can import Database, Message, Signal

from protocol.database import (
    E2E_COUNTER_SIGNAL,
    E2E_CRC_SIGNAL,
    E2E_SIGNALS,
    e2e_data_id,
    get_message,
)
from protocol.e2e import (
    COUNTER_MASK,
    E2EChecker,
    E2ECounters,
    E2EStatus,
    data_id_crc,
    protect_with_prefix,
)
from protocol.errors import ConfigurationError, DatabaseError, DecodeError, EncodeError


@dataclass(frozen=True, slots=True)
class _Bounds:
    """Accepted physical range of one application signal, in its unit."""

    name: str
    low: float  # minimum minus the tolerance below
    high: float  # maximum plus the tolerance below
    minimum: float
    maximum: float
    unit: str
    integral: bool  # raw == physical: fractional values would be rounded away


def _raw_limits(signal: Signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def _bounds(message: Message, signal: Signal) -> _Bounds:
    if signal.is_float:
        raise DatabaseError(
            f"signal {signal.name!r}: float signals are not supported", message.name
        )
    raw_low, raw_high = _raw_limits(signal)
    ends = sorted(
        (
            raw_low * signal.scale + signal.offset,
            raw_high * signal.scale + signal.offset,
        )
    )
    minimum = ends[0] if signal.minimum is None else float(signal.minimum)
    maximum = ends[1] if signal.maximum is None else float(signal.maximum)
    # Same tolerance cantools' strict mode uses: lets a decoded value whose
    # float arithmetic landed a hair outside the range be re-encoded, and is far
    # too small to round to a raw value past the limits.
    tolerance = abs(signal.scale) * 1e-6
    for end in (minimum, maximum):
        raw = round((end - signal.offset) / signal.scale)
        # With strict=False cantools would silently truncate a raw value that
        # does not fit, so the DBC range must lie inside the bit range.
        if not raw_low <= raw <= raw_high:
            raise DatabaseError(
                f"signal {signal.name!r}: range [{minimum}, {maximum}] does not fit "
                f"{signal.length} bits at scale {signal.scale}, offset {signal.offset}",
                message.name,
            )
    integral = float(signal.scale).is_integer() and float(signal.offset).is_integer()
    return _Bounds(
        name=signal.name,
        low=minimum - tolerance,
        high=maximum + tolerance,
        minimum=minimum,
        maximum=maximum,
        unit=signal.unit or "",
        integral=integral,
    )


class MessageCodec:
    """Encoder/decoder of one message of a cantools database.

    Everything that depends only on the DBC (signal order, bounds, E2E data ID
    and its CRC prefix) is computed once here; ``encode`` and ``decode`` run
    every cycle.
    """

    __slots__ = (
        "_message",
        "_name",
        "_frame_id",
        "_length",
        "_data_id",
        "_prefix_crc",
        "_signal_names",
        "_bounds",
    )

    def __init__(self, db: Database, message_name: str) -> None:
        message = get_message(db, message_name)
        if message.is_container or message.is_multiplexed():
            raise DatabaseError(
                "container and multiplexed messages are not supported", message.name
            )
        self._message = message
        self._name: str = message.name
        self._frame_id: int = message.frame_id
        self._length: int = message.length
        self._data_id = e2e_data_id(message)
        self._prefix_crc = (
            data_id_crc(self._data_id) if self._data_id is not None else 0
        )
        application = [s for s in message.signals if s.name not in E2E_SIGNALS]
        self._signal_names: tuple[str, ...] = tuple(s.name for s in application)
        self._bounds: tuple[_Bounds, ...] = tuple(
            _bounds(message, s) for s in application
        )

    @property
    def name(self) -> str:
        return self._name

    @property
    def frame_id(self) -> int:
        return self._frame_id

    @property
    def length(self) -> int:
        """Frame length in bytes (the DLC)."""
        return self._length

    @property
    def data_id(self) -> int | None:
        """E2E data ID, None for an unprotected message."""
        return self._data_id

    @property
    def protected(self) -> bool:
        return self._data_id is not None

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Application signals (E2E signals excluded), in DBC order."""
        return self._signal_names

    def encode(self, values: Mapping[str, float], counter: int | None = None) -> bytes:
        """Frame bytes for ``values`` (physical, in each signal's DBC unit).

        Every application signal is required and none other is accepted.
        ``counter`` is the E2E alive counter (taken mod 16), required for a
        protected message and ignored for an unprotected one. Unused bits are 0.
        """
        data: dict[str, float] = {}
        for bounds in self._bounds:
            name = bounds.name
            try:
                value = values[name]
            except KeyError:
                raise EncodeError(self._name, name, "value missing") from None
            try:
                in_range = bounds.low <= value <= bounds.high  # False for NaN
                fractional = bounds.integral and value % 1 != 0
            except TypeError:
                raise EncodeError(
                    self._name, name, f"{value!r} is not a number"
                ) from None
            if not in_range:
                unit = f" {bounds.unit}" if bounds.unit else ""
                raise EncodeError(
                    self._name,
                    name,
                    f"{value!r}{unit} outside [{bounds.minimum}, {bounds.maximum}]",
                )
            if fractional:
                raise EncodeError(self._name, name, f"{value!r} is not an integer")
            data[name] = value
        if len(values) != len(data):
            extra = sorted(set(values) - set(data))
            raise EncodeError(
                self._name,
                extra[0] if len(extra) == 1 else None,
                f"unexpected signals {extra}",
            )
        if self._data_id is None:
            return self._message.encode(data, scaling=True, padding=False, strict=False)
        if counter is None:
            raise EncodeError(
                self._name, E2E_COUNTER_SIGNAL, "counter required (E2E protected)"
            )
        data[E2E_CRC_SIGNAL] = 0
        data[E2E_COUNTER_SIGNAL] = counter & COUNTER_MASK
        frame = self._message.encode(data, scaling=True, padding=False, strict=False)
        return protect_with_prefix(frame, self._prefix_crc, counter)

    def decode(self, payload: bytes) -> dict[str, float]:
        """Physical values of the application signals (E2E signals stripped).

        No integrity check (see the module docstring). Signals with integer
        scaling (modes, fault bits, counters) come back as ``int``.
        """
        if len(payload) != self._length:
            raise DecodeError(self._name, self._length, len(payload))
        decoded = self._message.decode_simple(
            payload,
            decode_choices=False,
            scaling=True,
            allow_truncated=False,
            allow_excess=False,
        )
        # decode_choices=False: every value is an int or a float, never a choice name.
        numeric = cast("dict[str, float]", decoded)
        return {name: numeric[name] for name in self._signal_names}


@dataclass(frozen=True, slots=True)
class Reception:
    """Outcome of one received frame: ``values`` only when ``status`` is OK."""

    status: E2EStatus
    values: dict[str, float] | None


class Receiver:
    """Checker + codec for one protected message: check, then decode if OK."""

    __slots__ = ("_codec", "_checker")

    def __init__(
        self,
        codec: MessageCodec,
        max_delta_counter: int = 1,
        timeout_cycles: int = 3,
        periodic: bool = False,
    ) -> None:
        """``timeout_cycles`` in receiver cycles; ``periodic``: one frame per receiver
        cycle (the EARLY rule); see ``E2EChecker``."""
        if codec.data_id is None:
            raise ConfigurationError(
                "codec", f"message {codec.name!r} is not E2E protected"
            )
        self._codec = codec
        self._checker = E2EChecker(
            codec.data_id, codec.length, max_delta_counter, timeout_cycles, periodic
        )

    @property
    def codec(self) -> MessageCodec:
        return self._codec

    @property
    def checker(self) -> E2EChecker:
        return self._checker

    def receive(self, payload: bytes) -> Reception:
        """Check ``payload``; decode it only if the checker says OK."""
        status = self._checker.check(payload)
        if status is E2EStatus.OK:
            return Reception(status, self._codec.decode(payload))
        return Reception(status, None)

    def end_cycle(self) -> E2EStatus | None:
        """Close one receiver cycle (TIMEOUT or None); see ``E2EChecker.end_cycle``."""
        return self._checker.end_cycle()

    def counters(self) -> E2ECounters:
        return self._checker.counters()
