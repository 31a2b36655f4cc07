"""Failure drills: a TOML timeline run on a plant in virtual time, with a report.

A drill file (see drills/*.toml and docs/supervisor.md)::

    name = "drum level transmitter fails"
    minutes = 30
    [plant]                             # optional: your own plant instead of the boiler
    # file = "mixing.json"              #   a fieldloop.plant/2 file (its generated contract),
    # dbc = "mine.dbc"                  #   or your DBC with its binding map
    # bindings = "map.json"
    [controllers]                       # name = coefficient file (relative to the drill file)
    pi = "../examples/boiler_pi.json"
    active = ["pi"]                     # optional, default: the first
    [supervisor]                        # optional: runtime.config's schema, inline
    [[events]]                          # any number, each with at_min and one action:
    at_min = 5
    load_step_kpph = 30                 #   a header load step (the boiler)
    # disturbance = "Pump2"             #   a load step on a plant input (your plant), with
    # delta = 0.5                       #   its size in the input's unit
    # fault = "sensor_fail"             #   a plant fault (simplant.faults kinds), with
    # target = "DrumLevel"              #   target / until_min / rate / position as needed
    # command = {op = "acknowledge", loop = "FeedwaterFlow"}   # an operator command
    # deploy = "file.json"              #   a deployment (name = ..., activate = true)
    [expect]                            # pass/fail criteria, all optional
    detected = [{fault = "OUT_OF_RANGE", loop = "FeedwaterFlow", within_cycles = 0}]
    modes = [{loop = "FeedwaterFlow", at_min = 10, mode = "FALLBACK"}]
    always_auto = ["FiringRate", "SprayFlow"]       # loops that must never leave AUTO
    max_deviation = {HeaderPressure = 0.02}         # |setpoint - y|, plant truth, whole run
    final_error = {HeaderPressure = 0.002}          # |setpoint - y| at the end

Commands and deployments act at the first cycle boundary at or after their time; a fault is
visible on the bus from the first plant exchange at or after its start, which is the cycle
detection latencies are counted from. Fault targets, ``max_deviation`` and ``final_error`` name
signals as the DBC does (the boiler's ``DrumLevel``; a plant file's signal names).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocol.coefficients import CoefficientError, load_coefficients
from protocol.errors import ProtocolError
from runtime.clock import VirtualClock
from runtime.commands import CommandError, from_json
from runtime.config import SupervisorConfig, parse_supervisor_config
from runtime.kernels import make_kernel
from runtime.modes import LoopMode
from runtime.record import CycleLog
from runtime.runtime import Runtime
from runtime.supervisor import Deployment, Supervisor
from simplant.faults import FaultSchedule, FaultWindow
from simplant.described import described_node
from simplant.node import LoadStep, PlantNode, Scenario
from simplant.plant_node import PlantBusNode
from simplant.plant_scenario import InputStep, PlantScenario
from fieldloop.hil import BusConfig, loop_figures
from fieldloop.drill_check import DrillError, check_drill, number
from fieldloop.plant import Plant, load_plant
from protocol.bus_contract import BindingMapError
from fieldloop.shipped import find_file
from design.plant_model import PlantModelError


@dataclass(frozen=True)
class TimedAction:
    at_s: float
    kind: str  # command, deploy
    payload: Any


@dataclass(frozen=True)
class Drill:
    name: str
    minutes: float
    controllers: dict[str, Path]
    active: tuple[str, ...]
    supervisor: SupervisorConfig
    load_steps: tuple[LoadStep, ...]
    faults: FaultSchedule
    actions: tuple[TimedAction, ...]
    expect: dict[str, Any]
    source: str = "<memory>"
    plant: Plant | None = None  # None: the boiler
    input_steps: tuple[InputStep, ...] = ()  # your plant's load steps


@dataclass(frozen=True)
class Check:
    what: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class DrillReport:
    name: str
    passed: bool
    checks: list[Check]
    events: list[dict]
    detection_latency_cycles: list[dict]
    loops: list[dict]
    cycles: int
    Ts: float

    def as_dict(self) -> dict:
        return asdict(self)


_EVENT_KEYS = {"at_min", "load_step_kpph", "disturbance", "delta", "fault", "target", "until_min", "rate",
               "position", "command", "deploy", "name", "activate"}
_PLANT_KEYS = {"file", "dbc", "bindings"}


def load_drill(path: str | Path) -> Drill:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise DrillError(str(path), f"cannot read: {exc}") from exc
    return parse_drill(doc, base=path.parent, source=str(path))


def parse_drill(doc: dict, base: Path = Path("."), source: str = "<memory>") -> Drill:
    unknown = set(doc) - {"name", "minutes", "plant", "controllers", "supervisor", "events", "expect", "seed",
                          "description"}
    if unknown:
        raise DrillError(sorted(unknown)[0], "unknown key")
    plant = _plant(doc.get("plant"), base)
    controllers = dict(doc.get("controllers", {}))
    active = controllers.pop("active", None)
    if not controllers:
        raise DrillError("controllers", "name at least one coefficient file")
    paths = {name: find_file(p, base) for name, p in controllers.items()}
    active = tuple(active or [next(iter(paths))])
    for name in active:
        if name not in paths:
            raise DrillError("controllers.active", f"{name!r} is not a listed controller")
    try:
        supervisor = parse_supervisor_config(doc.get("supervisor", {}))
    except ProtocolError as exc:
        raise DrillError("supervisor", str(exc)) from exc
    minutes = number(doc.get("minutes", 30.0), "minutes")
    if not minutes > 0:
        raise DrillError("minutes", f"must be > 0, got {minutes!r}")
    loads, windows, actions, inputs_steps = [], [], [], []
    for i, ev in enumerate(doc.get("events", [])):
        where = f"events[{i}]"
        extra = set(ev) - _EVENT_KEYS
        if extra:
            raise DrillError(f"{where}.{sorted(extra)[0]}", "unknown key")
        if "at_min" not in ev:
            raise DrillError(f"{where}.at_min", "missing")
        at = 60.0 * number(ev["at_min"], f"{where}.at_min")
        if "load_step_kpph" in ev:
            if plant is not None:
                raise DrillError(f"{where}.load_step_kpph", "the boiler's header load; your plant takes disturbance")
            loads.append(LoadStep(at, number(ev["load_step_kpph"], f"{where}.load_step_kpph")))
        elif "disturbance" in ev:
            inputs = [] if plant is None else [s.name for s in plant.desc.inputs]
            if ev["disturbance"] not in inputs:
                raise DrillError(f"{where}.disturbance", f"{ev['disturbance']!r} is not an input of the plant; "
                                 f"inputs: {', '.join(inputs) or 'none (the boiler takes load_step_kpph)'}")
            inputs_steps.append(InputStep(at, str(ev["disturbance"]), number(ev.get("delta", 0.0), f"{where}.delta")))
        elif "fault" in ev:
            until = ev.get("until_min")
            try:
                windows.append(FaultWindow(
                    kind=ev["fault"], start_s=at, end_s=None if until is None else 60.0 * number(until, f"{where}.until_min"),
                    target=ev.get("target"), rate=number(ev.get("rate", 0.0), f"{where}.rate"),
                    position=None if ev.get("position") is None else number(ev["position"], f"{where}.position"),
                ))
            except ValueError as exc:
                raise DrillError(f"{where}.fault", str(exc)) from exc
        elif "command" in ev:
            try:
                command = from_json(json.dumps(ev["command"]))
            except CommandError as exc:
                raise DrillError(f"{where}.command", str(exc)) from exc
            actions.append(TimedAction(at, "command", command))
        elif "deploy" in ev:
            actions.append(TimedAction(at, "deploy", (find_file(ev["deploy"], base), ev.get("name"), bool(ev.get("activate", True)))))
        else:
            raise DrillError(where, "needs one of load_step_kpph, disturbance, fault, command, deploy")
    expect = doc.get("expect", {})
    if not isinstance(expect, dict):
        raise DrillError("expect", f"must be a table, got {type(expect).__name__}")
    commands = [(f"events (command at minute {a.at_s / 60:g})", a.payload) for a in actions if a.kind == "command"]
    check_drill(windows, expect, commands, plant)  # every name it uses exists: before anything runs
    return Drill(
        name=str(doc.get("name", source)), minutes=minutes, controllers=paths, active=active,
        supervisor=supervisor, load_steps=tuple(loads),
        faults=FaultSchedule(tuple(windows), seed=int(number(doc.get("seed", 0), "seed"))),
        actions=tuple(sorted(actions, key=lambda a: a.at_s)), expect=dict(expect),
        source=source, plant=plant, input_steps=tuple(inputs_steps),
    )


def _plant(section: Any, base: Path) -> Plant | None:
    """The ``[plant]`` table: a plant file (and optionally a DBC with its binding map)."""
    if section is None:
        return None
    if not isinstance(section, dict) or "file" not in section:
        raise DrillError("plant.file", "name a fieldloop.plant/2 file")
    extra = set(section) - _PLANT_KEYS
    if extra:
        raise DrillError(f"plant.{sorted(extra)[0]}", "unknown key")
    for key in _PLANT_KEYS & set(section):
        if not isinstance(section[key], str):
            raise DrillError(f"plant.{key}", f"must be a path (a string), got {type(section[key]).__name__}")
    paths = {k: find_file(section[k], base) for k in _PLANT_KEYS if k in section}
    if ("dbc" in paths) != ("bindings" in paths):
        raise DrillError("plant.bindings" if "dbc" in paths else "plant.dbc", "dbc and bindings go together")
    try:
        return load_plant(paths["file"], paths.get("dbc"), paths.get("bindings"))
    except (PlantModelError, ProtocolError, ValueError, OSError) as exc:
        field = "plant.bindings" if isinstance(exc, BindingMapError) else "plant.file"
        raise DrillError(field, str(exc)) from exc


@dataclass
class DrillRun:
    """Everything a drill produced, for the report, the plots and tests."""

    drill: Drill
    supervisor: Supervisor
    log: CycleLog
    plant: PlantBusNode
    results: list = field(default_factory=list)  # (cycle, action, Result or rejection text)


def run_drill(drill: Drill, db, bus: BusConfig | None = None, tracking: bool = True) -> DrillRun:
    """Run ``drill`` in virtual time over a python-can bus (virtual by default); ``db`` is the
    boiler's DBC (a drill on your own plant runs on that plant's)."""
    bus = bus or BusConfig("virtual", f"drill-{id(drill)}")
    if drill.plant is not None:
        db = drill.plant.db
    try:
        controllers = {name: load_coefficients(p, db=db) for name, p in drill.controllers.items()}
    except (CoefficientError, OSError) as exc:
        raise DrillError("controllers", str(exc)) from exc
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
        run = DrillRun(drill, runtime.supervisor, runtime.log, plant)
        pending = list(drill.actions)

        def advance(t: float) -> None:
            plant.advance_to(t)
            while pending and pending[0].at_s <= t + 1e-9:
                _submit(run, pending.pop(0), db, int(round(t / runtime.supervisor.Ts)))

        runtime.run(VirtualClock(advance))
    finally:
        plant_bus.shutdown()
        runtime_bus.shutdown()
    return run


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
    dep = Deployment(name or coeffs.metadata.get("method", Path(path).stem), coeffs, make_kernel(coeffs), activate)
    run.results.append((cycle, action, sup.submit(dep, origin="drill")))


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
    latencies = _latencies(drill, sup, Ts)
    loops = _loop_figures(sup, log, plant)
    checks = _checks(drill, sup, log, loops, latencies)
    return DrillReport(
        name=drill.name, passed=all(c.passed for c in checks), checks=checks, events=events,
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


def _truth(plant: PlantBusNode, sup: Supervisor):
    """``(t, [(signal, controller input index, true values)])`` for every plant sensor the
    runtime reads, in the plant's wiring order."""
    t = np.array(plant.history_t)
    y = np.array(plant.history_y).reshape(len(t), -1)
    rows = []
    for wire in plant.wiring.sensors:
        rows.append((wire.signal.split(".", 1)[1], sup.io.input_index(wire.signal), y[:, wire.output] * wire.scale))
    return t, rows


def _loop_figures(sup: Supervisor, log: CycleLog, plant: PlantBusNode) -> list[dict]:
    t, rows = _truth(plant, sup)
    out = []
    for signal, i, y in rows:
        sp = float(sup.setpoints[i])
        fig = loop_figures(signal, sp, t, y)
        out.append({"signal": signal, "setpoint": sp, "iae": fig.iae, "peak_deviation": fig.max_abs_error,
                    "final_error": fig.final_error})
    return out


def _checks(drill: Drill, sup: Supervisor, log: CycleLog, loops: list[dict], latencies: list[dict]) -> list[Check]:
    expect, checks = drill.expect, []
    for spec in expect.get("detected", []):
        want = spec["fault"]
        k_in = [lat["injected_cycle"] for lat in latencies]
        k0 = min(k_in) if k_in else 0
        hit = next((e for e in sup.events if e.kind == "fault" and e.cycle >= k0 and want in e.detail.split("+")
                    and (spec.get("loop") is None or e.loop == spec["loop"])), None)
        within = int(spec.get("within_cycles", 0))
        ok = hit is not None and hit.cycle - k0 <= within
        checks.append(Check(f"{want} detected on {spec.get('loop', 'any loop')} within {within} cycles", ok,
                            "not detected" if hit is None else f"cycle {hit.cycle}, latency {hit.cycle - k0}"))
    modes = log.view("mode")
    for spec in expect.get("modes", []):
        j = sup.io.output_index(spec["loop"])
        r = min(int(round(60.0 * float(spec["at_min"]) / sup.Ts)), log.rows - 1)
        got = LoopMode(int(modes[r, j])).name
        checks.append(Check(f"{spec['loop']} is {spec['mode']} at minute {spec['at_min']}", got == spec["mode"], f"is {got}"))
    for loop in expect.get("always_auto", []):
        j = sup.io.output_index(loop)
        left = np.flatnonzero(modes[:, j] != int(LoopMode.AUTO))
        checks.append(Check(f"{loop} stays in AUTO", left.size == 0,
                            "always AUTO" if left.size == 0 else f"left AUTO at cycle {int(left[0])}"))
    by_signal = {l["signal"]: l for l in loops}
    for signal, bound in expect.get("max_deviation", {}).items():
        got = by_signal[signal]["peak_deviation"]
        checks.append(Check(f"{signal} peak deviation <= {bound}", got <= bound, f"{got:.4g}"))
    for signal, bound in expect.get("final_error", {}).items():
        got = abs(by_signal[signal]["final_error"])
        checks.append(Check(f"{signal} final |error| <= {bound}", got <= bound, f"{got:.4g}"))
    return checks


def plot(run: DrillRun, rep: DrillReport, path: str | Path) -> None:
    """Plant truth per loop and the outputs, with every event marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sup, log, plant = run.supervisor, run.log, run.plant
    t_true, rows = _truth(plant, sup)
    t_true = t_true / 60.0
    t = log.view("t") / 60.0
    n = max(len(rows), len(log.output_names))
    fig, axes = plt.subplots(n, 2, figsize=(12, 8), sharex=True, squeeze=False)
    for k, (signal, i, y) in enumerate(rows):
        ax = axes[k, 0]
        ax.plot(t_true, y, label=f"{signal} (plant)")
        ax.axhline(sup.setpoints[i], color="k", lw=0.6, ls="--")
        ax.set_ylabel(signal)
    for k, name in enumerate(log.output_names):
        ax = axes[k, 1]
        ax.step(t, log.view("u")[:, k], where="post", label=name)
        ax.set_ylabel(name)
    for e in rep.events:
        if e["kind"] in ("inject", "mode", "switch", "deploy", "rollback", "fault"):
            for ax in axes.flat:
                ax.axvline(e["cycle"] * sup.Ts / 60.0, color="r" if e["kind"] in ("inject", "fault") else "g",
                           lw=0.5, alpha=0.5)
    axes[-1, 0].set_xlabel("plant time, min")
    axes[-1, 1].set_xlabel("plant time, min")
    fig.suptitle(f"drill: {rep.name} ({'PASS' if rep.passed else 'FAIL'})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
