"""Loop modes and fault bits, as carried by the RuntimeStatus frame."""

from __future__ import annotations

import enum


class LoopMode(enum.IntEnum):
    """Per-loop mode (the DBC's LoopNMode value table)."""

    OFF = 0
    MANUAL = 1
    AUTO = 2
    FALLBACK = 3


class Fault(enum.IntFlag):
    """Per-loop fault bits (the DBC's LoopNFaults)."""

    NONE = 0
    SENSOR_TIMEOUT = 1
    INTEGRITY = 2
    OUT_OF_RANGE = 4
    ACTUATOR_MISMATCH = 8
    NUMERICAL = 16
    SAFE_MOVE = 32  # the controller applied its preplanned safe move (solver did not converge)
    STALE = 64  # a measurement stopped changing while the outputs it drives kept moving

    @classmethod
    def names(cls, bits: int) -> list[str]:
        """The names of the bits set in ``bits`` (for events and reports)."""
        # Plain ints: an IntFlag's iteration and & cost about 2 us a bit, on a switching cycle.
        return [name for value, name in _FAULT_BITS if bits & value]


_FAULT_BITS = tuple((int(f), f.name) for f in Fault if f)  # (value, name) of each bit, lowest first
MODES = tuple(LoopMode)  # by value: MODES[v] is LoopMode(v) without the enum's lookup
