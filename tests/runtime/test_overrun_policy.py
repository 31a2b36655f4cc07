"""Overrun detection and policy, driven by a scripted clock (deterministic, no real sleeps)."""

import numpy as np

from runtime.clock import Clock
from runtime.core import LoopCore
from runtime.executor import Executor, OverrunPolicy
from runtime.record import CycleLog


class ScriptedClock(Clock):
    """Wall-like clock whose cycle durations are scripted (loop seconds per cycle)."""

    virtual = False

    def __init__(self, Ts, durations):
        self.Ts, self.durations, self.t, self.cycle = Ts, durations, 0.0, 0

    def start(self):
        self.t = 0.0

    def now(self):
        return self.t

    def wait_until(self, t):
        lateness = max(0.0, self.t - t)
        self.t = max(self.t, t)
        self.t += self.durations.get(self.cycle, 0.01 * self.Ts)  # the cycle's work
        self.cycle += 1
        return lateness

    def wall_seconds(self, loop_seconds):
        return loop_seconds


class NullIO:
    def __init__(self, p):
        self.input_valid = np.ones(p, dtype=bool)
        self.input_integrity_error = np.zeros(p, dtype=bool)
        self.input_timeout = np.zeros(p, dtype=bool)

    def read(self, y):
        pass

    def write(self, u, modes, faults, cycle):
        pass


def _run(coeffs, policy, durations, n=10):
    log = CycleLog(n, ["a", "b", "c"], ["x", "y", "z"])
    clock = ScriptedClock(coeffs.Ts, durations)
    stats = Executor(LoopCore(coeffs), NullIO(3), clock, log, policy).run(n)
    return stats, log


def test_skip_policy_drops_the_deadlines_already_missed(baseline_coeffs):
    stats, log = _run(baseline_coeffs, OverrunPolicy.SKIP, {3: 2.5 * baseline_coeffs.Ts})
    assert stats.overruns == 1
    assert stats.skipped_deadlines == 2  # deadlines 4 and 5 passed during cycle 3
    assert log.view("k").tolist() == [0, 1, 2, 3, 6, 7, 8, 9]
    assert log.view("overrun").tolist() == [False] * 3 + [True] + [False] * 4


def test_late_policy_runs_the_next_cycle_late_once(baseline_coeffs):
    Ts = baseline_coeffs.Ts
    stats, log = _run(baseline_coeffs, OverrunPolicy.LATE, {3: 1.5 * Ts})
    assert stats.skipped_deadlines == 0
    assert log.view("k").tolist() == list(range(10))
    assert log.view("lateness")[4] > 0.0  # cycle 4 ran late, then the grid was caught up


def test_late_policy_skips_when_the_late_cycle_overruns_too(baseline_coeffs):
    Ts = baseline_coeffs.Ts
    stats, log = _run(baseline_coeffs, OverrunPolicy.LATE, {3: 1.5 * Ts, 4: 1.5 * Ts})
    # Cycle 3 ends at 4.5 Ts (late), cycle 4 runs at once and ends at 6.0 Ts: deadline 5 is
    # dropped, deadline 6 runs on time.
    assert stats.overruns == 2
    assert stats.skipped_deadlines == 1
    assert log.view("k").tolist() == [0, 1, 2, 3, 4, 6, 7, 8, 9]
