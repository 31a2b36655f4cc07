"""Encoding and decoding one CAN message by signal name: physical values <-> E2E-protected bytes.

:class:`MessageCodec` is the by-name face of :class:`protocol.compiled_codec.CompiledCodec`
(the bit layout compiled once from the DBC, range checks with errors that name the message
and signal): ``encode`` takes a mapping, ``decode`` gives a dict. Code that runs every cycle
uses :attr:`MessageCodec.compiled` directly, with values in :attr:`MessageCodec.signal_names`
order and no dict per frame.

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

from cantools.database.can import Database

from protocol.compiled_codec import CompiledCodec
from protocol.e2e import E2EChecker, E2ECounters, E2EStatus
from protocol.errors import ConfigurationError, EncodeError


class MessageCodec:
    """Encoder/decoder of one message of a cantools database, by signal name.

    Everything that depends only on the DBC is compiled once (:attr:`compiled`);
    ``encode`` and ``decode`` add the name lookups.
    """

    __slots__ = ("_compiled", "_signal_names", "_index")

    def __init__(self, db: Database, message_name: str) -> None:
        self._compiled = CompiledCodec(db, message_name)
        self._signal_names = self._compiled.signal_names
        self._index = frozenset(self._signal_names)

    @property
    def compiled(self) -> CompiledCodec:
        """The positional codec: values in :attr:`signal_names` order (the cycle path)."""
        return self._compiled

    @property
    def name(self) -> str:
        return self._compiled.name

    @property
    def frame_id(self) -> int:
        return self._compiled.frame_id

    @property
    def length(self) -> int:
        """Frame length in bytes (the DLC)."""
        return self._compiled.length

    @property
    def data_id(self) -> int | None:
        """E2E data ID, None for an unprotected message."""
        return self._compiled.data_id

    @property
    def protected(self) -> bool:
        return self._compiled.data_id is not None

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
        try:
            ordered = [values[name] for name in self._signal_names]
        except KeyError:
            missing = next(n for n in self._signal_names if n not in values)
            raise EncodeError(self.name, missing, "value missing") from None
        if len(values) != len(ordered):
            extra = sorted(set(values) - self._index)
            raise EncodeError(self.name, extra[0] if len(extra) == 1 else None, f"unexpected signals {extra}")
        return self._compiled.encode(ordered, counter)

    def decode(self, payload: bytes) -> dict[str, float]:
        """Physical values of the application signals (E2E signals stripped).

        No integrity check (see the module docstring). Signals with integer
        scaling (modes, fault bits, counters) come back as ``int``.
        """
        return dict(zip(self._signal_names, self._compiled.decode(payload)))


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
