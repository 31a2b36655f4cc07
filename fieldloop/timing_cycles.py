"""The timing drill's measured cycles, and what each overrun among them was.

The drill runs ``warm_up + cycles`` deadlines in one run of the executor. The first
``warm_up`` are the runtime's start (the supervisor takes over from the actuators' feedback,
aligns its controllers, the interpreter specializes the cycle's code): they are reported on
their own (``warm_up`` in the report), and every other figure is over the measured cycles
after them (:class:`Window`).

An overrun is a cycle whose work finished after the next deadline (the executor's
definition). Each is listed with what the log and the supervisor's events say about it
(:func:`overrun_rows`), and a cause read from them, first match wins:

- ``late wake-up``: it woke more than half a period late (the time was lost before the
  cycle started: the host or another thread had the CPU);
- ``host stall``: with the drill's probe (:class:`fieldloop.cycle_probe.ThreadProbe`), the cycle
  thread was off the CPU for more than a quarter of a period without a single context switch:
  the virtual CPU was not running;
- ``switched out``: the same, with a context switch: another thread or process had the CPU,
  or the thread waited;
- ``mode change``: a loop's mode changed in it, or it switched or resumed a controller
  (the supervisor's costliest paths);
- ``after a skip``: the deadline before it was skipped (the previous cycle overran);
- ``long cycle``: none of these: its own compute and I/O took the period.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from fieldloop.cycle_probe import ThreadProbe
from runtime.record import CycleLog

MAX_LISTED = 100  # overruns listed in a report (all are counted)
_SWITCH_EVENTS = frozenset({"mode", "switch", "resume", "start"})


@dataclass(frozen=True)
class Window:
    """The log's rows from the first cycle at or after ``warm_up`` on, in run order."""

    log: CycleLog
    warm_up: int  # cycles of warm-up before the measured ones

    @property
    def start(self) -> int:
        """Index (in :meth:`CycleLog.view` order) of the first measured row."""
        return int(np.searchsorted(self.log.view("k"), self.warm_up))

    def column(self, name: str) -> np.ndarray:
        return self.log.view(name)[self.start:]

    def warm_up_column(self, name: str) -> np.ndarray:
        return self.log.view(name)[: self.start]


def policy_actions(window: Window, policy: str, planned: int) -> dict:
    """What the overrun policy did over the measured cycles: after each overrun, whether the
    next executed cycle ran at once (``ran_late``) or deadlines were dropped
    (``skipped_after``); ``skipped_deadlines``: the measured deadlines that did not run (every
    deadline runs or is skipped, so it is ``planned`` minus the rows)."""
    k, overrun = window.column("k"), window.column("overrun")
    ran_late = skipped_after = 0
    for r in np.flatnonzero(overrun):
        if r + 1 < len(k):
            if k[r + 1] == k[r] + 1:
                ran_late += 1
            else:
                skipped_after += 1
    return {"policy": policy, "overruns": int(overrun.sum()), "ran_late": ran_late,
            "skipped_after": skipped_after, "skipped_deadlines": int(planned - len(k))}


def overrun_rows(window: Window, events: Iterable, period_s: float, probe: ThreadProbe | None = None) -> list[dict]:
    """The first :data:`MAX_LISTED` measured overruns: cycle ``k``, ``lateness_us``,
    ``compute_us``, ``io_us``, ``finished_us`` (their sum: when the cycle's work ended, after
    its deadline, logging aside), ``mode_change``, ``after_skip``, the supervisor's ``events`` in
    that cycle (kinds), with ``probe`` (one row per executed cycle, in order) the thread's
    ``cpu_us``, ``away_us`` (wall minus CPU time of the cycle's work), ``faults`` and
    ``switches``, and ``cause`` (module docstring)."""
    k = window.column("k")
    late, compute, io = window.column("lateness"), window.column("compute"), window.column("io")
    overrun, modes = window.column("overrun"), window.column("mode")
    by_cycle: dict[int, list[str]] = {}
    for event in events:
        by_cycle.setdefault(event.cycle, []).append(event.kind)
    all_k, all_modes, start = window.log.view("k"), window.log.view("mode"), window.start
    rows = []
    for r in np.flatnonzero(overrun)[:MAX_LISTED].tolist():
        whole = start + r  # the row in the whole log: the one before may be warm-up's
        changed = whole > 0 and bool(np.any(all_modes[whole - 1] != modes[r]))
        after_skip = whole > 0 and int(all_k[whole - 1]) != int(k[r]) - 1
        kinds = sorted(set(by_cycle.get(int(k[r]), [])))
        row = {
            "k": int(k[r]), "lateness_us": _us(late[r]), "compute_us": _us(compute[r]), "io_us": _us(io[r]),
            "finished_us": _us(late[r] + compute[r] + io[r]), "mode_change": changed, "after_skip": after_skip,
            "events": kinds,
        }
        away_long = switched = False
        if probe is not None and whole < probe.rows:
            away = (probe.wall_ns[whole] - probe.cpu_ns[whole]) * 1e-9
            row.update(cpu_us=_us(probe.cpu_ns[whole] * 1e-9), away_us=_us(away), faults=int(probe.faults[whole]),
                       switches=int(probe.switches[whole]))
            away_long, switched = away > 0.25 * period_s, bool(probe.switches[whole])
        row["cause"] = _cause(late[r] > 0.5 * period_s, away_long, switched,
                              changed or bool(_SWITCH_EVENTS & set(kinds)), after_skip)
        rows.append(row)
    return rows


def _cause(woke_late: bool, away_long: bool, switched: bool, switching: bool, after_skip: bool) -> str:
    if woke_late:
        return "late wake-up"
    if away_long:
        return "switched out" if switched else "host stall"
    if switching:
        return "mode change"
    if after_skip:
        return "after a skip"
    return "long cycle"


def _us(seconds: float) -> float:
    return round(float(seconds) * 1e6, 1)
