"""Node-loss drills on a process bench, in wall time: kill, pause, restart, lose the bus.

Each drill runs a :class:`~fieldloop.process_bench.ProcessBench`, does its damage at a given
plant time, and reads the runtime's report: the cycle the runtime noticed (its first fault
event after the damage), how many cycles loops spent in FALLBACK, how far the outputs moved
while they were held, and whether every loop was back in AUTO at the end. The plant's report
says whether its actuator watchdog tripped. Wall-time figures depend on the machine: the
tests give them generous bounds, stated next to each.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fieldloop.process_bench import BenchSpec, ProcessBench

_FALLBACK, _AUTO = 3, 2


@dataclass(frozen=True)
class NodeDrillReport:
    drill: str
    damage_cycle: int
    detected_cycle: int | None
    detection_latency_cycles: int | None
    detected_as: str | None
    fallback_cycles: int
    max_held_output_change: float  # |u - u(before damage)| / (u_max - u_min) in FALLBACK, worst loop
    all_auto_at_end: bool
    plant_watchdog_trips: int | None
    runtime_started_from: str | None  # "file" or "state" (the last deployed file)
    cleanup: dict
    runtime_cycles: int | None

    def as_dict(self) -> dict:
        return asdict(self)


def _wait_loop_time(bench: ProcessBench, t: float) -> None:
    while bench.loop_time() < t:
        time.sleep(0.005)


def _analyse(name: str, bench: ProcessBench, damage_t: float, cleanup: dict) -> NodeDrillReport:
    runtime, plant = bench.report("runtime"), bench.report("plant")
    Ts = bench.spec.Ts
    k_damage = math.ceil(damage_t / Ts)
    if runtime is None:
        return NodeDrillReport(name, k_damage, None, None, None, 0, math.nan, False,
                               plant["watchdog_trips"] if plant else None, None, cleanup, None)
    ks = np.rint(np.array(runtime["t"]) / Ts).astype(int)
    modes = np.array(runtime["mode"])
    u = np.array(runtime["u"])
    first = next((e for e in runtime["events"] if e["kind"] == "fault" and e["cycle"] >= k_damage), None)
    fallback = np.any(modes == _FALLBACK, axis=1)
    before = np.flatnonzero(ks < k_damage)
    change = 0.0
    if before.size and fallback.any():
        ref = u[before[-1]]
        limits = json.loads(Path(bench.spec.coeffs).read_text())["limits"]
        span = np.array(limits["u_max"]) - np.array(limits["u_min"])
        change = float(np.max(np.abs(u[fallback] - ref) / span))
    return NodeDrillReport(
        drill=name, damage_cycle=k_damage,
        detected_cycle=None if first is None else first["cycle"],
        detection_latency_cycles=None if first is None else first["cycle"] - k_damage,
        detected_as=None if first is None else first["detail"],
        fallback_cycles=int(fallback.sum()), max_held_output_change=change,
        all_auto_at_end=bool(modes.size and np.all(modes[-1] == _AUTO)),
        plant_watchdog_trips=plant["watchdog_trips"] if plant else None,
        runtime_started_from=runtime.get("coefficients"), cleanup=cleanup, runtime_cycles=runtime["cycles"],
    )


def _finish(bench: ProcessBench) -> dict:
    wall = bench.spec.minutes * 60.0 / (bench.spec.Ts * bench.spec.rate_hz)
    bench.wait("runtime", wall + 60.0)
    return bench.stop()


def _run(name: str, spec: BenchSpec, out_dir: Path, at_min: float, damage, prepare=None) -> NodeDrillReport:
    """Start the bench, ``prepare(bench)``, wait for ``at_min``, ``damage(bench)``, let the run
    finish, stop everything (also on failure) and analyse."""
    bench = ProcessBench(spec, out_dir)
    try:
        bench.start()
        if prepare is not None:
            prepare(bench)
        _wait_loop_time(bench, 60.0 * at_min)
        damaged_at = bench.loop_time()
        damage(bench)
        cleanup = _finish(bench)
    except BaseException:
        bench.stop()
        raise
    return _analyse(name, bench, damaged_at, cleanup)


def kill_plant(spec: BenchSpec, out_dir: Path, at_min: float) -> NodeDrillReport:
    """SIGKILL the plant at ``at_min`` and start a new one at once (it resumes the timeline)."""
    def damage(bench):
        bench.kill("plant")
        bench.start_plant(start_minute=bench.loop_time() / 60.0)

    return _run("kill plant, restart it", spec, out_dir, at_min, damage)


def pause_plant(spec: BenchSpec, out_dir: Path, at_min: float, seconds: float) -> NodeDrillReport:
    """SIGSTOP the plant for ``seconds`` of wall time, then SIGCONT."""
    return _run(f"pause plant {seconds:g} s", spec, out_dir, at_min, lambda bench: bench.pause("plant", seconds))


def stop_bus_server(spec: BenchSpec, out_dir: Path, at_min: float, seconds: float) -> NodeDrillReport:
    """Kill the CAN server, start it again on the same port after ``seconds``."""
    def damage(bench):
        bench.kill("server")
        time.sleep(seconds)
        bench.start_server()

    return _run("stop the bus server", spec, out_dir, at_min, damage)


def kill_runtime(spec: BenchSpec, out_dir: Path, at_min: float, deploy: Path) -> NodeDrillReport:
    """Deploy ``deploy`` over Zenoh, SIGKILL the runtime at ``at_min``, start it again: it
    must come back on the deployed file (kept atomically in the state directory)."""
    from fieldloop.remote import RuntimeClient

    def prepare(bench):
        with RuntimeClient(spec.bench, connect=[f"tcp/127.0.0.1:{bench.zenoh_port}"], timeout_s=10.0) as client:
            answer = client.deploy(deploy)
        if not answer.get("accepted"):
            raise RuntimeError(f"deployment refused: {answer}")

    def damage(bench):
        bench.kill("runtime")
        bench.start_runtime()

    return _run("kill runtime, restart it", spec, out_dir, at_min, damage, prepare)
