"""The fleet scenario: many boilers as several plant and runtime processes on one host, on Zenoh.

``run_fleet(100, 4)`` runs 100 boilers (300 loops) of the main job (the boiler and header
plant, the PI baseline, the 30 kpph load step at minute 10): a Zenoh router process, ``runtimes``
runtime processes, each owning a contiguous block of boilers and every loop of them, and
``plant_processes`` plant processes (default: as many), boiler ``i`` in plant process
``i mod plant_processes``, so every plant process serves boilers of every runtime. The nodes
are Zenoh clients of the router (fieldloop.fleet_node: why a router, and why lock-step).

Every boiler's figures are compared with one boiler run in this process (the main job, virtual
time) over the same minutes: lock-step reproduces its sequence, so they agree to
:data:`TOLERANCE` (relative), and in practice exactly. ``kill_runtime=r`` SIGKILLs runtime
process ``r`` ``kill_after_s`` wall seconds into the run (give ``rate_hz`` so the run lasts
that long): the other boilers' figures must not move, and the killed runtime's boilers must
end on their plant watchdog's safe values.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.fleet_spec import LoopSpec, NodeSpec
from fieldloop.hil import BusConfig, LoopFigures
from fieldloop.nodes import wait_for_port
from fieldloop.process_bench import LOOPBACK, free_port, port_is_free, spawn_child, stop_child
from fieldloop.shipped import shipped
from protocol.coefficients import load_coefficients
from protocol.database import load_database
from protocol.strict_json import read_bounded

MAX_REPORT_BYTES = 16 * 1024 * 1024  # a plant process reports about 0.5 KiB per boiler
TOLERANCE = 1e-9  # relative, per loop figure: what "the same figures as one boiler" allows
FLEET = "fleet"


@dataclass(frozen=True)
class BoilerResult:
    """One boiler of the fleet: who ran it, its figures (from the plant's true outputs, as the
    main job's), and how its run ended. ``runtime_cycles`` is None when its runtime died."""

    boiler: int
    runtime: int
    plant_process: int
    loops: tuple[LoopFigures, ...]
    watchdog_trips: int
    exchanges: int  # plant exchanges (sensor frames sent), one per runtime cycle
    unanswered: int  # plant exchanges its runtime never answered
    final_u: tuple[tuple[str, float], ...]  # (actuator, applied position) at the end
    runtime_cycles: int | None
    integrity_errors: int  # frames refused by the E2E checks, plant and runtime side


@dataclass(frozen=True)
class FleetReport:
    boilers: int
    runtimes: int
    plant_processes: int
    minutes: float  # plant time per boiler
    reference: tuple[LoopFigures, ...]  # one boiler, in this process, virtual time
    results: tuple[BoilerResult, ...]
    killed_runtime: int | None
    wall_time_s: float  # from the shared start to the last plant's end
    leftover_children: tuple[str, ...]  # processes still alive after the run (none expected)
    leftover_ports: tuple[int, ...]  # ports still bound after the run (none expected)

    @property
    def untouched(self) -> tuple[BoilerResult, ...]:
        """The boilers whose runtime was not killed."""
        return tuple(r for r in self.results if r.runtime != self.killed_runtime)

    @property
    def orphaned(self) -> tuple[BoilerResult, ...]:
        """The boilers of the killed runtime."""
        return tuple(r for r in self.results if r.runtime == self.killed_runtime)

    def max_relative_deviation(self) -> float:
        """Largest |figure - reference| / |reference| over the untouched boilers' loops (IAE,
        max |e|, final e)."""
        return max((_deviation(r, self.reference) for r in self.untouched), default=0.0)


def run_fleet(boilers: int, runtimes: int, minutes: float = 60.0, plant_processes: int | None = None,
              out_dir: Path = Path("hil-out") / "fleet", coeffs: Path | None = None, rate_hz: float | None = None,
              kill_runtime: int | None = None, kill_after_s: float = 1.0, load_step: tuple[float, float] = (10.0, 30.0),
              timeout_s: float = 3600.0) -> FleetReport:
    """Run the fleet (module docstring) and report it; ``out_dir`` holds each process's spec,
    log and report. ``rate_hz``: at most this many exchanges per wall second per boiler (None:
    as fast as the host goes). ``timeout_s``: wall time the plants get to finish."""
    plant_processes = runtimes if plant_processes is None else plant_processes
    if not 1 <= runtimes <= boilers or not 1 <= plant_processes <= boilers:
        raise ValueError(f"need 1..{boilers} runtimes and plant processes, got {runtimes} and {plant_processes}")
    if kill_runtime is not None and not 0 <= kill_runtime < runtimes:
        raise ValueError(f"kill_runtime must be 0..{runtimes - 1}, got {kill_runtime}")
    coeffs = Path(coeffs) if coeffs is not None else shipped("examples/boiler_pi.json")
    db = load_database()
    coefficients = load_coefficients(coeffs, db=db)
    minute, kpph = load_step
    reference, _ = run_hil(coefficients, db, BusConfig("virtual", f"fleet-reference-{os.getpid()}"),
                           HilConfig(minutes=minutes, load_step_kpph=kpph, load_step_minute=minute))
    loops = tuple(LoopSpec(b.name, b.signal, f.setpoint) for b, f in zip(coefficients.inputs, reference.loops))
    owner = [i * runtimes // boilers for i in range(boilers)]
    fleet = _Fleet(Path(out_dir), free_port())
    try:
        fleet.start_router()
        for r in range(runtimes):
            fleet.start("runtime", r, boilers=tuple((i, r) for i in range(boilers) if owner[i] == r),
                        minutes=minutes, Ts=coefficients.Ts, coefficients=str(coeffs.resolve()))
        for p in range(plant_processes):
            fleet.start("plant", p, boilers=tuple((i, owner[i]) for i in range(boilers) if i % plant_processes == p),
                        minutes=minutes, Ts=coefficients.Ts, loops=loops, load_step=(minute, kpph), rate_hz=rate_hz)
        start = fleet.go()
        if kill_runtime is not None:
            time.sleep(kill_after_s)
            fleet.kill(f"runtime{kill_runtime}")
        fleet.wait([f"plant{p}" for p in range(plant_processes)], timeout_s)
        wall = time.monotonic() - start
        fleet.wait([f"runtime{r}" for r in range(runtimes) if r != kill_runtime], 60.0)
    finally:
        leftovers = fleet.stop()
    results = _results(fleet, runtimes, plant_processes, kill_runtime)
    return FleetReport(boilers, runtimes, plant_processes, minutes, tuple(reference.loops), results, kill_runtime,
                       wall, *leftovers)


class _Fleet:
    """The fleet's children: specs, logs and reports in ``out_dir``, one router port."""

    def __init__(self, out_dir: Path, port: int):
        self.out_dir, self.port = out_dir, port
        self.endpoint = f"tcp/{LOOPBACK}:{port}"
        self.rendezvous = out_dir / "rendezvous"
        self.rendezvous.mkdir(parents=True, exist_ok=True)
        for stale in (*self.rendezvous.iterdir(), *out_dir.glob("*.json")):
            stale.unlink()
        self.children: dict[str, subprocess.Popen] = {}

    def start_router(self) -> None:
        self.start("router", 0)
        if not wait_for_port(LOOPBACK, self.port, 30.0):
            raise RuntimeError(f"the fleet's Zenoh router did not start; see {self.out_dir}/router0.log")

    def start(self, role: str, index: int, **fields) -> None:
        name = f"{role}{index}"
        spec = NodeSpec(role=role, index=index, fleet=FLEET, router=self.endpoint,
                        report=str(self.out_dir / f"{name}.report.json"),
                        ready=str(self.rendezvous / f"{name}.ready"), epoch=str(self.rendezvous / "epoch"), **fields)
        path = self.out_dir / f"{name}.spec.json"
        spec.write(path)
        self.children[name] = spawn_child(self.out_dir, name, [sys.executable, "-m", "fieldloop.fleet_node", str(path)])

    def go(self) -> float:
        """Once every child is set up, the shared epoch (now): returns it (time.monotonic)."""
        deadline = time.monotonic() + 180.0
        while not all((self.rendezvous / f"{name}.ready").exists() for name in self.children):
            failed = [name for name, proc in self.children.items() if proc.poll() is not None]
            if failed or time.monotonic() > deadline:
                raise RuntimeError(f"the fleet did not come up ({', '.join(failed) or 'timeout'}); "
                                   f"see {self.out_dir}/*.log")
            time.sleep(0.02)
        (self.rendezvous / "epoch.tmp").write_text(str(time.monotonic_ns()))
        os.replace(self.rendezvous / "epoch.tmp", self.rendezvous / "epoch")
        return time.monotonic()

    def kill(self, name: str) -> None:
        proc = self.children[name]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10.0)

    def wait(self, names: list[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for name in names:
            try:
                code = self.children[name].wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                raise RuntimeError(f"{name} did not finish within {timeout_s} s; "
                                   f"see {self.out_dir}/{name}.log") from None
            if code != 0:
                raise RuntimeError(f"{name} exited with {code}; see {self.out_dir}/{name}.log")

    def stop(self) -> tuple[tuple[str, ...], tuple[int, ...]]:
        """Stop every child still running (runtimes and plants first, the router last); what is
        left behind: children alive, the router's port bound."""
        for name in sorted(self.children, key=lambda n: n.startswith("router")):
            stop_child(self.children[name], 10.0)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not port_is_free(self.port):
            time.sleep(0.05)
        alive = tuple(name for name, proc in self.children.items() if proc.poll() is None)
        return alive, (() if port_is_free(self.port) else (self.port,))

    def report(self, name: str) -> dict | None:
        """A child's report (bounded before it is parsed), or None if it wrote none."""
        path = self.out_dir / f"{name}.report.json"
        return json.loads(read_bounded(path, MAX_REPORT_BYTES)) if path.exists() else None


def _results(fleet: _Fleet, runtimes: int, plant_processes: int, killed: int | None) -> tuple[BoilerResult, ...]:
    cycles = {}
    for r in range(runtimes):
        report = fleet.report(f"runtime{r}") if r != killed else None
        for row in (report or {}).get("boilers", []):
            cycles[row["boiler"]] = row
    results = []
    for p in range(plant_processes):
        report = fleet.report(f"plant{p}")
        if report is None:
            raise RuntimeError(f"plant{p} wrote no report; see {fleet.out_dir}/plant{p}.log")
        for row in report["boilers"]:
            rt = cycles.get(row["boiler"])
            results.append(BoilerResult(
                boiler=row["boiler"], runtime=row["runtime"], plant_process=p,
                loops=tuple(LoopFigures(**loop) for loop in row["loops"]), watchdog_trips=row["watchdog_trips"],
                exchanges=row["exchanges"], unanswered=row["unanswered"],
                final_u=tuple(zip(row["actuators"], row["final_u"])),
                runtime_cycles=rt["cycles"] if rt else None,
                integrity_errors=row["integrity_errors"] + (rt["integrity_errors"] if rt else 0)))
    return tuple(sorted(results, key=lambda r: r.boiler))


def format_fleet_table(report: FleetReport) -> str:
    """The fleet's figures per loop against one boiler's, then how the processes fared."""
    untouched = report.untouched
    lines = [f"fleet: {report.boilers} boilers ({report.boilers * len(report.reference)} loops), "
             f"{report.runtimes} runtime processes, {report.plant_processes} plant processes, one Zenoh router; "
             f"lock-stepped, {report.minutes:g} min of plant time each",
             "",
             f"{'loop':20s} {'one boiler IAE':>14s} {'fleet min':>12s} {'fleet max':>12s} {'max rel. dev.':>14s}"]
    for j, ref in enumerate(report.reference):
        iae = [r.loops[j].iae for r in untouched]
        dev = max((abs(v - ref.iae) / max(abs(ref.iae), 1e-300) for v in iae), default=0.0)
        lines.append(f"{ref.name:20s} {ref.iae:14.5g} {min(iae, default=float('nan')):12.5g} "
                     f"{max(iae, default=float('nan')):12.5g} {dev:14.1e}")
    same = sum(1 for r in untouched if _deviation(r, report.reference) <= TOLERANCE)
    lines += ["", f"boilers with one boiler's figures (relative {TOLERANCE:g}, IAE, max |e|, final e): "
                  f"{same} of {len(untouched)}"]
    if report.killed_runtime is not None:
        orphans = report.orphaned
        tripped = sum(1 for r in orphans if r.watchdog_trips > 0)
        final = sorted({f"{name} {value:g}" for r in orphans for name, value in r.final_u})
        lines.append(f"runtime {report.killed_runtime} killed: {tripped} of its {len(orphans)} boilers' watchdogs "
                     f"tripped; their actuators end at {', '.join(final)}")
    exchanges = sum(r.exchanges for r in report.results)
    lines.append(f"wall time {report.wall_time_s:.1f} s   ({exchanges / max(report.wall_time_s, 1e-9):.0f} "
                 f"boiler cycles per wall second)")
    if report.leftover_children or report.leftover_ports:
        lines.append(f"left behind: {', '.join(report.leftover_children) or 'no process'}, "
                     f"ports {list(report.leftover_ports)}")
    return "\n".join(lines)


def _deviation(result: BoilerResult, reference: tuple[LoopFigures, ...]) -> float:
    """Largest relative difference of one boiler's figures (IAE, max |e|, final e) from the reference's."""
    return max((abs(a - b) / max(abs(b), 1e-300)
                for fig, ref in zip(result.loops, reference)
                for a, b in ((fig.iae, ref.iae), (fig.max_abs_error, ref.max_abs_error),
                             (fig.final_error, ref.final_error))), default=0.0)
