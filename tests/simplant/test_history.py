"""The plant's truth record: every exchange in order while it fits, the newest ``max_rows`` after,
with the dropped rows counted; memory grows with the rows, never per Python object."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from simplant.history import History


def _filled(n: int, max_rows: int) -> History:
    h = History(max_rows)
    for k in range(n):
        h.append(float(k), np.array([k, -k], float), np.array([2.0 * k]))
    return h


def test_rows_come_back_in_order_while_they_fit():
    h = _filled(3000, 10_000)
    assert len(h) == 3000 and h.dropped == 0
    assert np.array_equal(h.t, np.arange(3000.0)) and np.array_equal(h.y[:, 1], -np.arange(3000.0))
    assert np.array_equal(h.u[:, 0], 2.0 * np.arange(3000.0))


@given(n=st.integers(0, 300), max_rows=st.integers(1, 120))
def test_beyond_capacity_the_newest_rows_are_kept_oldest_first(n, max_rows):
    h = _filled(n, max_rows)
    kept = np.arange(max(0, n - max_rows), n, dtype=float)
    assert np.array_equal(h.t, kept) and (n == 0 or np.array_equal(h.y[:, 0], kept))
    assert h.dropped == max(0, n - max_rows) and len(h) == kept.size


def test_a_full_ring_allocates_nothing_more():
    h = _filled(500, 256)
    blocks = (h._t, h._y, h._u)
    h.append(1e6, np.zeros(2), np.zeros(1))
    assert all(a is b for a, b in zip(blocks, (h._t, h._y, h._u)))


def test_an_empty_history_has_no_rows():
    h = History()
    assert h.t.size == 0 and len(h) == 0


def test_a_capacity_below_one_is_refused():
    with pytest.raises(ValueError, match="max_rows"):
        History(0)
