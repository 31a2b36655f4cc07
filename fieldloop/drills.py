"""Failure drills: a drill file (fieldloop.drill_file) run on its plant in virtual time, and
its report: every check with what it measured, against what bound, decided when.

Commands and deployments act at the first cycle boundary at or after their time; a fault is
visible on the bus from the first plant exchange at or after its start, which is the cycle
detection latencies are counted from. ``max_deviation`` and ``final_error`` are judged on the
plant's true outputs (not on what the runtime received, which a dead transmitter would
freeze), in the signal's DBC unit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fieldloop.drill_file import Drill, DrillError, TimedAction
from fieldloop.hil import BusConfig, loop_figures
from fieldloop.report_model import Check
from protocol.coefficients import CoefficientError, load_coefficients
from protocol.database import resolve_signal
from runtime.clock import VirtualClock
from runtime.kernels import make_kernel
from runtime.modes import LoopMode
from runtime.record import CycleLog
from runtime.runtime import Runtime
from runtime.supervisor import Deployment, Supervisor
from simplant.described import described_node
from simplant.node import PlantNode, Scenario
from simplant.plant_node import PlantBusNode
from simplant.plant_scenario import PlantScenario


@dataclass(frozen=True)
class DrillReport:
    name: str
    passed: bool
    checks: list[Check]
    events: list[dict]  # {"cycle", "t_s", "kind", "loop", "detail"}; kind "inject" for the faults
    detection_latency_cycles: list[dict]
    loops: list[dict]  # per measured signal: setpoint, unit, iae, peak_deviation (at peak_at_s), final_error
    cycles: int
    Ts: float

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class DrillRun:
    """Everything a drill produced, for the report, the plots and tests."""

    drill: Drill
    supervisor: Supervisor
    log: CycleLog
    plant: PlantBusNode
    db: object = None  # the DBC the run was on
    results: list = field(default_factory=list)  # (cycle, action, Result or rejection text)


def run_drill(drill: Drill, db, bus: BusConfig | None = None, tracking: bool = True,
              on_cycle: Callable[[int], None] | None = None) -> DrillRun:
    """Run ``drill`` in virtual time over a python-can bus (virtual by default); ``db`` is the
    boiler's DBC (a drill on your own plant runs on that plant's). ``on_cycle(k)``: called
    before cycle ``k`` (e.g. to sample memory)."""
    bus = bus or BusConfig("virtual", f"drill-{id(drill)}")
    if drill.plant is not None:
        db = drill.plant.db
    controllers = drill.coefficients or _load(drill, db)
    n_cycles = int(round(drill.minutes * 60.0 / next(iter(controllers.values())).Ts)) + 1
    plant_bus = bus.open()
    runtime_bus = bus.open()
    try:
        if drill.plant is None:
            plant = PlantNode(plant_bus, db, scenario=Scenario(drill.load_steps), faults=drill.faults)
        else:
            plant = described_node(plant_bus, db, drill.plant.desc, drill.plant.contract,
                                   scenario=PlantScenario(input_steps=drill.input_steps), faults=drill.faults)
        runtime = Runtime(runtime_bus, db, controllers, n_cycles, drill.supervisor, active=drill.active,
                          tracking=tracking)
        run = DrillRun(drill, runtime.supervisor, runtime.log, plant, db)
        pending = list(drill.actions)

        def advance(t: float) -> None:
            k = int(round(t / runtime.supervisor.Ts))
            if on_cycle is not None:
                on_cycle(k)
            plant.advance_to(t)
            while pending and pending[0].at_s <= t + 1e-9:
                _submit(run, pending.pop(0), db, k)

        runtime.run(VirtualClock(advance))
    finally:
        plant_bus.shutdown()
        runtime_bus.shutdown()
    return run


def _load(drill: Drill, db) -> dict:
    try:
        return {name: load_coefficients(p, db=db) for name, p in drill.controllers.items()}
    except (CoefficientError, OSError) as exc:
        raise DrillError("controllers", str(exc)) from exc


def _submit(run: DrillRun, action: TimedAction, db, cycle: int) -> None:
    sup = run.supervisor
    if action.kind == "command":
        run.results.append((cycle, action, sup.submit(action.payload, origin="drill")))
        return
    path, name, activate = action.payload
    try:
        coeffs = load_coefficients(path, db=db)
    except (CoefficientError, OSError) as exc:
        run.results.append((cycle, action, f"rejected: {exc}"))
        sup.log_event("rejected", f"{Path(path).name}: {exc}")
        return
    name = name or coeffs.metadata.get("method", Path(path).stem)
    try:  # prepared here, on the submitter's side, as over Zenoh: the cycle only swaps it in
        prepared = sup.prepare_deployment(Deployment(name, coeffs, make_kernel(coeffs), activate))
    except ValueError as exc:
        run.results.append((cycle, action, f"rejected: {exc}"))
        sup.log_event("rejected", f"{name}: {exc}")
        return
    run.results.append((cycle, action, sup.submit(prepared, origin="drill")))


def report(run: DrillRun) -> DrillReport:
    drill, sup, log, plant = run.drill, run.supervisor, run.log, run.plant
    Ts = sup.Ts
    events = [e.as_dict() for e in sup.events]
    for w in drill.faults.windows:
        events.append({"cycle": _first_cycle(w.start_s, Ts), "kind": "inject", "loop": w.target,
                       "detail": f"{w.kind} starts"})
        if w.end_s is not None:
            events.append({"cycle": _first_cycle(w.end_s, Ts), "kind": "inject", "loop": w.target,
                           "detail": f"{w.kind} ends"})
    events.sort(key=lambda e: e["cycle"])
    for e in events:
        e["t_s"] = e["cycle"] * Ts
    latencies = _latencies(drill, sup, Ts)
    loops = _loop_figures(sup, log, plant, run.db)
    checks = _checks(drill, sup, log, loops, latencies)
    return DrillReport(
        name=drill.name, passed=bool(checks) and all(c.passed for c in checks), checks=checks, events=events,
        detection_latency_cycles=latencies, loops=loops, cycles=log.rows, Ts=Ts,
    )


def _first_cycle(t: float, Ts: float) -> int:
    return int(np.ceil(t / Ts - 1e-9))


def _latencies(drill: Drill, sup: Supervisor, Ts: float) -> list[dict]:
    """Per injected fault: the first supervisor fault event at or after it, in cycles."""
    out = []
    for w in drill.faults.windows:
        k0 = _first_cycle(w.start_s, Ts)
        first = next((e for e in sup.events if e.kind == "fault" and e.cycle >= k0), None)
        out.append({"fault": w.kind, "target": w.target, "injected_cycle": k0,
                    "detected_cycle": None if first is None else first.cycle,
                    "latency_cycles": None if first is None else first.cycle - k0,
                    "detected_as": None if first is None else first.detail,
                    "loop": None if first is None else first.loop})
    return out


def truth(plant: PlantBusNode, sup: Supervisor):
    """``(t, [(qualified signal, controller input index, true values)])`` for every plant
    sensor the runtime reads, in the plant's wiring order."""
    t = np.array(plant.history_t)
    y = np.array(plant.history_y).reshape(len(t), -1)
    rows = []
    for wire in plant.wiring.sensors:
        rows.append((wire.signal, sup.io.input_index(wire.signal), y[:, wire.output] * wire.scale))
    return t, rows


def _loop_figures(sup: Supervisor, log: CycleLog, plant: PlantBusNode, db) -> list[dict]:
    t, rows = truth(plant, sup)
    out = []
    for signal, i, y in rows:
        sp = float(sup.setpoints[i])
        fig = loop_figures(signal, sp, t, y)
        peak = int(np.argmax(np.abs(sp - y))) if y.size else 0
        out.append({"signal": signal.split(".", 1)[1], "unit": resolve_signal(db, signal).unit or "",
                    "setpoint": sp, "iae": fig.iae, "peak_deviation": fig.max_abs_error,
                    "peak_at_s": float(t[peak]) if t.size else 0.0, "final_error": fig.final_error,
                    "end_s": float(t[-1]) if t.size else 0.0})
    return out


def _checks(drill: Drill, sup: Supervisor, log: CycleLog, loops: list[dict], latencies: list[dict]) -> list[Check]:
    expect, Ts = drill.expect, sup.Ts
    checks = [_detected(spec, sup, latencies) for spec in expect.get("detected", [])]
    modes = log.view("mode")
    end_s = (log.rows - 1) * Ts
    for spec in expect.get("modes", []):
        j = sup.io.output_index(spec["loop"])
        r = min(int(round(60.0 * float(spec["at_min"]) / Ts)), log.rows - 1)
        got = LoopMode(int(modes[r, j])).name
        checks.append(Check(f"{spec['loop']} mode at minute {spec['at_min']:g}", got == spec["mode"], got,
                            f"= {spec['mode']}", at_s=r * Ts))
    for loop in expect.get("always_auto", []):
        j = sup.io.output_index(loop)
        left = np.flatnonzero(modes[:, j] != int(LoopMode.AUTO))
        checks.append(Check(f"{loop} stays in AUTO", left.size == 0,
                            "AUTO throughout" if left.size == 0 else LoopMode(int(modes[left[0], j])).name,
                            "AUTO on every cycle", at_s=end_s if left.size == 0 else int(left[0]) * Ts,
                            detail="" if left.size == 0 else f"left AUTO at cycle {int(left[0])}"))
    by_signal = {l["signal"]: l for l in loops}
    for signal, bound in expect.get("max_deviation", {}).items():
        loop = by_signal[signal]
        checks.append(Check(f"{signal} peak |setpoint - y|", loop["peak_deviation"] <= bound, loop["peak_deviation"],
                            f"<= {bound:g} {loop['unit']}".rstrip(), loop["unit"], loop["peak_at_s"]))
    for signal, bound in expect.get("final_error", {}).items():
        loop = by_signal[signal]
        got = abs(loop["final_error"])
        checks.append(Check(f"{signal} final |setpoint - y|", got <= bound, got, f"<= {bound:g} {loop['unit']}".rstrip(),
                            loop["unit"], loop["end_s"]))
    return checks


def _detected(spec: dict, sup: Supervisor, latencies: list[dict]) -> Check:
    """The fault ``spec["fault"]`` on ``spec["loop"]`` (any loop if absent) within
    ``within_cycles`` of the first injected fault."""
    want, within = spec["fault"], int(spec.get("within_cycles", 0))
    k0 = min((lat["injected_cycle"] for lat in latencies), default=0)
    hit = next((e for e in sup.events if e.kind == "fault" and e.cycle >= k0 and want in e.detail.split("+")
                and (spec.get("loop") is None or e.loop == spec["loop"])), None)
    what = f"{want} detected on {spec.get('loop', 'any loop')}"
    if hit is None:
        return Check(what, False, None, f"<= {within} cycles after the fault", "cycles", None, "not detected")
    latency = hit.cycle - k0
    return Check(what, latency <= within, float(latency), f"<= {within} cycles after the fault", "cycles",
                 hit.cycle * sup.Ts, f"detected as {hit.detail} on {hit.loop}")
