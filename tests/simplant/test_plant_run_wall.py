"""The plant node's wall-clock loop (PlantBusNode.run_wall) on a clock that never sleeps: its
exchange times, the offset before the runtime's deadlines, the catch-up after a pause, stop."""

import threading

import pytest

from simplant.node import PlantNode

PERIOD, OFFSET = 6.0, 3.0  # a 6 s runtime, the plant half a period before each deadline


class JumpingClock:
    """Loop time that is already there when asked how long to wait; ``pause_s`` is added once,
    at the wait for loop time ``pause_at`` (the process was stopped)."""

    def __init__(self, pause_at: float | None = None, pause_s: float = 0.0):
        self.t = 0.0
        self.pause_at, self.pause_s = pause_at, pause_s

    def now(self) -> float:
        return self.t

    def wall_remaining(self, t: float) -> float:
        self.t = max(self.t, t)
        if t == self.pause_at:
            self.t += self.pause_s
        return 0.0


@pytest.fixture
def exchanges(db, bus_pair):
    """A boiler node whose exchanges are recorded instead of run: (node, times)."""
    node = PlantNode(bus_pair[0], db)
    times: list[float] = []
    node.advance_to = times.append  # the loop's timing only, no model or bus
    return node, times


def test_exchanges_fall_half_a_period_before_each_deadline_up_to_the_end(exchanges):
    node, times = exchanges
    node.run_wall(JumpingClock(), PERIOD, OFFSET, 40.0, threading.Event())
    assert times == [3.0, 9.0, 15.0, 21.0, 27.0, 33.0, 39.0]


def test_a_node_joining_late_starts_at_the_next_exchange_after_its_time(exchanges):
    node, times = exchanges
    node.start_at(100.3)
    node.run_wall(JumpingClock(), PERIOD, OFFSET, 120.0, threading.Event())
    assert times == [105.0, 111.0, 117.0]


def test_without_catch_up_every_missed_exchange_is_served(exchanges):
    node, times = exchanges
    node.run_wall(JumpingClock(pause_at=15.0, pause_s=14.0), PERIOD, OFFSET, 40.0, threading.Event())
    assert times == [3.0, 9.0, 15.0, 21.0, 27.0, 33.0, 39.0]


def test_with_catch_up_a_pause_is_integrated_in_one_step_and_answered_once(exchanges):
    node, times = exchanges
    # Away from 15 s to 29 s: two whole periods behind, so one exchange at 27 s stands for
    # 15, 21 and 27, and the loop goes on at 33 s.
    node.run_wall(JumpingClock(pause_at=15.0, pause_s=14.0), PERIOD, OFFSET, 40.0, threading.Event(),
                  catch_up=True)
    assert times == [3.0, 9.0, 27.0, 33.0, 39.0]


def test_a_set_stop_ends_the_loop_before_any_exchange(exchanges):
    node, times = exchanges
    stop = threading.Event()
    stop.set()
    node.run_wall(JumpingClock(), PERIOD, OFFSET, 40.0, stop)
    assert times == []
