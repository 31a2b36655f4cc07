"""Real-time settings for a wall-time loop: small, explicit, and honest about what they got.

Each helper is a context manager that applies one OS setting, yields an :class:`Outcome`
saying what was requested, whether it was granted, the value read back from the kernel and
why (never a silent failure), and restores the previous setting on exit:

- :func:`pm_qos`: hold ``/dev/cpu_dma_latency`` open with a 32-bit latency target (0: idle
  CPUs never enter a deep state; on a VM guest this removes the 100-150 us halt/wake cost
  of every wake-up, at the price of idle vCPUs busy-polling). The request lives exactly as
  long as the file descriptor: closing it is the restore.
- :func:`sched_fifo`: ``SCHED_FIFO`` at a priority (``PermissionError`` without
  CAP_SYS_NICE/root, reported).
- :func:`cpu_affinity`: pin to a set of CPUs.
- :func:`timer_slack`: ``prctl(PR_SET_TIMERSLACK)`` (default 50 us for a normal thread; the
  kernel ignores slack for real-time threads, so it only matters under SCHED_OTHER).
- :func:`gc_paused`: collect (and optionally freeze what survives), then disable the cyclic
  garbage collector for the loop; :func:`collect_young` does the young generations' due
  collections where the loop has time to spare.

:func:`realtime` applies a :class:`RealtimeSettings` with all of them and yields a
:class:`RealtimeReport`. Scheduler, affinity and timer slack are **per thread** on Linux:
they apply to the calling thread (and are inherited by threads it creates afterwards);
PM QoS is system-wide; the garbage collector is per process. The module keeps no state of
its own: everything it changes is an OS or interpreter setting, restored on exit.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import struct
from dataclasses import asdict, dataclass
from typing import Iterator

PM_QOS_DEVICE = "/dev/cpu_dma_latency"
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

_POLICY_NAMES = {
    getattr(os, name): name
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
    if hasattr(os, name)
}


@dataclass(frozen=True)
class Outcome:
    """One setting: what was asked, whether the OS granted it, what is in force, and why."""

    name: str
    requested: object  # None: not requested (left as the OS had it)
    granted: bool  # True only if requested and in force (read back where the OS allows)
    value: object  # what is in force during the context (read back), or None if unknown
    detail: str

    @property
    def refused(self) -> bool:
        return self.requested is not None and not self.granted


@dataclass(frozen=True)
class RealtimeSettings:
    """What a loop asks for. None / False: leave the OS default alone."""

    pm_qos_us: int | None = None  # latency target for /dev/cpu_dma_latency (0: no deep idle)
    fifo_priority: int | None = None  # SCHED_FIFO priority, 1..99
    affinity: tuple[int, ...] | None = None  # CPUs for the calling thread
    timer_slack_ns: int | None = None  # >= 1 (0 would mean "reset to the default")
    gc_disable: bool = False  # collect, then disable the cyclic GC inside the context


@dataclass(frozen=True)
class RealtimeReport:
    """What was granted, one :class:`Outcome` per setting."""

    pm_qos: Outcome
    scheduler: Outcome
    affinity: Outcome
    timer_slack: Outcome
    gc: Outcome

    @property
    def outcomes(self) -> tuple[Outcome, ...]:
        return (self.pm_qos, self.scheduler, self.affinity, self.timer_slack, self.gc)

    @property
    def refusals(self) -> list[str]:
        """One line per requested setting that was not granted."""
        return [f"{o.name}: {o.detail}" for o in self.outcomes if o.refused]

    def as_dict(self) -> dict:
        return {o.name: asdict(o) for o in self.outcomes}


def _not_requested(name: str, value: object, detail: str = "not requested") -> Outcome:
    return Outcome(name, None, False, value, detail)


# --- PM QoS --------------------------------------------------------------------------------


def read_pm_qos_us(path: str = PM_QOS_DEVICE) -> int | None:
    """The system's current CPU latency target in us (the aggregate of all requests), or None."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        data = os.read(fd, 4)
        return struct.unpack("i", data)[0] if len(data) == 4 else None
    except OSError:
        return None
    finally:
        os.close(fd)


@contextlib.contextmanager
def pm_qos(latency_us: int = 0, path: str = PM_QOS_DEVICE) -> Iterator[Outcome]:
    """Hold a CPU latency request (``latency_us``, a 32-bit value) for the context."""
    if latency_us < 0:
        raise ValueError(f"latency target must be >= 0 us, got {latency_us}")
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError as exc:
        yield Outcome("pm_qos", latency_us, False, read_pm_qos_us(path), f"cannot open {path}: {exc}")
        return
    try:
        try:
            written = os.write(fd, struct.pack("i", latency_us))
        except OSError as exc:
            yield Outcome("pm_qos", latency_us, False, read_pm_qos_us(path), f"write to {path} failed: {exc}")
            return
        current = read_pm_qos_us(path)
        if written != 4:
            outcome = Outcome("pm_qos", latency_us, False, current, f"short write ({written} bytes)")
        elif current is not None and current > latency_us:
            outcome = Outcome("pm_qos", latency_us, False, current,
                              f"request held but the system target reads {current} us")
        else:
            outcome = Outcome("pm_qos", latency_us, True, current,
                              f"holding {path} at {latency_us} us (system target now {current} us)")
        yield outcome
    finally:
        os.close(fd)  # closing the descriptor withdraws the request


# --- scheduler -----------------------------------------------------------------------------


def scheduler_name(policy: int) -> str:
    return _POLICY_NAMES.get(policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0), f"policy {policy}")


def current_scheduler() -> tuple[str, int]:
    """(policy name, priority) of the calling thread."""
    return scheduler_name(os.sched_getscheduler(0)), os.sched_getparam(0).sched_priority


@contextlib.contextmanager
def sched_fifo(priority: int) -> Iterator[Outcome]:
    """Run the calling thread under SCHED_FIFO at ``priority`` for the context."""
    before_policy = os.sched_getscheduler(0)
    before_param = os.sched_getparam(0)
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        yield Outcome("scheduler", f"SCHED_FIFO {priority}", False, "%s %d" % current_scheduler(),
                      f"priority {priority} outside {lo}..{hi}")
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        yield Outcome("scheduler", f"SCHED_FIFO {priority}", False, "%s %d" % current_scheduler(),
                      f"refused (needs root or CAP_SYS_NICE / RLIMIT_RTPRIO): {exc}")
        return
    except OSError as exc:
        yield Outcome("scheduler", f"SCHED_FIFO {priority}", False, "%s %d" % current_scheduler(),
                      f"refused: {exc}")
        return
    try:
        name, prio = current_scheduler()
        ok = name == "SCHED_FIFO" and prio == priority
        detail = f"calling thread {name} {prio}"
        rt_runtime = _read_int("/proc/sys/kernel/sched_rt_runtime_us")
        if rt_runtime is not None and rt_runtime >= 0:
            detail += f" (RT throttling: {rt_runtime} us of each {_read_int('/proc/sys/kernel/sched_rt_period_us')} us)"
        yield Outcome("scheduler", f"SCHED_FIFO {priority}", ok, f"{name} {prio}", detail)
    finally:
        os.sched_setscheduler(0, before_policy, before_param)


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as fh:
            return int(fh.read().strip())
    except (OSError, ValueError):
        return None


# --- CPU affinity --------------------------------------------------------------------------


@contextlib.contextmanager
def cpu_affinity(cpus: tuple[int, ...] | list[int] | set[int]) -> Iterator[Outcome]:
    """Pin the calling thread to ``cpus`` for the context."""
    wanted = tuple(sorted(set(cpus)))
    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, wanted)
    except OSError as exc:  # EINVAL: no such CPU / not allowed in this cpuset; EPERM
        yield Outcome("affinity", list(wanted), False, sorted(before), f"refused: {exc}")
        return
    try:
        now = sorted(os.sched_getaffinity(0))
        yield Outcome("affinity", list(wanted), now == list(wanted), now, f"calling thread on CPUs {now}")
    finally:
        os.sched_setaffinity(0, before)


# --- timer slack ---------------------------------------------------------------------------


def _libc():
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        libc.prctl.restype = ctypes.c_int
        return libc
    except (OSError, AttributeError):
        return None


def read_timer_slack_ns() -> int | None:
    """The calling thread's timer slack, ns (None where prctl is unavailable)."""
    libc = _libc()
    if libc is None:
        return None
    value = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return None if value < 0 else int(value)


@contextlib.contextmanager
def timer_slack(slack_ns: int) -> Iterator[Outcome]:
    """Set the calling thread's timer slack (``>= 1`` ns) for the context."""
    if slack_ns < 1:
        raise ValueError("timer slack must be >= 1 ns (0 resets the thread to its default)")
    libc = _libc()
    before = read_timer_slack_ns()
    if libc is None or before is None:
        yield Outcome("timer_slack", slack_ns, False, None, "prctl(PR_GET/SET_TIMERSLACK) unavailable")
        return
    if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        yield Outcome("timer_slack", slack_ns, False, before, f"prctl failed: {os.strerror(err)}")
        return
    try:
        now = read_timer_slack_ns()
        detail = f"calling thread {now} ns (was {before} ns)"
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            # Linux gives real-time threads no slack at all and ignores the request.
            detail += "; real-time thread: the kernel applies no slack and ignores the request"
        yield Outcome("timer_slack", slack_ns, now is not None and now <= slack_ns, now, detail)
    finally:
        if before > 0:  # 0 (a real-time thread) would mean "reset to the default"
            libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(before), 0, 0, 0)


# --- garbage collector ---------------------------------------------------------------------


@contextlib.contextmanager
def gc_paused(collect: bool = True, freeze: bool = False) -> Iterator[Outcome]:
    """Collect (optionally), then keep the cyclic GC disabled for the context. ``freeze``:
    after the collection, move every object alive to the GC's permanent generation
    (``gc.freeze``) until the context ends, so that a collection inside it (:func:`collect_young`)
    or after it never traverses what existed before it; not done if something else froze
    objects already (its freeze is not ours to undo)."""
    was_enabled = gc.isenabled()
    found = gc.collect() if collect else None
    frozen = freeze and gc.get_freeze_count() == 0
    if frozen:
        gc.freeze()
    gc.disable()
    try:
        detail = ("collected %d unreachable objects, " % found if found is not None else "") + \
                 (f"froze {gc.get_freeze_count()} objects, " if frozen else "") + \
                 f"disabled (was {'enabled' if was_enabled else 'already disabled'})"
        yield Outcome("gc", "disabled", not gc.isenabled(), "disabled", detail)
    finally:
        if frozen:
            gc.unfreeze()
        if was_enabled:
            gc.enable()


def collect_young() -> int:
    """Do now what the disabled cyclic GC would have done by now for the young generations:
    generation 0 once its count passes its threshold, with generation 1 once that one's would
    too (never the oldest: a full collection traverses everything not frozen). For a caller with
    time to spare, such as a cycle thread that finished early. Returns the generation
    collected, or -1 (nothing due: the common case, a call costs well under a microsecond)."""
    count0, count1, _ = gc.get_count()
    threshold0, threshold1, _ = gc.get_threshold()
    if count0 <= threshold0 or threshold0 == 0:
        return -1
    generation = 1 if count1 + 1 > threshold1 else 0
    gc.collect(generation)
    return generation


# --- all of them ---------------------------------------------------------------------------


@contextlib.contextmanager
def realtime(settings: RealtimeSettings) -> Iterator[RealtimeReport]:
    """Apply ``settings`` to the calling thread/process; yield what was granted; restore."""
    with contextlib.ExitStack() as stack:
        if settings.pm_qos_us is not None:
            pm = stack.enter_context(pm_qos(settings.pm_qos_us))
        else:
            current = read_pm_qos_us()
            pm = _not_requested("pm_qos", current, "not requested" + (
                f" (system target {current} us)" if current is not None else ""))
        if settings.fifo_priority is not None:
            sched = stack.enter_context(sched_fifo(settings.fifo_priority))
        else:
            sched = _not_requested("scheduler", "%s %d" % current_scheduler())
        if settings.affinity is not None:
            aff = stack.enter_context(cpu_affinity(settings.affinity))
        else:
            aff = _not_requested("affinity", sorted(os.sched_getaffinity(0)))
        # After the scheduler, so the outcome can say whether the kernel will ignore it.
        if settings.timer_slack_ns is not None:
            slack = stack.enter_context(timer_slack(settings.timer_slack_ns))
        else:
            slack = _not_requested("timer_slack", read_timer_slack_ns())
        if settings.gc_disable:
            gco = stack.enter_context(gc_paused())
        else:
            gco = _not_requested("gc", "enabled" if gc.isenabled() else "disabled")
        yield RealtimeReport(pm, sched, aff, slack, gco)
