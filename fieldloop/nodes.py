"""The plant and the runtime as long-running programs (``fieldloop plant``, ``fieldloop run``).

Each runs in wall time on its own bus handle (python-can: ``virtual`` in one process,
``remote`` across processes through a python-can-remote server, ``socketcan`` on a host with
``vcan0``/``can0``), stops cleanly on SIGTERM/SIGINT at a cycle boundary, and writes a JSON
report. Clocks share ``epoch_ns`` (``time.monotonic_ns()`` is one clock for every process of a
host) so the plant can sample half a period before each runtime deadline; across hosts each
side runs on its own epoch (free-running) or the runtime paces the plant (SYNC).

Both return their report and a frozen summary (:class:`RuntimeSummary`,
:class:`PlantSummary`) that the command line prints at exit.
"""

from __future__ import annotations

import json
import os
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
from protocol.coefficients import CoefficientError, load_coefficients
from runtime.bus import ResilientBus
from runtime.clock import WallClock
from runtime.config import SupervisorConfig
from runtime.executor import RunStats
from runtime.modes import LoopMode
from runtime.runtime import LinkOpenError, LinkOptions, Runtime
from runtime.zenoh_bus import ZenohBus
from runtime.zenoh_link import EndpointError, peer_config, zenoh_failure
from fieldloop.plant import Plant
from simplant.described import described_node
from simplant.node import LoadStep, PlantNode, Scenario
from simplant.plant_node import PlantBusNode
from simplant.plant_scenario import InputStep, PlantScenario

ACTIVE_FILE = "active.json"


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
    plant: Plant | None = None  # a described plant instead of the boiler (its DBC is the bus's)
    input_steps: tuple[InputStep, ...] = ()  # a described plant's load steps on its inputs


@dataclass(frozen=True)
class RuntimeProcessConfig:
    rate_hz: float = 20.0
    minutes: float = 60.0
    sync: bool = False
    zenoh_listen: tuple[str, ...] = ()
    bench: str = "default"
    state_dir: Path | None = None  # last deployed file, for a restart
    capture_dir: Path | None = None  # bus.asc, bus.log and cycles.csv of the run
    epoch_ns: int | None = None
    supervisor: SupervisorConfig = SupervisorConfig()
    spin_s: float = 0.0
    rendezvous: Rendezvous | None = None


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
    if bus.interface == "zenoh":  # plant I/O as signal samples; channel: the runtime's endpoint
        session, can_bus = _plant_zenoh_bus(bus.channel, db, config.bench)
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


def _plant_zenoh_bus(endpoint: str, db, bench: str) -> tuple[zenoh.Session, ZenohBus]:
    """The plant's I/O over Zenoh, connected to the runtime at ``endpoint``."""
    try:
        session = zenoh.open(peer_config(connect=[endpoint]))
    except (zenoh.ZError, EndpointError) as exc:
        raise BusOpenError(zenoh_failure(exc, [endpoint])) from exc
    try:
        return session, ZenohBus(session, db, bench, "Plant")
    except BaseException as exc:
        session.close()  # a half-built bus leaves nothing open
        if isinstance(exc, zenoh.ZError):
            raise BusOpenError(zenoh_failure(exc, [endpoint])) from exc
        raise


def _plant_summary(plant: PlantBusNode, start_s: float) -> PlantSummary:
    counters = plant.counters()
    begun = sum(1 for window in plant.faults.windows if window.start_s <= plant.t)
    return PlantSummary(len(plant.history_t), counters.frames_tx, counters.frames_rx, begun,
                        counters.frames_corrupted, plant.watchdog_trips, start_s, plant.t)


def _plant_report(plant: PlantBusNode, can_bus) -> dict:
    return {
        "node": "plant", "t": plant.history_t, "y": np.array(plant.history_y).tolist(),
        "sensors": [{"signal": w.signal, "output": w.output, "scale": w.scale} for w in plant.wiring.sensors],
        "u": np.array(plant.history_u).tolist(), "watchdog_trips": plant.watchdog_trips,
        "bus_errors": getattr(can_bus, "errors", 0), "bus_reconnects": getattr(can_bus, "reconnects", 0),
        "counters": plant.counters().__dict__,
    }


def initial_coefficients(path: Path, db, state_dir: Path | None):
    """The last deployed file if the state directory holds a valid one, else ``path``."""
    if state_dir is not None and (state_dir / ACTIVE_FILE).exists():
        try:
            return load_coefficients(state_dir / ACTIVE_FILE, db=db), "state"
        except CoefficientError:
            pass  # a damaged state file never stops a restart: fall back to the given file
    return load_coefficients(path, db=db), "file"


def persist_deployment(state_dir: Path, data: bytes) -> None:
    """Write the deployed file atomically: a crash leaves the old file or the new one."""
    state_dir.mkdir(parents=True, exist_ok=True)
    tmp = state_dir / (ACTIVE_FILE + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, state_dir / ACTIVE_FILE)


def run_runtime(coeffs_path: Path, bus: BusConfig, db, config: RuntimeProcessConfig,
                stop: threading.Event) -> tuple[dict, RuntimeSummary]:
    """The runtime in wall time: CAN I/O, supervisor, Zenoh link and telemetry; returns its
    report and its summary."""
    coeffs, origin = initial_coefficients(coeffs_path, db, config.state_dir)
    n_cycles = int(round(config.minutes * 60.0 / coeffs.Ts)) + 1
    link = None
    if config.zenoh_listen:
        persist = partial(persist_deployment, config.state_dir) if config.state_dir else None
        link = LinkOptions(listen=config.zenoh_listen, bench=config.bench, on_accepted=persist)
    try:
        runtime = Runtime(partial(_open_runtime_bus, bus, db, config), db, {str(coeffs.metadata["method"]): coeffs},
                          n_cycles, config.supervisor, link=link)
    except LinkOpenError as exc:
        raise BusOpenError(str(exc)) from exc
    with runtime:
        epoch = _epoch(config.epoch_ns, config.rendezvous)
        clock = WallClock(time_scale=coeffs.Ts * config.rate_hz, spin_s=config.spin_s, epoch_ns=epoch)
        stats = runtime.run(clock, sync=config.sync, input_wait_s=0.5 / config.rate_hz if config.sync else 0.0,
                            stop=stop)
    log, sup = runtime.log, runtime.supervisor
    files: tuple[Path, ...] = ()
    if config.capture_dir is not None:
        log.write_csv(config.capture_dir / "cycles.csv")
        files = tuple(config.capture_dir / name for name in ("cycles.csv", "bus.asc", "bus.log"))
    report = {
        "node": "runtime", "coefficients": origin, "coeffs_sha256": coeffs.sha256,
        "cycles": stats.cycles, "overruns": stats.overruns, "skipped_deadlines": stats.skipped_deadlines,
        "lateness_p50_s": stats.lateness_p50_s, "lateness_p99_s": stats.lateness_p99_s,
        "lateness_max_s": stats.lateness_max_s, "counters": runtime.io.counters().__dict__,
        "bus_errors": getattr(runtime.bus, "errors", 0), "bus_reconnects": getattr(runtime.bus, "reconnects", 0),
        "events": [e.as_dict() for e in sup.events],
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
    """The runtime's bus once its link is up: plant I/O as signal samples on the link's session
    (``--bus zenoh``) or a reconnecting CAN handle, tapped into the capture files if asked."""
    if bus.interface == "zenoh":
        if session is None:
            raise ValueError("--bus zenoh needs the Zenoh link (--zenoh ENDPOINT)")
        try:
            can_bus = ZenohBus(session, db, config.bench, "Runtime")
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
