"""Pauses for the cycle's background threads, so that none holds the interpreter lock long.

A thread formatting rows (the cycle stream, telemetry) holds the interpreter lock for as long as
its Python runs; the cycle thread, woken for a deadline meanwhile, waits for it. ``time.sleep(0)``
between chunks does not hand the lock over: the waiting thread takes it only after the 5 ms
switch interval, and a 64-row chunk held it for about a millisecond (BENCHMARKS.md, timing
drill). So such a thread does a few rows at a time and then really sleeps, until the cycle
thread has completed its next row (it is then asleep itself, for the rest of its period) or a
short while passes (:func:`pause_until_next`).
"""

from __future__ import annotations

import time
from collections.abc import Callable

PAUSE_MAX_S = 0.002  # longest pause: a thread keeps going however slowly the cycles come
POLL_S = 0.0002  # how often a pause looks for the next row


def pause_until_next(rows: Callable[[], int], seen: int, max_s: float = PAUSE_MAX_S) -> None:
    """Sleep, the interpreter lock free, until ``rows()`` (the cycle thread's count of rows
    written) is no longer ``seen``, or ``max_s`` passes."""
    until = time.monotonic() + max_s
    while rows() == seen and time.monotonic() < until:
        time.sleep(POLL_S)
