"""What the cycle thread itself did in each cycle: its CPU time, page faults and context switches.

The timing drill's probe (:class:`ThreadProbe`, a :class:`runtime.executor.CycleProbe`): at the
start and end of each cycle's work it reads the thread's CPU clock (``CLOCK_THREAD_CPUTIME_ID``)
and ``getrusage(RUSAGE_THREAD)``, into preallocated columns, one row per executed cycle (about
6 us a cycle here: four system calls). What they tell apart, for a cycle that ran long:

- its own work (CPU time close to the wall time);
- time away from the CPU while runnable and never switched out (no context switch, CPU time far
  below the wall time): the virtual CPU itself was not running, the host's doing. This kernel
  accounts the hypervisor's steal outside a task's CPU time (``CONFIG_PARAVIRT_TIME_ACCOUNTING``)
  and interrupts inside it (no ``CONFIG_IRQ_TIME_ACCOUNTING``), so nothing of the guest hides there;
- another thread or process taking the CPU (an involuntary context switch), a wait (a voluntary
  one), a page fault.
"""

from __future__ import annotations

import resource
import time

import numpy as np

_THREAD = resource.RUSAGE_THREAD


class ThreadProbe:
    """Per executed cycle, in order: ``cpu_ns``, ``wall_ns``, ``faults`` (minor + major) and
    ``switches`` (voluntary + involuntary) of the cycle thread; at most ``capacity`` rows."""

    def __init__(self, capacity: int):
        self.cpu_ns = np.zeros(capacity, dtype=np.int64)
        self.wall_ns = np.zeros(capacity, dtype=np.int64)
        self.faults = np.zeros(capacity, dtype=np.int64)
        self.switches = np.zeros(capacity, dtype=np.int64)
        self.rows = 0
        self._cpu0 = self._wall0 = self._faults0 = self._switches0 = 0

    def begin(self) -> None:
        usage = resource.getrusage(_THREAD)
        self._faults0 = usage.ru_minflt + usage.ru_majflt
        self._switches0 = usage.ru_nvcsw + usage.ru_nivcsw
        self._wall0 = time.perf_counter_ns()
        self._cpu0 = time.thread_time_ns()

    def end(self) -> None:
        cpu, wall = time.thread_time_ns(), time.perf_counter_ns()
        usage = resource.getrusage(_THREAD)
        r = self.rows
        if r < len(self.cpu_ns):
            self.cpu_ns[r], self.wall_ns[r] = cpu - self._cpu0, wall - self._wall0
            self.faults[r] = usage.ru_minflt + usage.ru_majflt - self._faults0
            self.switches[r] = usage.ru_nvcsw + usage.ru_nivcsw - self._switches0
            self.rows = r + 1
