"""A plant's truth at every exchange, in bounded memory.

Rows of plant time, model outputs and applied inputs go into numpy blocks that double as they
fill (no Python object per sample, so a day-long run costs 8 bytes per value), up to
``max_rows``; beyond that the oldest rows are overwritten (a ring) and counted in ``dropped``,
so a plant node that runs for weeks keeps the newest stretch and a flat footprint.
"""

from __future__ import annotations

import numpy as np

MAX_ROWS = 1_000_000  # 69 days of a 6 s controller; about 64 MB for eight values a row
_FIRST_BLOCK = 1024


class History:
    """``t`` (plant s), ``y`` (model outputs) and ``u`` (applied inputs) per exchange."""

    def __init__(self, max_rows: int = MAX_ROWS):
        if max_rows < 1:
            raise ValueError(f"max_rows must be >= 1, got {max_rows}")
        self.max_rows = max_rows
        self.rows = 0  # rows appended in all, dropped ones included
        self._t = self._y = self._u = None

    @property
    def dropped(self) -> int:
        return max(0, self.rows - self.max_rows)

    def __len__(self) -> int:
        return min(self.rows, self.max_rows)

    def append(self, t: float, y: np.ndarray, u: np.ndarray) -> None:
        if self._t is None:
            size = min(_FIRST_BLOCK, self.max_rows)
            self._t, self._y, self._u = np.empty(size), np.empty((size, y.size)), np.empty((size, u.size))
        elif self.rows < self.max_rows and self.rows == self._t.size:
            self._grow(min(2 * self._t.size, self.max_rows))
        r = self.rows % self.max_rows
        self._t[r] = t
        self._y[r] = y
        self._u[r] = u
        self.rows += 1

    def _grow(self, size: int) -> None:
        n = self._t.size
        for name in ("_t", "_y", "_u"):
            old = getattr(self, name)
            new = np.empty((size,) + old.shape[1:])
            new[:n] = old
            setattr(self, name, new)

    @property
    def t(self) -> np.ndarray:
        return self._ordered(self._t, 0)

    @property
    def y(self) -> np.ndarray:
        return self._ordered(self._y, 2)

    @property
    def u(self) -> np.ndarray:
        return self._ordered(self._u, 2)

    def _ordered(self, block: np.ndarray | None, ndim: int) -> np.ndarray:
        """The rows kept, oldest first (a copy)."""
        if block is None:
            return np.empty((0, 0)) if ndim == 2 else np.empty(0)
        if self.rows <= self.max_rows:
            return block[: self.rows].copy()
        start = self.rows % self.max_rows
        return np.concatenate((block[start:], block[:start]))
