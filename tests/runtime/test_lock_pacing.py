"""runtime.lock_pacing: a background thread's pause ends at the cycle thread's next row, or soon."""

import threading
import time

from runtime.lock_pacing import pause_until_next


def test_a_pause_ends_once_the_cycle_thread_has_written_its_next_row():
    rows = [7]
    timer = threading.Timer(0.05, lambda: rows.__setitem__(0, 8))
    timer.start()
    t0 = time.monotonic()
    pause_until_next(lambda: rows[0], 7, max_s=30.0)
    timer.join()
    assert rows[0] == 8 and time.monotonic() - t0 < 25.0  # ended by the row, not by the 30 s bound


def test_a_pause_ends_after_its_bound_when_no_row_comes():
    t0 = time.monotonic()
    pause_until_next(lambda: 7, 7, max_s=0.01)
    assert time.monotonic() - t0 >= 0.01


def test_no_pause_when_a_row_came_already():
    t0 = time.monotonic()
    pause_until_next(lambda: 8, 7, max_s=30.0)
    assert time.monotonic() - t0 < 25.0
