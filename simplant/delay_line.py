"""Whole-sample dead times for a discrete plant: one preallocated ring shared by all channels."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class DelayLines:
    """Channel ``j`` delayed by ``delays[j]`` samples (0: not delayed). Before ``delays[j]``
    samples have been pushed, channel ``j`` reads 0 (in deviation variables: the operating
    point). The ring is as long as the longest delay and allocated once."""

    def __init__(self, delays: Sequence[int]):
        d = np.asarray(delays, dtype=int).reshape(-1)
        if (d < 0).any():
            raise ValueError(f"delays must be whole samples >= 0, got {list(delays)}")
        self._channels = np.flatnonzero(d)  # the delayed ones
        self._channel_delays = d[self._channels]
        self._length = int(d.max(initial=0))
        self._ring = np.zeros((max(self._length, 1), d.size))
        self._pushed = 0  # samples pushed so far; sample q lives in row q % length

    def delayed(self, now: np.ndarray) -> np.ndarray:
        """Each channel's value ``delays[j]`` samples before the current one, whose values
        are ``now`` (not yet pushed)."""
        out = np.array(now, dtype=float)
        if self._channels.size:
            back = self._pushed - self._channel_delays
            out[self._channels] = np.where(
                back >= 0, self._ring[back % self._length, self._channels], 0.0
            )
        return out

    def push(self, now: np.ndarray) -> None:
        """The current sample is complete: store ``now`` and move to the next sample."""
        if self._length:
            self._ring[self._pushed % self._length] = now
        self._pushed += 1
