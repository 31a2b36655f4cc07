"""Hardware-in-the-loop in one process: any plant bus node and the runtime on one CAN bus.

Virtual time: the runtime's clock advances the plant in lock-step (deterministic, as fast as
the CPU allows). Wall time: the plant runs free on its own thread and clock, the runtime on
absolute deadlines; plant time is scaled so that one controller period lasts one wall period
at ``rate_hz`` (a 6 s controller at 50 Hz is scale 300).

The figures are computed from the plant's true outputs at each exchange (not from what the
runtime received, which a dead sensor would freeze at zero error).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import can
import numpy as np

from fieldloop.buslog import BusRecorder
from protocol.coefficients import CoefficientSet
from runtime.clock import VirtualClock, WallClock
from runtime.config import SupervisorConfig
from runtime.executor import OverrunPolicy, RunStats
from runtime.inproc_bus import INPROC, InProcNetwork
from runtime.modes import LoopMode
from runtime.record import CycleLog
from runtime.runtime import LinkOpenError, LinkOptions, Runtime
from simplant.plant_node import PlantBusNode

if TYPE_CHECKING:  # zenoh loads only with a link
    from runtime.zenoh_link import ZenohSettings


@dataclass(frozen=True)
class BusConfig:
    """A python-can bus: ``virtual`` in one process, ``socketcan``/``vcan0`` on Linux, ...; or
    ``inproc``, fieldloop's in-process bus (:mod:`runtime.inproc_bus`: frames shared, not
    copied per receiver). The buses one config opens on one channel hear each other; an
    ``inproc`` channel lives in the config's own ``network``, so two configs never meet."""

    interface: str = "virtual"
    channel: str = "fieldloop"
    network: InProcNetwork = field(default_factory=InProcNetwork, compare=False, repr=False)

    def open(self) -> can.BusABC:
        if self.interface == INPROC:
            return self.network.open(self.channel)
        try:
            return can.Bus(interface=self.interface, channel=self.channel)
        except (can.CanError, OSError, ImportError, ValueError) as exc:
            raise BusOpenError(f"cannot open CAN bus {self.interface}/{self.channel}: {exc}") from exc


class BusOpenError(RuntimeError):
    """The configured python-can bus (or the runtime's Zenoh link) could not be opened."""


@dataclass(frozen=True)
class RunConfig:
    """How a HIL run goes: ``minutes`` of plant time; ``clock`` "virtual" or "wall" (then
    ``rate_hz`` cycles per wall second, ``spin_s`` of busy-wait before each deadline);
    ``progress(done, total)``: told the cycles done, about 200 times a run (off the cycle in
    wall time: the scenario thread calls it);
    ``overrun_policy`` "skip" or "late"; ``zenoh_listen`` endpoints of the runtime's peer
    (empty: none); ``capture``: bus capture files (.asc, .blf, .log, python-can writers)."""

    minutes: float = 60.0
    clock: str = "virtual"
    rate_hz: float | None = None
    spin_s: float = 0.0
    overrun_policy: str = "skip"
    zenoh_listen: tuple[str, ...] = ()
    bench: str = "default"
    capture: tuple[str, ...] = ()
    supervision: SupervisorConfig = field(default_factory=SupervisorConfig)
    progress: Callable[[int, int], None] | None = None  # called (cycles done, cycles in the run)
    zenoh: ZenohSettings | None = None  # the runtime peer's TLS identity and ACL (None: a plain peer)


@dataclass(frozen=True)
class LoopFigures:
    name: str
    setpoint: float
    iae: float  # integral of |setpoint - y| dt over the run, unit * s
    max_abs_error: float
    final_error: float


@dataclass(frozen=True)
class HilReport:
    cycles: int
    overruns: int
    skipped_deadlines: int
    fallback_cycles: int  # cycles with at least one loop in FALLBACK
    integrity_errors: int
    frames_tx: int
    frames_rx: int
    plant_time_s: float
    wall_time_s: float
    coeffs_sha256: str
    loops: list[LoopFigures]
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    clock: str
    # the supervisor's events ({"cycle", "t_s", "kind", "loop", "detail"}) and the controllers
    # it held at the end ({"name", "sha256", "kind", "source"}): deployments and switches
    events: list[dict] = field(default_factory=list)
    controllers: list[dict] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


Advance = Callable[[float], None]


def run_plant_hil(make_plant: Callable[[can.BusABC], PlantBusNode], db, coeffs: CoefficientSet, bus: BusConfig,
                  run: RunConfig = RunConfig(),
                  before_cycle: Callable[[Runtime, float], None] | None = None) -> tuple[HilReport, CycleLog]:
    """Run the plant ``make_plant(bus)`` against ``coeffs``; return the figures and the log.

    ``before_cycle(runtime, t)``: called before the cycle at plant time ``t``, e.g. to submit
    scheduled commands (in wall time from a thread of its own, a quarter period ahead; what
    it submits takes effect at the cycle boundary). The figures use the setpoints the runtime
    held (its log), so a command that moved one counts from the cycle it took effect."""
    n_cycles = int(round(run.minutes * 60.0 / coeffs.Ts)) + 1
    before_cycle = _with_progress(before_cycle, run.progress, n_cycles, coeffs.Ts)
    plant_bus = bus.open()
    try:
        runtime_bus = bus.open()
    except BusOpenError:
        plant_bus.shutdown()
        raise
    recorder = notifier = None
    try:
        if run.capture:
            recorder = BusRecorder(bus.open(), run.capture)
        plant = make_plant(plant_bus)
        link = LinkOptions(listen=run.zenoh_listen, bench=run.bench, settings=run.zenoh) if run.zenoh_listen else None
        try:
            runtime = Runtime(runtime_bus, db, {str(coeffs.metadata["method"]): coeffs}, n_cycles,
                              run.supervision, link=link)
        except LinkOpenError as exc:
            raise BusOpenError(str(exc)) from exc
        with runtime:
            policy = OverrunPolicy(run.overrun_policy)
            if run.clock == "virtual":
                advance = plant.advance_to if recorder is None else _recording(plant, recorder)
                if before_cycle is not None:
                    advance = _before(advance, runtime, before_cycle)
                stats = runtime.run(VirtualClock(advance), policy=policy)
            elif run.clock == "wall":
                if recorder is not None:  # frames keep their reception time
                    notifier = can.Notifier(recorder.bus, [recorder.write])
                stats = _run_wall(coeffs, plant, runtime, policy, n_cycles, run, before_cycle)
            else:
                raise ValueError(f"clock must be 'virtual' or 'wall', got {run.clock!r}")
    finally:
        if notifier is not None:
            notifier.stop()
        if recorder is not None:
            recorder.close()
            recorder.bus.shutdown()
        plant_bus.shutdown()
        runtime_bus.shutdown()
    return _report(coeffs, stats, runtime, plant, run.clock), runtime.log


def _with_progress(hook, progress, n_cycles: int, Ts: float):
    """``hook`` that also reports progress every 0.5 % of the run (and at its last cycle)."""
    if progress is None:
        return hook
    every = max(1, n_cycles // 200)

    def call(runtime: Runtime, t: float) -> None:
        k = int(round(t / Ts))
        if k % every == 0 or k == n_cycles - 1:
            progress(k + 1, n_cycles)
        if hook is not None:
            hook(runtime, t)

    return call


def _before(advance: Advance, runtime: Runtime, hook: Callable[[Runtime, float], None]) -> Advance:
    def step(t: float) -> None:
        hook(runtime, t)
        advance(t)

    return step


def _recording(plant: PlantBusNode, recorder: BusRecorder) -> Advance:
    """Advance the plant and capture the bus in order: the runtime's frames of the last cycle
    stamped with that cycle's time, then the plant's answer stamped with this one."""

    def advance(t: float) -> None:
        recorder.drain(recorder.last_t)
        plant.advance_to(t)
        recorder.drain(t)
        recorder.last_t = t

    return advance


def _run_wall(coeffs, plant, runtime: Runtime, policy, n_cycles, run: RunConfig, before_cycle=None) -> RunStats:
    rate = run.rate_hz or 1.0 / coeffs.Ts
    scale = coeffs.Ts * rate
    # One epoch for both clocks, a little in the future so both threads are ready for it.
    epoch = time.monotonic_ns() + 100_000_000
    plant_clock = WallClock(time_scale=scale, epoch_ns=epoch)
    runtime_clock = WallClock(time_scale=scale, spin_s=run.spin_s, epoch_ns=epoch)
    stop = threading.Event()
    # The plant samples half a period before each runtime deadline, so a fresh sensor frame
    # waits for every cycle despite the two free-running loops.
    offset = 0.5 * coeffs.Ts
    horizon = n_cycles * coeffs.Ts
    thread = threading.Thread(
        target=plant.run_wall, args=(plant_clock, coeffs.Ts, offset, horizon, stop), name="plant", daemon=True,
    )
    threads = [thread]
    if before_cycle is not None:
        threads.append(threading.Thread(target=_scheduler, args=(before_cycle, runtime, plant_clock, coeffs.Ts,
                                                                 n_cycles, stop), name="scenario", daemon=True))
    plant.advance_to(0.0)
    for t in threads:
        t.start()
    try:
        return runtime.run(runtime_clock, n_cycles, policy=policy)
    finally:
        stop.set()
        for t in threads:
            t.join()


def _scheduler(hook, runtime: Runtime, clock: WallClock, Ts: float, n_cycles: int, stop: threading.Event) -> None:
    """Wall time: call ``hook(runtime, t)`` a quarter period before each cycle's deadline (the
    commands it submits are drained at that cycle's boundary); waits on ``stop``."""
    for k in range(n_cycles):
        if stop.wait(max(clock.wall_remaining(k * Ts - 0.25 * Ts), 0.0)):
            return
        hook(runtime, k * Ts)


def _report(coeffs, stats: RunStats, runtime: Runtime, plant: PlantBusNode, clock: str) -> HilReport:
    """Figures from the plant's true outputs, sampled at the plant's exchanges, against the
    setpoint the runtime held at each of them (its log: a setpoint command counts from the
    cycle it took effect); a controller input that is not a plant output (e.g. a feedforward
    measurement) from what the runtime saw."""
    t_true = np.array(plant.history_t)
    y_true = np.array(plant.history_y).reshape(len(t_true), -1)
    wires = {w.signal: w for w in plant.wiring.sensors}
    log = runtime.log
    loops = []
    for binding in coeffs.inputs:
        column = runtime.io_map.input_index(binding.signal)
        wire = wires.get(binding.signal)
        if wire is not None:
            t, y = t_true, y_true[:, wire.output] * wire.scale
        else:
            t, y = log.view("t"), log.view("y")[:, column]
        loops.append(loop_figures(binding.name, held(log.view("t"), log.view("setpoint")[:, column], t), t, y))
    rt, pl = runtime.io.counters(), plant.counters()
    return HilReport(
        cycles=stats.cycles,
        overruns=stats.overruns,
        skipped_deadlines=stats.skipped_deadlines,
        fallback_cycles=int(np.any(log.view("mode") == LoopMode.FALLBACK, axis=1).sum()),
        integrity_errors=rt.integrity_errors + pl.integrity_errors,
        frames_tx=rt.frames_tx,
        frames_rx=rt.frames_rx,
        plant_time_s=float(log.view("t")[-1]) if log.rows else 0.0,
        wall_time_s=stats.wall_time_s,
        coeffs_sha256=coeffs.sha256,
        loops=loops,
        lateness_p50_s=stats.lateness_p50_s,
        lateness_p99_s=stats.lateness_p99_s,
        lateness_max_s=stats.lateness_max_s,
        clock=clock,
        events=[dict(e.as_dict(), t_s=e.cycle * coeffs.Ts) for e in runtime.supervisor.events],
        controllers=runtime.supervisor.snapshot()["controllers"],
    )


def held(t_log: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``values`` logged at cycle times ``t_log``, as held at times ``t`` (the last cycle at or
    before each; the first one before the run's first cycle)."""
    if t_log.size == 0:
        return np.full(np.shape(t), np.nan)
    idx = np.clip(np.searchsorted(t_log, t, side="right") - 1, 0, t_log.size - 1)
    return values[idx]


def loop_figures(name: str, setpoint, t: np.ndarray, y: np.ndarray) -> LoopFigures:
    """IAE = sum |e_k| (t_k+1 - t_k) (the error held over each sample interval, unit s);
    max |e| over all samples; final error at the last sample. e = setpoint - y, with
    ``setpoint`` a number or one value per sample (the figure's setpoint is the last)."""
    sp = np.broadcast_to(np.asarray(setpoint, float), np.shape(y))
    e = sp - y
    iae = float(np.sum(np.abs(e[:-1]) * np.diff(t))) if t.size > 1 else 0.0
    return LoopFigures(
        name=name, setpoint=float(sp[-1]) if sp.size else float(np.asarray(setpoint).ravel()[-1]), iae=iae,
        max_abs_error=float(np.max(np.abs(e))) if e.size else 0.0,
        final_error=float(e[-1]) if e.size else 0.0,
    )
