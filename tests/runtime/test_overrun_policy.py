"""Overrun detection and policy, driven by a scripted clock (deterministic, no real sleeps)."""

import gc

import numpy as np

from runtime import executor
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


def test_a_row_the_ring_reuses_carries_only_its_own_cycles_overrun(db, baseline_coeffs):
    rio = runtime_io(db)
    log = CycleLog(4, list(rio.inputs), list(rio.outputs))  # a ring of 4 rows: cycle 5 reuses cycle 1's
    clock = ScriptedClock(baseline_coeffs.Ts, {1: 1.5 * baseline_coeffs.Ts})
    Executor(Supervisor(rio, {"main": baseline_coeffs}), NullIO(rio), clock, log, OverrunPolicy.SKIP).run(9)
    assert log.view("k").tolist() == [5, 6, 7, 8]
    assert not log.view("overrun").any()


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
    assert log.view("k").tolist() == list(range(0, 40, 4))  # every run is a stall, and a cycle after it


def _events(db, coeffs, policy, durations, n=10, io_type=None):
    rio = runtime_io(db)
    core = Supervisor(rio, {"main": coeffs})
    log = CycleLog(n, list(rio.inputs), list(rio.outputs))
    stats = Executor(core, (io_type or NullIO)(rio), ScriptedClock(coeffs.Ts, durations), log, policy).run(n)
    return stats, log, [e.kind for e in core.events]


def test_a_cycle_that_ends_within_a_period_of_the_next_deadline_skips_it_and_is_no_stall(db, baseline_coeffs):
    # Cycle 3 ends at 4.5 Ts: deadline 4 is skipped, the plant holding the last output for it; nothing
    # was away long enough for the actuators to move, so the supervisor does not start over.
    stats, log, events = _events(db, baseline_coeffs, OverrunPolicy.SKIP, {3: 1.5 * baseline_coeffs.Ts})
    assert stats.overruns == 1 and stats.skipped_deadlines == 1
    assert log.view("k").tolist() == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    assert "stall" not in events and "resume" not in events


def test_a_cycle_that_ends_more_than_a_period_after_the_next_deadline_is_a_stall(db, baseline_coeffs):
    stats, log, events = _events(db, baseline_coeffs, OverrunPolicy.SKIP, {3: 2.5 * baseline_coeffs.Ts})
    assert stats.skipped_deadlines == 2 and events.count("stall") == 1


class SilentNodeIO(NullIO):
    """A bus on which one node's heartbeat is never heard."""

    def nodes_silent(self, cycles):
        return ["Plant"]


def test_a_node_is_reported_lost_only_once_it_has_been_silent_for_the_heartbeat_cycles(db, baseline_coeffs):
    rio = runtime_io(db)
    core = Supervisor(rio, {"main": baseline_coeffs})
    log = CycleLog(12, list(rio.inputs), list(rio.outputs))
    Executor(core, SilentNodeIO(rio), ScriptedClock(baseline_coeffs.Ts, {}), log, heartbeat_cycles=5).run(12)
    assert [e.cycle for e in core.events if e.kind == "node_lost"] == [5]  # not at the start: nobody was silent yet


class GcWatchingIO(NullIO):
    """Records, at every read, whether the cyclic GC is enabled and how many objects are frozen."""

    def __init__(self, rio):
        super().__init__(rio)
        self.seen = []

    def read(self, y, fb, wait_s=0.0, max_frames=None):
        self.seen.append((gc.isenabled(), gc.get_freeze_count()))
        super().read(y, fb, wait_s, max_frames)


def test_in_wall_time_the_gc_is_frozen_and_disabled_in_the_loop_and_restored_after(db, baseline_coeffs):
    rio = runtime_io(db)
    io = GcWatchingIO(rio)
    log = CycleLog(5, list(rio.inputs), list(rio.outputs))
    assert gc.isenabled() and gc.get_freeze_count() == 0
    Executor(Supervisor(rio, {"main": baseline_coeffs}), io, ScriptedClock(baseline_coeffs.Ts, {}), log).run(5)
    assert all(not enabled and frozen > 0 for enabled, frozen in io.seen) and len(io.seen) == 5
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_young_garbage_is_collected_only_after_a_cycle_with_half_a_period_to_spare(db, baseline_coeffs, monkeypatch):
    after = []
    monkeypatch.setattr(executor, "collect_young", lambda: after.append(int(log.k[log.rows - 1])) or -1)
    Ts = baseline_coeffs.Ts
    rio = runtime_io(db)
    clock = ScriptedClock(Ts, {2: 0.6 * Ts, 4: 1.5 * Ts})  # cycle 2 leaves 0.4 Ts, cycle 4 overruns
    log = CycleLog(8, list(rio.inputs), list(rio.outputs))
    Executor(Supervisor(rio, {"main": baseline_coeffs}), NullIO(rio), clock, log).run(8)
    assert after == [0, 1, 3, 6, 7]  # not 2 (0.4 Ts to spare), 4 (overran) or 5 (skipped)


class DrainingClock(ScriptedClock):
    """A scripted clock that lets a cycle stream write what it may each time the executor asks
    the time, as a stream's thread could at any moment."""

    def __init__(self, Ts, durations):
        super().__init__(Ts, durations)
        self.stream = None

    def now(self):
        if self.stream is not None:
            self.stream._drain()
        return super().now()


def test_a_streamed_row_carries_its_cycles_overrun(db, baseline_coeffs, tmp_path):
    import csv

    from runtime.cycle_stream import CycleStream

    rio = runtime_io(db)
    log = CycleLog(10, list(rio.inputs), list(rio.outputs))
    clock = DrainingClock(baseline_coeffs.Ts, {3: 1.5 * baseline_coeffs.Ts})
    with CycleStream(log, tmp_path / "cycles.csv", flush_s=3600.0) as stream:  # drained by the clock only
        clock.stream = stream
        Executor(Supervisor(rio, {"main": baseline_coeffs}), NullIO(rio), clock, log, OverrunPolicy.SKIP).run(10)
        clock.stream = None
    with open(tmp_path / "cycles.csv", encoding="utf-8") as fh:
        streamed = [(int(row["k"]), int(row["overrun"])) for row in csv.DictReader(fh)]
    assert streamed == list(zip(log.view("k").tolist(), log.view("overrun").astype(int).tolist()))
    assert (3, 1) in streamed
