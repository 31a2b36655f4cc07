"""The plant and the runtime as long-running programs (``fieldloop plant``, ``fieldloop run``).

Each runs in wall time on its own bus handle (python-can: ``virtual`` in one process,
``remote`` across processes through a python-can-remote server, ``socketcan`` on a host with
``vcan0``/``can0``), stops cleanly on SIGTERM/SIGINT at a cycle boundary, and writes a JSON
report. Clocks share ``epoch_ns`` (``time.monotonic_ns()`` is one clock for every process of a
host) so the plant can sample half a period before each runtime deadline; across hosts each
side runs on its own epoch (free-running) or the runtime paces the plant (SYNC).

Both return their report and a frozen summary (:class:`RuntimeSummary`,
:class:`PlantSummary`) that the command line prints at exit.

With a state directory the runtime persists its supervisor's state on every change and a
restart takes it over exactly, or refuses to start (:mod:`fieldloop.runtime_state`).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import can
import numpy as np
import zenoh

from fieldloop.buslog import TappedBus
from fieldloop.hil import BusConfig, BusOpenError, loop_figures
from fieldloop.runtime_state import RestoredState, StateFileError, StateStore, StateWriter
from protocol.coefficients import (
    MAX_FILE_BYTES, CoefficientError, CoefficientSet, SignatureVerifier, parse_coefficient_bytes,
)
from protocol.strict_json import StrictJsonError, read_bounded
from runtime.bus import ResilientBus
from runtime.clock import WallClock
from runtime.config import SupervisorConfig
from runtime.cycle_stream import CycleStream
from runtime.executor import RunStats
from runtime.modes import LoopMode
from runtime.runtime import LinkOpenError, LinkOptions, Runtime
from runtime.supervisor import Supervisor
from runtime.zenoh_bus import ZenohBus
from runtime.zenoh_link import PLAIN, ZenohConfigError, ZenohSettings, zenoh_failure
from fieldloop.plant import Plant
from simplant.described import described_node
from simplant.node import LoadStep, PlantNode, Scenario
from simplant.plant_node import PlantBusNode
from simplant.plant_scenario import InputStep, PlantScenario

UNSIGNED_WARNING = ("coefficient signatures are not enforced: any intact file is run and deployed "
                    "(--trusted-keys DIR enforces them)")
# A query waits this many wall periods for a cycle boundary (at least 5 s): the swap at the
# boundary is cheap, so only a loop that is not running lets it time out.
_REPLY_PERIODS = 20


@dataclass(frozen=True)
class Rendezvous:
    """Start-up handshake with an orchestrator: say "ready" once set up (imports, bus, Zenoh
    done), then wait for the shared epoch it writes once every node is ready."""

    ready_path: Path
    epoch_path: Path
    timeout_s: float = 60.0

    def epoch_ns(self) -> int:
        self.ready_path.write_text("ready")
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if self.epoch_path.exists():
                text = self.epoch_path.read_text().strip()
                if text:
                    return int(text)
            time.sleep(0.01)
        raise TimeoutError(f"no epoch in {self.epoch_path} within {self.timeout_s} s")


def rendezvous(directory: Path | None, node: str) -> Rendezvous | None:
    if directory is None:
        return None
    return Rendezvous(directory / f"{node}.ready", directory / "epoch")


def _epoch(explicit: int | None, rendezvous: Rendezvous | None) -> int | None:
    return rendezvous.epoch_ns() if rendezvous is not None else explicit


@dataclass(frozen=True)
class PlantProcessConfig:
    Ts: float = 6.0  # the runtime's period: plant exchanges happen once per period
    rate_hz: float = 20.0  # runtime cycles per wall second (sets the time scale)
    minutes: float = 60.0  # plant time; the program also stops on SIGTERM
    load_steps: tuple[LoadStep, ...] = ()
    sync: bool = False
    watchdog_s: float | None = 30.0  # plant time without actuator frames before safe values
    safe_u: dict[str, float] = field(default_factory=lambda: {"FiringRate": 0.3})
    epoch_ns: int | None = None
    start_s: float = 0.0  # plant time to start at (a restarted plant resumes the timeline)
    rendezvous: Rendezvous | None = None
    bench: str = "default"  # the Zenoh key chunk, for --bus zenoh
    zenoh: ZenohSettings = PLAIN  # the Zenoh session's configuration, for --bus zenoh
    plant: Plant | None = None  # a described plant instead of the boiler (its DBC is the bus's)
    input_steps: tuple[InputStep, ...] = ()  # a described plant's load steps on its inputs


@dataclass(frozen=True)
class RuntimeProcessConfig:
    rate_hz: float = 20.0
    minutes: float = 60.0
    sync: bool = False
    zenoh_listen: tuple[str, ...] = ()
    bench: str = "default"
    state_dir: Path | None = None  # the supervisor's persisted state, taken over by a restart
    reset_state: bool = False  # discard the state in state_dir (kept aside) and start from the file
    capture_dir: Path | None = None  # bus.asc, bus.log and cycles.csv of the run
    epoch_ns: int | None = None
    supervisor: SupervisorConfig = SupervisorConfig()
    spin_s: float = 0.0
    rendezvous: Rendezvous | None = None
    trusted: SignatureVerifier | None = None  # trusted keys: deployments and start files must be signed
    zenoh: ZenohSettings = PLAIN  # the link's configuration (certificates, a file) and the operators it serves
    can_key: Path | None = None  # the key file that authenticates CAN commands (None: they are not)


@dataclass(frozen=True)
class RuntimeSummary:
    """What one run of the runtime did, for the lines ``fieldloop run`` prints at exit.
    Lateness in wall seconds after each deadline."""

    cycles: int
    overruns: int
    skipped_deadlines: int
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    frames_tx: int
    frames_rx: int
    integrity_errors: int  # received frames that failed their E2E checks
    faults: int  # fault events: a loop raising one or more fault bits
    mode_changes: int
    final_modes: tuple[tuple[str, str], ...]  # (loop, LoopMode name) after the last cycle
    files: tuple[Path, ...]  # written by the run (cycles.csv and the bus capture)


@dataclass(frozen=True)
class PlantSummary:
    """What one run of the plant node did, for the lines ``fieldloop plant`` prints at exit."""

    exchanges: int  # sensor exchanges served
    frames_tx: int
    frames_rx: int
    faults_injected: int  # the fault schedule's windows that began before the end
    frames_corrupted: int  # by fault injection
    watchdog_trips: int
    start_s: float  # plant time at the start, s
    plant_time_s: float  # plant time at the end, s


class StopFlag:
    """Set by SIGTERM/SIGINT; checked at cycle boundaries."""

    def __init__(self):
        self.event = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.event.set())


def run_plant(bus: BusConfig, db, config: PlantProcessConfig, stop: threading.Event) -> tuple[dict, PlantSummary]:
    """The plant node (the boiler, or ``config.plant``) in wall time until ``stop`` or the end;
    returns its report and its summary."""
    scale = config.Ts * config.rate_hz
    session = None
    if bus.interface == "zenoh":  # plant I/O as one sample per exchange; channel: the runtime's endpoint
        session, can_bus = _plant_zenoh_bus(bus.channel, db, config.bench, config.zenoh)
    else:
        can_bus = ResilientBus(bus.open)
    try:
        if config.plant is None:
            plant = PlantNode(can_bus, db, scenario=Scenario(config.load_steps), watchdog_s=config.watchdog_s,
                              safe_u=config.safe_u)
        else:
            plant = described_node(can_bus, db, config.plant.desc, config.plant.contract,
                                   scenario=PlantScenario(input_steps=config.input_steps),
                                   watchdog_s=config.watchdog_s, safe_u=config.safe_u)
        plant.start_at(config.start_s)
        horizon = config.minutes * 60.0
        epoch = _epoch(config.epoch_ns, config.rendezvous)
        if not config.sync:
            clock = WallClock(time_scale=scale, epoch_ns=epoch)
            clock.start()
            plant.start_at(max(config.start_s, clock.now()))  # a late or restarted node joins now
        started_s = plant.t
        if config.sync:
            wall_period = 1.0 / config.rate_hz
            while not stop.is_set() and plant.t < horizon - 1e-9:
                plant.serve_sync(config.Ts, timeout_s=min(0.2, 20 * wall_period))
        else:
            plant.run_wall(clock, config.Ts, 0.5 * config.Ts, horizon, stop, catch_up=True)
    finally:
        can_bus.shutdown()
        if session is not None:
            session.close()
    return _plant_report(plant, can_bus), _plant_summary(plant, started_s)


def _cycle_stream(log, capture_dir: Path | None):
    """``capture_dir/cycles.csv`` written as the run goes (:class:`runtime.cycle_stream.CycleStream`),
    or nothing without a capture directory."""
    return contextlib.nullcontext() if capture_dir is None else CycleStream(log, capture_dir / "cycles.csv")


def _plant_zenoh_bus(endpoint: str, db, bench: str, settings: ZenohSettings) -> tuple[zenoh.Session, ZenohBus]:
    """The plant's I/O over Zenoh, connected to the runtime at ``endpoint``."""
    try:
        session = settings.open("plant", connect=[endpoint])
    except (zenoh.ZError, ZenohConfigError) as exc:
        raise BusOpenError(zenoh_failure(exc, settings.endpoints([endpoint]))) from exc
    try:
        return session, ZenohBus(session, db, bench, "Plant", batch_cycles=True)
    except BaseException as exc:
        session.close()  # a half-built bus leaves nothing open
        if isinstance(exc, zenoh.ZError):
            raise BusOpenError(zenoh_failure(exc, settings.endpoints([endpoint]))) from exc
        raise


def _plant_summary(plant: PlantBusNode, start_s: float) -> PlantSummary:
    counters = plant.counters()
    begun = sum(1 for window in plant.faults.windows if window.start_s <= plant.t)
    return PlantSummary(len(plant.history_t), counters.frames_tx, counters.frames_rx, begun,
                        counters.frames_corrupted, plant.watchdog_trips, start_s, plant.t)


def _plant_report(plant: PlantBusNode, can_bus) -> dict:
    return {
        "node": "plant", "t": plant.history_t.tolist(), "y": np.array(plant.history_y).tolist(),
        "sensors": [{"signal": w.signal, "output": w.output, "scale": w.scale} for w in plant.wiring.sensors],
        "u": np.array(plant.history_u).tolist(), "watchdog_trips": plant.watchdog_trips,
        "bus_errors": getattr(can_bus, "errors", 0), "bus_reconnects": getattr(can_bus, "reconnects", 0),
        "counters": plant.counters().__dict__,
    }


@dataclass(frozen=True)
class Startup:
    """What a runtime process starts on: the persisted state, or the given file."""

    controllers: dict[str, CoefficientSet]  # in slot order
    origin: str  # "state" or "file"
    restored: RestoredState | None = None
    reset: str | None = None  # what --reset-state discarded, for the event log


def startup(coeffs_path: Path, db, config: RuntimeProcessConfig) -> Startup:
    """The state in ``config.state_dir`` if it holds one (StateFileError if it cannot be taken
    over exactly: never a silent fresh start), else ``coeffs_path``, kept there under its hash.
    ``config.reset_state`` sets the state aside, once ``coeffs_path`` has loaded."""
    store = StateStore(config.state_dir) if config.state_dir is not None else None
    if store is not None and not config.reset_state:
        restored = store.load(db, config.trusted)
        if restored is not None:
            return Startup(restored.controllers(), "state", restored)
    try:
        data = read_bounded(coeffs_path, MAX_FILE_BYTES)
    except StrictJsonError as exc:  # unreadable or too large: refused as the loader refuses it
        raise CoefficientError("$", str(exc)) from exc
    coeffs = parse_coefficient_bytes(data, db=db, source=str(coeffs_path), trusted=config.trusted)
    reset = store.reset() if store is not None and config.reset_state else None
    if store is not None:
        store.put_file(coeffs.sha256, data)
    return Startup({str(coeffs.metadata["method"]): coeffs}, "file", None, reset)


def _take_over(sup: Supervisor, start: Startup, writer: StateWriter | None, signed: bool) -> None:
    """Before the first cycle: the restored state; the events saying what the runtime took
    over, what it discarded and whether signatures are enforced; persistence from now on."""
    if start.restored is not None:
        try:
            sup.restore(start.restored.state, start.restored.files)
        except ValueError as exc:
            raise StateFileError(str(start.restored.path), f"does not fit this runtime: {exc}; start with "
                                                           "--reset-state to discard it") from None
        sup.log_event("restore", start.restored.describe())
    if start.reset is not None:
        sup.log_event("state_reset", start.reset)
    if not signed:
        sup.log_event("warning", UNSIGNED_WARNING)
    if writer is not None:
        sup.set_state_sink(writer.offer)
        writer.offer(sup.state())  # on disk before any change: a crash now restarts on the same


def _started_sha256(sup: Supervisor) -> str:
    """The file driving the first driven loop (the one file, for a single-controller run)."""
    snapshot = sup.snapshot()
    shas = {c["name"]: c["sha256"] for c in snapshot["controllers"]}
    driving = next((loop["controller"] for loop in snapshot["loops"] if loop["controller"]), None)
    return shas[driving] if driving is not None else snapshot["controllers"][0]["sha256"]


def run_runtime(coeffs_path: Path, bus: BusConfig, db, config: RuntimeProcessConfig,
                stop: threading.Event) -> tuple[dict, RuntimeSummary]:
    """The runtime in wall time: CAN I/O, supervisor, Zenoh link, telemetry and, with a state
    directory, its persisted state; returns its report and its summary."""
    start = startup(coeffs_path, db, config)
    first = next(iter(start.controllers.values()))
    n_cycles = int(round(config.minutes * 60.0 / first.Ts)) + 1
    writer = StateWriter(StateStore(config.state_dir)) if config.state_dir is not None else None
    link = None
    if config.zenoh_listen:
        link = LinkOptions(listen=config.zenoh_listen, bench=config.bench,
                           reply_timeout_s=max(5.0, _REPLY_PERIODS / config.rate_hz),
                           durable=writer.wait_durable if writer is not None else None, trusted=config.trusted,
                           settings=config.zenoh)
    driving = [c.name for c in start.restored.state.controllers if c.drives] if start.restored else None
    try:
        try:
            runtime = Runtime(partial(_open_runtime_bus, bus, db, config), db, start.controllers, n_cycles,
                              config.supervisor, active=driving or None, link=link, can_command_key=config.can_key)
        except LinkOpenError as exc:
            raise BusOpenError(str(exc)) from exc
        with runtime:
            served = runtime.link  # closed (and dropped) with the runtime; its counts are read after
            _take_over(runtime.supervisor, start, writer, signed=config.trusted is not None)
            started_sha = _started_sha256(runtime.supervisor)
            epoch = _epoch(config.epoch_ns, config.rendezvous)
            clock = WallClock(time_scale=first.Ts * config.rate_hz, spin_s=config.spin_s, epoch_ns=epoch)
            with _cycle_stream(runtime.log, config.capture_dir):  # on disk as the run goes: SIGKILL loses <= 1 s
                # A python-can-remote server stamps frames on its own host's clock, which may not
                # be this one's: their age is not judged (the E2E counter and timeout still are).
                stats = runtime.run(clock, sync=config.sync,
                                    input_wait_s=0.5 / config.rate_hz if config.sync else 0.0, stop=stop,
                                    judge_age=bus.interface != "remote")
    finally:
        if writer is not None:
            writer.close()  # what the last cycles changed, on disk before the process ends
    log, sup = runtime.log, runtime.supervisor
    files: tuple[Path, ...] = ()
    if config.capture_dir is not None:
        files = tuple(config.capture_dir / name for name in ("cycles.csv", "bus.asc", "bus.log"))
    report = {
        "node": "runtime", "coefficients": start.origin, "coeffs_sha256": started_sha,
        "controllers": sup.snapshot()["controllers"],
        "cycles": stats.cycles, "overruns": stats.overruns, "skipped_deadlines": stats.skipped_deadlines,
        "lateness_p50_s": stats.lateness_p50_s, "lateness_p99_s": stats.lateness_p99_s,
        "lateness_max_s": stats.lateness_max_s, "counters": runtime.io.counters().__dict__,
        "bus_errors": getattr(runtime.bus, "errors", 0), "bus_reconnects": getattr(runtime.bus, "reconnects", 0),
        "events": [e.as_dict() for e in sup.events], "events_dropped": sup.events_dropped,
        "requests_refused": served.refused if served is not None else 0,  # not an allowed operator
        # Events the link never published: its outbox full, a put failed, or added after it closed.
        "events_unpublished": served.events_dropped if served is not None else 0,
        "t": log.view("t").tolist(), "u": log.view("u").tolist(), "mode": log.view("mode").tolist(),
        "y": log.view("y").tolist(), "setpoints": [float(v) if np.isfinite(v) else None for v in sup.setpoints],
        "inputs": list(runtime.io_map.inputs),
    }
    return report, _runtime_summary(runtime, stats, files)


def _runtime_summary(runtime: Runtime, stats: RunStats, files: tuple[Path, ...]) -> RuntimeSummary:
    counters, sup = runtime.io.counters(), runtime.supervisor
    kinds = [event.kind for event in sup.events]
    modes = tuple((runtime.io_map.loop_label(j), LoopMode(int(mode)).name) for j, mode in enumerate(sup.modes))
    return RuntimeSummary(stats.cycles, stats.overruns, stats.skipped_deadlines, stats.lateness_p50_s,
                          stats.lateness_p99_s, stats.lateness_max_s, counters.frames_tx, counters.frames_rx,
                          counters.integrity_errors, kinds.count("fault"), kinds.count("mode"), modes, files)


def _open_runtime_bus(bus: BusConfig, db, config: RuntimeProcessConfig, session: zenoh.Session | None) -> can.BusABC:
    """The runtime's bus once its link is up: plant I/O as one sample per cycle on the link's session
    (``--bus zenoh``) or a reconnecting CAN handle, tapped into the capture files if asked."""
    if bus.interface == "zenoh":
        if session is None:
            raise ValueError("--bus zenoh needs the Zenoh link (--zenoh ENDPOINT)")
        try:
            can_bus = ZenohBus(session, db, config.bench, "Runtime", batch_cycles=True)
        except zenoh.ZError as exc:
            raise BusOpenError(zenoh_failure(exc, config.zenoh_listen)) from exc
    else:
        can_bus = ResilientBus(bus.open)
    if config.capture_dir is not None:
        config.capture_dir.mkdir(parents=True, exist_ok=True)
        can_bus = TappedBus(can_bus, [config.capture_dir / "bus.asc", config.capture_dir / "bus.log"])
    return can_bus


def truth_figures(plant_report: dict, setpoints: dict[str, float]) -> list[dict]:
    """IAE and peak deviation per loop from the plant's own history: every sensor signal the
    runtime holds a setpoint for (``setpoints`` by qualified name)."""
    t = np.array(plant_report["t"])
    y = np.array(plant_report["y"]).reshape(len(t), -1)
    out = []
    for wire in plant_report["sensors"]:
        if setpoints.get(wire["signal"]) is None:
            continue
        name = wire["signal"].split(".", 1)[1]
        fig = loop_figures(name, setpoints[wire["signal"]], t, y[:, wire["output"]] * wire["scale"])
        out.append({"signal": name, "iae": fig.iae, "peak_deviation": fig.max_abs_error, "final_error": fig.final_error})
    return out


def write_report(path: Path | None, report: dict) -> None:
    if path is not None:
        Path(path).write_text(json.dumps(report))


def wait_for_port(host: str, port: int, timeout_s: float) -> bool:
    """True once something accepts TCP connections on host:port."""
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.05)
    return False
