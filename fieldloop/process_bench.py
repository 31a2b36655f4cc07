"""A bench of separate processes on one host: CAN server, plant, runtime; and its drills.

``ProcessBench`` starts a python-can-remote server bound to 127.0.0.1 (when the bench uses the
``remote`` interface), the plant program and the runtime program as children of this process,
each in its own process group, with their output in ``out_dir``. ``stop()`` asks each child to
stop (SIGTERM: they finish the cycle and write their reports), waits, kills what is left, and
checks that no child survives and no port stays bound. Node-loss drills kill (SIGKILL), pause
(SIGSTOP/SIGCONT) and restart children in between.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from fieldloop.child_guard import guarded
from fieldloop.nodes import wait_for_port
from fieldloop.plant import load_plant
from protocol.database import load_database

LOOPBACK = "127.0.0.1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def port_is_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:port (closed connections in TIME_WAIT do not count)."""
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((LOOPBACK, port)) != 0


def spawn_child(out_dir: Path, name: str, argv: list[str]) -> subprocess.Popen:
    """``argv`` as a child in a process group of its own (a drill kills it alone) that dies with
    this process (fieldloop.child_guard), its output in ``out_dir/<name>.log``."""
    with open(out_dir / f"{name}.log", "ab") as log:
        return subprocess.Popen(guarded(argv), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop_child(proc: subprocess.Popen, timeout_s: float) -> None:
    """SIGTERM to the child's group (it finishes its cycle and writes its report), SIGKILL if it
    is still there after ``timeout_s``."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout_s)


@dataclass(frozen=True)
class BenchSpec:
    """What a process bench runs (a bench TOML file parses into this)."""

    coeffs: Path
    minutes: float = 10.0
    rate_hz: float = 20.0
    Ts: float = 6.0
    sync: bool = False
    bench: str = "bench"
    interface: str = "remote"  # remote: start a python-can-remote server; zenoh: plant I/O on Zenoh; socketcan
    channel: str | None = None  # None with remote: ws://127.0.0.1:<free port>
    load_steps: tuple[tuple[float, float], ...] = ((2.0, 30.0),)  # (minute, kpph)
    watchdog_s: float = 30.0
    safe: tuple[str, ...] = ("FiringRate=0.3",)
    zenoh_port: int | None = None  # None: a free one
    state_dir: Path | None = None
    supervisor: Path | None = None
    startup_s: float = 0.3  # wall time from "everyone ready" to loop time 0
    plant_file: Path | None = None  # your own plant (its generated contract) instead of the boiler
    disturbances: tuple[str, ...] = ()  # with plant_file: INPUT:DELTA@MIN load steps on its inputs
    dbc: Path | None = None  # with plant_file: your own DBC ...
    bindings: Path | None = None  # ... and its binding map, for both nodes
    certs: Path | None = None  # bench certificates (fieldloop certs new): the nodes' Zenoh on mutual TLS


@dataclass
class ProcessBench:
    spec: BenchSpec
    out_dir: Path
    children: dict[str, subprocess.Popen] = field(default_factory=dict)
    ports: list[int] = field(default_factory=list)

    def __post_init__(self):
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.zenoh_port = self.spec.zenoh_port or free_port()
        self.can_port = None
        self.channel = self.spec.channel
        if self.spec.interface == "remote" and self.channel is None:
            self.can_port = free_port()
            self.channel = f"ws://{LOOPBACK}:{self.can_port}/"
        if self.spec.interface == "zenoh":
            self.channel = self.zenoh_endpoint  # the plant connects to the runtime
        self.ports = [p for p in (self.zenoh_port, self.can_port) if p]
        self.epoch_ns = None
        self.rendezvous = self.out_dir / "rendezvous"

    # --- children ---------------------------------------------------------------------------

    def start(self) -> None:
        """Server first; then plant and runtime, which say when they are set up; then the
        shared epoch, a moment ahead, so neither starts late."""
        if self.spec.certs is not None:
            self._check_certs()
        if self.can_port:
            self.start_server()
        self.rendezvous = self.out_dir / "rendezvous"
        self.rendezvous.mkdir(exist_ok=True)
        for f in self.rendezvous.iterdir():
            f.unlink()
        self.start_plant()
        self.start_runtime()
        deadline = time.monotonic() + 60.0
        while not all((self.rendezvous / f"{n}.ready").exists() for n in ("plant", "runtime")):
            if time.monotonic() > deadline or any(self.children[n].poll() is not None for n in ("plant", "runtime")):
                raise RuntimeError(f"the bench did not come up; see {self.out_dir}/*.log")
            time.sleep(0.01)
        self.epoch_ns = time.monotonic_ns() + int(self.spec.startup_s * 1e9)
        (self.rendezvous / "epoch.tmp").write_text(str(self.epoch_ns))
        os.replace(self.rendezvous / "epoch.tmp", self.rendezvous / "epoch")

    def start_server(self) -> None:
        """python-can-remote's server on 127.0.0.1 only, serving a virtual channel."""
        self._spawn("server", [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", f"{self.spec.bench}-can",
                               "-H", LOOPBACK, "-p", str(self.can_port), "-v"])
        if not wait_for_port(LOOPBACK, self.can_port, 10.0):
            raise RuntimeError(f"the CAN server did not start on {LOOPBACK}:{self.can_port}")

    def start_plant(self, start_minute: float = 0.0) -> None:
        s = self.spec
        model = ["--plant-file", str(s.plant_file), *self._contract_args()] if s.plant_file else ["boiler_header"]
        args = ["plant", *model, *self._bus_args(), "--ts", str(s.Ts), "--watchdog", str(s.watchdog_s),
                "--report", str(self.out_dir / "plant.json"), "--start-minute", str(start_minute),
                "--zenoh-connect", self.zenoh_endpoint, "--bench", s.bench, *self._certs_args()]
        for minute, kpph in s.load_steps:
            args += ["--load-step", f"{minute}:{kpph}"]
        for spec in s.disturbances:
            args += ["--disturbance", spec]
        for safe in s.safe:
            args += ["--safe", safe]
        self._spawn("plant", self._fieldloop(args))

    def start_runtime(self) -> None:
        s = self.spec
        args = ["run", str(s.coeffs), *self._bus_args(), "--zenoh", self.zenoh_endpoint,
                "--bench", s.bench, "--report", str(self.out_dir / "runtime.json"),
                "--capture-dir", str(self.out_dir), *self._certs_args()]
        if s.state_dir:
            args += ["--state-dir", str(s.state_dir)]
        if s.supervisor:
            args += ["--supervisor", str(s.supervisor)]
        if s.plant_file:
            args += ["--plant-file", str(s.plant_file), *self._contract_args()]
        self._spawn("runtime", self._fieldloop(args))

    @property
    def zenoh_endpoint(self) -> str:
        """The runtime's Zenoh endpoint (TLS with certificates)."""
        return f"{'tls' if self.spec.certs else 'tcp'}/{LOOPBACK}:{self.zenoh_port}"

    def _check_certs(self) -> None:
        """Each child's identity judged here first (as its session will judge it: missing,
        exposed or replaceable files), so a refusal is one line, not a child that did not come up."""
        from runtime.zenoh_link import ZenohConfigError, ZenohSettings  # only a bench on certificates needs Zenoh here

        for role in ("plant", "runtime"):
            try:
                ZenohSettings(certs=self.spec.certs).config(role, listen=[self.zenoh_endpoint])
            except ZenohConfigError as exc:
                raise RuntimeError(f"the {role}'s identity: {exc}") from None

    def _certs_args(self) -> list[str]:
        return ["--certs", str(self.spec.certs)] if self.spec.certs else []

    def _contract_args(self) -> list[str]:
        """A user DBC and its binding map, when the bench has them (both nodes take them)."""
        s = self.spec
        return ["--dbc", str(s.dbc), "--bindings", str(s.bindings)] if s.dbc and s.bindings else []

    def _bus_args(self) -> list[str]:
        s = self.spec
        args = ["--bus", s.interface, "--channel", self.channel, "--rate", str(s.rate_hz), "--minutes", str(s.minutes)]
        if s.sync:
            args.append("--sync")
        if self.epoch_ns is not None:  # a restarted node joins the running timeline
            args += ["--epoch-ns", str(self.epoch_ns)]
        else:
            args += ["--rendezvous", str(self.rendezvous)]
        return args

    def _fieldloop(self, args: list[str]) -> list[str]:
        return [sys.executable, "-m", "fieldloop_cli.main", *args]

    def _spawn(self, name: str, argv: list[str]) -> None:
        self.children[name] = spawn_child(self.out_dir, name, argv)

    # --- drills -----------------------------------------------------------------------------

    def kill(self, name: str) -> None:
        """SIGKILL: the node dies without a word (no report, no clean shutdown)."""
        proc = self.children[name]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10.0)

    def pause(self, name: str, seconds: float) -> None:
        proc = self.children[name]
        os.killpg(proc.pid, signal.SIGSTOP)
        time.sleep(seconds)
        os.killpg(proc.pid, signal.SIGCONT)

    def loop_time(self) -> float:
        """Loop (plant) seconds since the shared epoch."""
        return (time.monotonic_ns() - self.epoch_ns) * 1e-9 * self.spec.Ts * self.spec.rate_hz

    # --- shutdown ---------------------------------------------------------------------------

    def wait(self, name: str, timeout_s: float) -> int | None:
        try:
            return self.children[name].wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = 10.0) -> dict:
        """Stop every child (runtime first, server last); returns what was left behind."""
        for name in ("runtime", "plant", "server"):
            if name in self.children:
                stop_child(self.children[name], timeout_s)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not all(port_is_free(p) for p in self.ports):
            time.sleep(0.05)
        return {
            "alive_children": [n for n, p in self.children.items() if p.poll() is None],
            "bound_ports": [p for p in self.ports if not port_is_free(p)],
        }

    def report(self, name: str) -> dict | None:
        path = self.out_dir / f"{name}.json"
        return json.loads(path.read_text()) if path.exists() else None


def run_process_bench(spec: BenchSpec, out_dir: Path) -> dict:
    """Start the bench, let the runtime run its minutes, stop everything, one report."""
    from fieldloop.nodes import truth_figures

    bench = ProcessBench(spec, out_dir)
    try:
        bench.start()
        wall = spec.startup_s + spec.minutes * 60.0 / (spec.Ts * spec.rate_hz) + 60.0
        code = bench.wait("runtime", wall)
    finally:
        leftovers = bench.stop()
    runtime, plant = bench.report("runtime"), bench.report("plant")
    report = {"runtime_exit": code, "cleanup": leftovers, "bench": spec.bench, "channel": bench.channel,
              "zenoh": bench.zenoh_endpoint}
    if runtime:
        report.update({k: runtime[k] for k in ("cycles", "overruns", "skipped_deadlines", "lateness_p50_s",
                                               "lateness_p99_s", "lateness_max_s", "coeffs_sha256", "counters",
                                               "events")})
    if runtime and plant:
        sp = dict(zip(runtime["inputs"], runtime["setpoints"]))
        units = _units(spec)
        qualified = {k.split(".", 1)[1]: k for k in sp}
        report["loops"] = [dict(l, setpoint=sp[qualified[l["signal"]]], unit=units.get(qualified[l["signal"]], ""))
                           for l in truth_figures(plant, sp)]
        report["plant_watchdog_trips"] = plant["watchdog_trips"]
    return report


def _units(spec: BenchSpec) -> dict[str, str]:
    """The DBC unit of every signal the bench's runtime reads, by qualified name."""
    if spec.plant_file is not None:
        db = load_plant(spec.plant_file, spec.dbc, spec.bindings).db
    else:
        db = load_database(spec.dbc)
    return {f"{m.name}.{sig.name}": sig.unit or "" for m in db.messages for sig in m.signals}
