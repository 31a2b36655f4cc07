"""Clocks for the cycle manager: virtual time (lock-step) and wall time (absolute deadlines).

Both speak loop time in seconds (plant time). :class:`VirtualClock` jumps to each deadline
after letting the simulated world catch up; it is deterministic and as fast as the CPU.
:class:`WallClock` maps loop time onto ``time.monotonic_ns()`` with an optional time scale
(a 6 s controller at scale 300 cycles at 50 Hz) and sleeps to each absolute deadline,
optionally finishing with a short busy-wait (the final spin) to cut wake-up latency.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from typing import Callable


class Clock(ABC):
    """Loop-time source for the executor."""

    virtual: bool

    @abstractmethod
    def start(self) -> None:
        """Make loop time 0 now."""

    @abstractmethod
    def now(self) -> float:
        """Current loop time, s."""

    @abstractmethod
    def wait_until(self, t: float) -> float:
        """Block until loop time ``t``; return the lateness of the wake-up in wall seconds."""

    @abstractmethod
    def wall_seconds(self, loop_seconds: float) -> float:
        """Wall seconds that ``loop_seconds`` of loop time take."""


class VirtualClock(Clock):
    """Lock-step time: ``advance(t)`` runs the rest of the world (the plant) up to ``t``."""

    virtual = True

    def __init__(self, advance: Callable[[float], None]):
        self._advance = advance
        self._t = 0.0

    def start(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def wait_until(self, t: float) -> float:
        self._advance(t)
        self._t = t
        return 0.0

    def wall_seconds(self, loop_seconds: float) -> float:
        return 0.0


class WallClock(Clock):
    """Absolute deadlines on the monotonic clock; never a sleep relative to the last wake.

    ``time_scale`` is loop seconds per wall second. ``spin_s`` is the final busy-wait: sleep
    until ``deadline - spin_s``, then poll the clock (trades CPU for lateness).
    """

    virtual = False

    def __init__(self, time_scale: float = 1.0, spin_s: float = 0.0, epoch_ns: int | None = None):
        """``epoch_ns``: a fixed ``time.monotonic_ns()`` for loop time 0, so clocks of several
        nodes (threads, processes on one host) share one time base; default: at ``start()``."""
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        if spin_s < 0:
            raise ValueError(f"spin_s must be >= 0 s, got {spin_s}")
        self._scale = time_scale
        self._spin_ns = int(spin_s * 1e9)
        self._epoch_ns = epoch_ns
        self._t0_ns = time.monotonic_ns() if epoch_ns is None else epoch_ns

    def start(self) -> None:
        self._t0_ns = time.monotonic_ns() if self._epoch_ns is None else self._epoch_ns

    def now(self) -> float:
        return (time.monotonic_ns() - self._t0_ns) * 1e-9 * self._scale

    def wait_until(self, t: float) -> float:
        deadline = self._t0_ns + int(t / self._scale * 1e9)
        remaining = deadline - time.monotonic_ns()
        if remaining > self._spin_ns:
            # The duration is recomputed from the absolute deadline every cycle, so sleep
            # overshoot never accumulates.
            time.sleep((remaining - self._spin_ns) * 1e-9)
        while time.monotonic_ns() < deadline:
            pass
        return (time.monotonic_ns() - deadline) * 1e-9

    def wall_seconds(self, loop_seconds: float) -> float:
        return loop_seconds / self._scale

    def wall_remaining(self, t: float) -> float:
        """Wall seconds from now until loop time ``t`` (negative when past)."""
        return (self._t0_ns + int(t / self._scale * 1e9) - time.monotonic_ns()) * 1e-9
