"""Overrun detection and policy, driven by a scripted clock (deterministic, no real sleeps)."""

import numpy as np

from runtime.clock import Clock
from runtime.executor import Executor, OverrunPolicy
from runtime.io_map import runtime_io
from runtime.record import CycleLog
from runtime.supervisor import Supervisor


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
    """The CanIO surface the executor uses, with every input valid and no frames."""

    def __init__(self, rio):
        p = len(rio.inputs)
        self.io = rio
        self.commands = []
        self.input_valid = np.ones(p, dtype=bool)
        self.input_integrity_error = np.zeros(p, dtype=bool)
        self.input_timeout = np.zeros(p, dtype=bool)
        self._y = rio.input_range.mean(axis=1)  # mid-range: never OUT_OF_RANGE

    def read(self, y, fb, wait_s=0.0, max_frames=None):
        y[:] = self._y

    def nodes_silent(self, cycles):
        return ()

    def feedback_valid(self, out):
        out.fill(False)
        return out

    def acknowledge(self, seq, result):
        pass

    def write(self, u, modes, faults, cycle):
        pass


def _run(db, coeffs, policy, durations, n=10):
    rio = runtime_io(db)
    log = CycleLog(n, list(rio.inputs), list(rio.outputs))
    clock = ScriptedClock(coeffs.Ts, durations)
    stats = Executor(Supervisor(rio, {"main": coeffs}), NullIO(rio), clock, log, policy).run(n)
    return stats, log


def test_skip_policy_drops_the_deadlines_already_missed(db, baseline_coeffs):
    stats, log = _run(db, baseline_coeffs, OverrunPolicy.SKIP, {3: 2.5 * baseline_coeffs.Ts})
    assert stats.overruns == 1
    assert stats.skipped_deadlines == 2  # deadlines 4 and 5 passed during cycle 3
    assert log.view("k").tolist() == [0, 1, 2, 3, 6, 7, 8, 9]
    assert log.view("overrun").tolist() == [False] * 3 + [True] + [False] * 4


def test_late_policy_runs_the_next_cycle_late_once(db, baseline_coeffs):
    Ts = baseline_coeffs.Ts
    stats, log = _run(db, baseline_coeffs, OverrunPolicy.LATE, {3: 1.5 * Ts})
    assert stats.skipped_deadlines == 0
    assert log.view("k").tolist() == list(range(10))
    assert log.view("lateness")[4] > 0.0  # cycle 4 ran late, then the grid was caught up


def test_late_policy_skips_when_the_late_cycle_overruns_too(db, baseline_coeffs):
    Ts = baseline_coeffs.Ts
    stats, log = _run(db, baseline_coeffs, OverrunPolicy.LATE, {3: 1.5 * Ts, 4: 1.5 * Ts})
    # Cycle 3 ends at 4.5 Ts (late), cycle 4 runs at once and ends at 6.0 Ts: deadline 5 is
    # dropped, deadline 6 runs on time.
    assert stats.overruns == 2
    assert stats.skipped_deadlines == 1
    assert log.view("k").tolist() == [0, 1, 2, 3, 4, 6, 7, 8, 9]


class OverloadedClock(ScriptedClock):
    """Every wake-up comes two periods after its deadline: a machine too busy for the rate."""

    def wait_until(self, t):
        self.t = max(self.t, t + 2.0 * self.Ts)
        self.cycle += 1
        return self.t - t


def test_an_overloaded_runtime_still_runs_cycles_after_each_stall(db, baseline_coeffs):
    rio = runtime_io(db)
    log = CycleLog(40, list(rio.inputs), list(rio.outputs))
    Executor(Supervisor(rio, {"main": baseline_coeffs}), NullIO(rio), OverloadedClock(baseline_coeffs.Ts, {}), log,
             OverrunPolicy.SKIP).run(40)
    assert log.rows > 0  # a stall skips to the next deadline, which then runs however late it is
