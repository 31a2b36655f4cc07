"""The fixed-rate cycle manager: wait for the deadline, read, update, write, record.

Deadlines are absolute, ``t_k = k * Ts`` in loop time. A cycle that finishes after the next
deadline is an overrun; the policy decides what follows:

- ``skip``: drop the deadlines already missed and resume on the next future one (the loop
  keeps its phase; the plant sees a held output for the missed periods);
- ``late``: run the next cycle immediately, once; if that one is also late, skip.

Virtual and wall time run this same code; only the :class:`~runtime.clock.Clock` differs.
"""

from __future__ import annotations

import contextlib
import enum
import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from runtime.can_io import CanIO
from runtime.clock import Clock
from runtime.realtime import collect_young, gc_paused, timer_slack
from runtime.record import CycleLog
from runtime.supervisor import Supervisor

# Frames one read may drain after a stall: more than any receive queue holds (the in-process
# bus keeps 4096 a receiver, Zenoh plant I/O 1024), so the backlog is gone in one read.
BACKLOG_FRAMES = 8192


class CycleProbe(Protocol):
    """Told where each cycle's work begins and ends, on the cycle thread (a drill measures
    the thread's own CPU time and page faults there: :class:`fieldloop.cycle_probe.ThreadProbe`)."""

    def begin(self) -> None: ...

    def end(self) -> None: ...


class OverrunPolicy(enum.Enum):
    SKIP = "skip"
    LATE = "late"


@dataclass(frozen=True)
class RunStats:
    """Figures of one run. Lateness in wall seconds (all zero in virtual time)."""

    cycles: int
    overruns: int
    skipped_deadlines: int
    loop_time_s: float
    wall_time_s: float
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float


class Executor:
    """Runs one :class:`Supervisor` against one :class:`CanIO` on one clock."""

    def __init__(
        self,
        core: Supervisor,
        io: CanIO,
        clock: Clock,
        log: CycleLog,
        overrun_policy: OverrunPolicy = OverrunPolicy.SKIP,
        disable_gc: bool = True,
        telemetry=None,
        sync: bool = False,
        input_wait_s: float = 0.0,
        heartbeat_cycles: int = 5,
        stop=None,
        probe: CycleProbe | None = None,
    ):
        """``telemetry``: a :class:`runtime.telemetry.TelemetryRing` to copy each cycle into.
        ``sync``: SYNC mode, send a SYNC frame at the start of every cycle. ``input_wait_s``:
        wait up to this long (wall) for every input message to arrive fresh before computing
        (SYNC mode, or transports that deliver asynchronously); 0: take what is there.
        ``heartbeat_cycles``: a node whose heartbeat is missing
        this long is reported lost (an event; its loops fall back through their sensor
        timeouts, which do not wait for Zenoh's seconds-long transport lease).
        ``disable_gc``: in wall time, the cyclic garbage collector is collected and frozen before
        the loop and disabled in it (:func:`runtime.realtime.gc_paused`); a generation it would
        have collected by then is collected after a cycle that left half a period to spare
        (:func:`runtime.realtime.collect_young`), never at an allocation inside a cycle.
        ``probe``: told where every cycle's work begins and ends (:class:`CycleProbe`)."""
        self.core, self.io, self.clock, self.log = core, io, clock, log
        self.telemetry = telemetry
        self.sync, self.input_wait_s = sync, input_wait_s
        self.heartbeat_cycles = heartbeat_cycles
        self.lost_nodes: frozenset[str] = frozenset()
        self._stop = stop  # a threading.Event: set, the run ends at the next cycle boundary
        self.probe = probe
        self.policy = overrun_policy
        self.disable_gc = disable_gc
        self.Ts = core.Ts
        p, m = len(io.io.inputs), len(io.io.outputs)
        self._y = np.zeros(p)  # invalid until a first good frame arrives
        self._fb = np.zeros(m)
        self._fb_valid = np.zeros(m, dtype=bool)
        self.k = 0  # the next cycle to run (run() may be called again to go on)

    def run(self, n_cycles: int) -> RunStats:
        """Run ``n_cycles`` deadlines (fewer cycles execute if some are skipped)."""
        overruns = skipped = 0
        late_once = False
        settings = contextlib.ExitStack()
        wall = not self.clock.virtual  # a virtual clock's cycles take no time: they never overrun
        gc_paused_here = self.disable_gc and wall
        if gc_paused_here:
            # A collection at an allocation is a latency spike wherever it falls: collect and
            # freeze the start-up's objects before, then collect only in a cycle's spare time.
            # The loop allocates almost nothing (BENCHMARKS.md, timing drill), so that is rare.
            settings.enter_context(gc_paused(freeze=True))
        if wall:
            # 1 ns timer slack for this thread: halves the median wake-up lateness of a normal
            # (SCHED_OTHER) thread here, at no cost (BENCHMARKS.md, timer floor).
            settings.enter_context(timer_slack(1))
        wall0 = time.perf_counter()
        if self.k == 0:
            self.clock.start()
        k = k0 = self.k
        n_cycles += k
        stall_s = self.clock.wall_seconds(self.Ts)  # woken more than a period late: a stall
        # A stall needs a cycle before it: the first deadline of a run, and the one a stall
        # resumes at, run however late they are (an overloaded machine still runs cycles).
        may_stall = False
        try:
            while k < n_cycles and not (self._stop is not None and self._stop.is_set()):
                deadline = k * self.Ts
                lateness = self.clock.wait_until(deadline)
                if lateness > stall_s and may_stall:
                    # Woken a whole period late: the process was away (paused, swapped,
                    # starved). Drain what piled up meanwhile and resume at the next deadline
                    # from the actuators' feedback (_resume_after_stall).
                    resume = min(max(k + 1, math.ceil(self.clock.now() / self.Ts)), n_cycles)
                    skipped += resume - k
                    self.core.log_event("stall", f"missed {resume - k} deadlines ({lateness:.6f} s late); "
                                        f"resuming at cycle {resume}")
                    self._resume_after_stall(k)
                    k = self.k = resume
                    late_once = False
                    may_stall = False
                    continue
                may_stall = True
                if self.probe is None:
                    r = self._cycle(k, deadline, lateness)
                else:
                    self.probe.begin()
                    r = self._cycle(k, deadline, lateness)
                    self.probe.end()
                next_k = k + 1
                behind = self.clock.now() - next_k * self.Ts  # loop s past the next deadline
                overran = wall and behind > 0.0
                self.log.overrun[r] = overran
                self.log.rows += 1  # the row is complete: a CycleStream may take it now
                if overran:
                    overruns += 1
                    if self.policy is OverrunPolicy.LATE and not late_once:
                        late_once = True
                    else:
                        # The first deadline not yet passed (on time if exactly now).
                        resume = min(math.ceil(self.clock.now() / self.Ts), n_cycles)
                        skipped += resume - next_k
                        if behind > self.Ts:
                            # More than a period past the next deadline: the process was away
                            # (paused, swapped), as for a wake-up a period late. Only then may the
                            # plant's watchdog have moved the actuators; a cycle that merely ran
                            # long skips one deadline, the plant holding the last output for it.
                            self.core.log_event("stall", f"missed {resume - next_k} deadlines "
                                                f"({self.clock.wall_seconds(behind):.6f} s behind); "
                                                f"resuming at cycle {resume}")
                            self._resume_after_stall(k)
                        next_k = resume
                        late_once = False
                else:
                    late_once = False
                    if gc_paused_here and behind < -0.5 * self.Ts:  # half a period to spare
                        collect_young()
                k = next_k
                self.k = k
        finally:
            settings.close()
        wall = time.perf_counter() - wall0
        late = self.log.view("lateness")
        return RunStats(
            cycles=self.log.rows,
            overruns=overruns,
            skipped_deadlines=skipped,
            loop_time_s=(n_cycles - k0) * self.Ts,
            wall_time_s=wall,
            lateness_p50_s=float(np.percentile(late, 50)) if late.size else 0.0,
            lateness_p99_s=float(np.percentile(late, 99)) if late.size else 0.0,
            lateness_max_s=float(late.max()) if late.size else 0.0,
        )

    def _resume_after_stall(self, k: int) -> None:
        """After a stall: read what piled up on the bus (its commands applied and answered), so
        that the E2E checks follow the burst and the plant's next frames are this cycle's fresh
        ones, not the backlog's oldest; then the supervisor starts again from the actuators'
        feedback, where the plant's watchdog may have moved them (bumpless, at most du_max a
        cycle from there: Supervisor.restart_from_feedback)."""
        io, core = self.io, self.core
        io.read(self._y, self._fb, max_frames=BACKLOG_FRAMES)
        for seq, command in io.commands:
            result = core.handle(command, k) if not isinstance(command, Exception) else core.malformed(command, k)
            io.acknowledge(seq, result)
        core.restart_from_feedback()

    def _presence(self) -> None:
        lost = frozenset(self.io.nodes_silent(self.heartbeat_cycles))
        for node in sorted(lost - self.lost_nodes):
            self.core.log_event("node_lost", f"no heartbeat from {node} for {self.heartbeat_cycles} cycles", None)
        for node in sorted(self.lost_nodes - lost):
            self.core.log_event("node_back", f"heartbeat from {node} again", None)
        self.lost_nodes = lost

    def _cycle(self, k: int, t: float, lateness: float) -> int:
        """Cycle ``k`` at loop time ``t``; returns the cycle log's index of its row, written but
        not yet counted (the run loop marks its overrun first)."""
        t0 = time.perf_counter()
        io = self.io
        if self.sync:
            io.send_sync(k)
        io.read(self._y, self._fb, wait_s=self.input_wait_s)
        t1 = time.perf_counter()
        core = self.core
        for seq, command in io.commands:  # CAN commands: applied and answered in this cycle
            result = core.handle(command, k) if not isinstance(command, Exception) else core.malformed(command, k)
            io.acknowledge(seq, result)
        u = core.update(k, self._y, io.input_valid, io.input_integrity_error, io.input_timeout,
                        self._fb, io.feedback_valid(self._fb_valid))
        t2 = time.perf_counter()
        io.write(u, core.modes, core.faults, k)
        t3 = time.perf_counter()
        log = self.log
        r = log.slot()
        log.k[r] = k
        log.t[r] = t
        log.lateness[r] = lateness
        log.compute[r] = t2 - t1
        log.io[r] = (t1 - t0) + (t3 - t2)
        log.y[r] = self._y
        log.setpoint[r] = core.setpoints
        log.input_valid[r] = io.input_valid
        log.input_integrity[r] = io.input_integrity_error
        log.u[r] = u
        log.mode[r] = core.modes
        log.faults[r] = core.faults
        if core.solver_figures or log.rows >= log.capacity:
            # Else the figures are all zero and so is this row, never written (LTI: every cycle).
            log.solver_status[r] = core.solver_status
            log.solver_iterations[r] = core.solver_iterations
            log.solve_time[r] = core.solve_time_s
        if k % self.heartbeat_cycles == 0 and k >= self.heartbeat_cycles:
            # Not before: a node is lost once silent that long, and at the start nobody has been.
            self._presence()
        if self.telemetry is not None:
            self.telemetry.record(k, t, lateness, t2 - t1, log.io[r], self._y, io.input_valid, u,
                                  core.modes, core.faults, io.integrity_count, io.timeout_count)
        return r
