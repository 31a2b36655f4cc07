"""The timing drill's plant on its own clock: when each exchange ran, and the first one on time.

A free-running plant exchanges (reads the actuators, integrates, sends its sensors) at
``k * Ts - offset`` of loop time, half a period before each runtime deadline. Its frames are
fresh for cycle ``k`` only if the exchange *ended* before that deadline, so the drill records,
per exchange, how late it started after its scheduled time and how long it took
(:class:`ExchangeTimes`, preallocated: nothing allocated per exchange), and reports the
exchanges whose frames went out after the deadline they were for (:meth:`ExchangeTimes.summary`):
a runtime input timeout on those cycles is the plant's lateness, not the runtime's.

:func:`serve` runs a node so that its first exchange is at ``-offset`` too, like every later
one: a node that answered at once when told the epoch (up to ``EPOCH_LEAD_S`` early) would
give cycle 0 frames older than the runtime's age limit, and the runtime would start in
FALLBACK on inputs that never timed out. Given a twin (the same plant on a bus that drops
everything, :func:`twin_of`), it first runs the twin's exchanges for the last
:data:`WARM_LEAD_S` before the first real one: cold, a plant's first exchanges took 2-3 times
their usual 0.45 ms at 1 kHz, fell behind and sent cycle 0-5 their frames after the
deadlines, and the runtime started in FALLBACK again.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from runtime.clock import WallClock
from simplant.node import PlantNode, Scenario

WORST_KEPT = 32  # exchanges listed in the summary: the latest-ending
PERCENTILE_KEYS = ("p50", "p99", "p99_9", "max", "mean", "min")
SHORT_KEYS = ("p50", "p99", "max")
WARM_LEAD_S = 0.02  # wall s of the twin's exchanges before the first real exchange
WARM_STOP_S = 0.002  # ... ending this long before it, so that one starts on time


class ExchangeTimes:
    """Start lateness and duration of each exchange, wall ns, at most ``capacity`` kept."""

    def __init__(self, capacity: int):
        self.t = np.zeros(capacity)  # loop time of the exchange, s
        self.late_ns = np.zeros(capacity, dtype=np.int64)  # start after its scheduled time
        self.busy_ns = np.zeros(capacity, dtype=np.int64)  # from start to its last frame sent
        self.n = 0

    def record(self, t: float, late_ns: int, busy_ns: int) -> None:
        if self.n < len(self.t):
            self.t[self.n], self.late_ns[self.n], self.busy_ns[self.n] = t, late_ns, busy_ns
            self.n += 1

    def summary(self, period_s: float, offset_s: float, wall_offset_s: float) -> dict:
        """Figures for the report, us: ``lateness_us`` and ``duration_us`` (p50, p99, max),
        ``after_deadline`` (exchanges whose frames went out after the runtime deadline they
        were for, ``wall_offset_s`` after their scheduled start) and ``worst``: up to
        :data:`WORST_KEPT` of them, the latest-ending, as ``[cycle, lateness_us, duration_us]`` in
        cycle order."""
        n = self.n
        late, busy = self.late_ns[:n] / 1e3, self.busy_ns[:n] / 1e3
        end = late + busy
        after = np.flatnonzero(end > wall_offset_s * 1e6)
        worst = after[np.argsort(-end[after], kind="stable")][:WORST_KEPT]
        cycles = np.rint((self.t[:n] + offset_s) / period_s).astype(np.int64)
        return {
            "exchanges": int(n),
            "lateness_us": distribution_us(late / 1e6, SHORT_KEYS),
            "duration_us": distribution_us(busy / 1e6, SHORT_KEYS),
            "after_deadline": int(after.size),
            "worst": [[int(cycles[i]), round(float(late[i]), 1), round(float(busy[i]), 1)] for i in sorted(worst)],
        }


def distribution_us(values_s: np.ndarray, keys=PERCENTILE_KEYS) -> dict:
    """Percentiles of a column of seconds, in us (numpy's linear interpolation); None each when
    the column is empty."""
    v = np.asarray(values_s, dtype=float) * 1e6
    if v.size == 0:
        return {k: None for k in keys}
    table = {"p50": lambda: np.percentile(v, 50), "p99": lambda: np.percentile(v, 99),
             "p99_9": lambda: np.percentile(v, 99.9), "max": v.max, "mean": v.mean, "min": v.min}
    return {k: round(float(table[k]()), 3) for k in keys}


class TimedPlantNode(PlantNode):
    """The boiler plant node, each exchange's wall timing recorded against ``clock``
    (:meth:`start_timing`; before it, exchanges are not timed)."""

    _clock: WallClock | None = None  # set by start_timing: exchanges before it are not timed

    def start_timing(self, clock: WallClock, capacity: int) -> ExchangeTimes:
        self._clock = clock
        self.times = ExchangeTimes(capacity)
        return self.times

    def advance_to(self, t: float, send: bool = True) -> None:
        clock = self._clock
        if clock is None:
            super().advance_to(t, send)
            return
        start = time.monotonic_ns()
        late_ns = -int(clock.wall_remaining(t) * 1e9)
        super().advance_to(t, send)
        self.times.record(t, late_ns, time.monotonic_ns() - start)


class _Discard(can.BusABC):
    """A bus that hears nothing and drops what it is given: a twin's."""

    def __init__(self) -> None:
        super().__init__(channel="discard")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def twin_of(db, scenario: Scenario, step_s: float) -> TimedPlantNode:
    """The boiler plant node on a bus that drops everything, for warming up (:func:`serve`)."""
    return TimedPlantNode(_Discard(), db, scenario=scenario, step_s=step_s)


def serve(node: TimedPlantNode, clock: WallClock, period_s: float, offset_s: float, horizon_s: float,
          stop: threading.Event, twin: PlantNode | None = None) -> ExchangeTimes:
    """Run ``node`` free on ``clock`` from its first exchange, at ``-offset_s`` of loop time, to
    ``horizon_s`` (or ``stop``), after ``twin``'s warm-up if given; returns the exchanges' timing."""
    times = node.start_timing(clock, int(horizon_s / period_s) + 2)
    node.start_at(-offset_s)  # plant time is loop time, from the first exchange on
    if twin is not None:
        if stop.wait(max(clock.wall_remaining(-offset_s) - WARM_LEAD_S, 0.0)):
            return times
        t = twin.t
        while clock.wall_remaining(-offset_s) > WARM_STOP_S:
            t += period_s
            twin.advance_to(t)
        twin.bus.shutdown()
    if stop.wait(max(clock.wall_remaining(-offset_s), 0.0)):
        return times
    node.advance_to(-offset_s)
    node.run_wall(clock, period_s, offset_s, horizon_s, stop)
    return times
