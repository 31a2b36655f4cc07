"""A failure drill file read, validated and resolved before anything runs.

A drill file (see drills/*.toml, docs/supervisor.md and the schema docs/drill.schema.json)::

    name = "drum level transmitter fails"
    minutes = 30
    [plant]                             # optional: your own plant instead of the boiler
    # file = "mixing.json"              #   a fieldloop.plant/2 file (its generated contract),
    # dbc = "mine.dbc"                  #   or your DBC with its binding map
    # bindings = "map.json"
    [controllers]                       # name = coefficient file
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
    [expect]                            # pass/fail criteria: at least one
    detected = [{fault = "OUT_OF_RANGE", loop = "FeedwaterFlow", within_cycles = 0}]
    modes = [{loop = "FeedwaterFlow", at_min = 10, mode = "FALLBACK"}]
    always_auto = ["FiringRate", "SprayFlow"]       # loops that must never leave AUTO
    max_deviation = {HeaderPressure = 0.02}         # |setpoint - y|, plant truth, whole run
    final_error = {HeaderPressure = 0.002}          # |setpoint - y| at the end

Paths resolve against the drill file's folder, then the working directory, then the installed
fieldloop's drills/ and examples/ (fieldloop.shipped.find_file). The order of the checks: the
schema (keys, types, units), then the files (the plant, every controller loaded and checked
against the DBC, every deployment present), then the names (fieldloop.drill_check).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from design.plant_model import PlantModelError
from protocol.bounded_toml import load_toml
from fieldloop.drill_check import check_drill
from fieldloop.drill_schema import DrillError, validate_drill_document
from fieldloop.plant import Plant, load_plant
from fieldloop.shipped import find_file
from protocol.bus_contract import BindingMapError
from protocol.coefficients import CoefficientError, CoefficientSet, load_coefficients
from protocol.database import load_database
from protocol.errors import ConfigurationError, ProtocolError
from runtime.commands import CommandError, from_json
from runtime.config import SupervisorConfig, parse_supervisor_config
from simplant.faults import FaultSchedule, FaultWindow
from simplant.node import LoadStep
from simplant.plant_scenario import InputStep

MAX_DRILL_BYTES = 1 << 20  # a drill is a page of TOML; refuse anything larger before parsing it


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
    coefficients: dict[str, CoefficientSet] | None = None  # the controllers, loaded and checked


def load_drill(path: str | Path) -> Drill:
    path = Path(path)
    return parse_drill(load_toml(path, MAX_DRILL_BYTES, DrillError), base=path.parent, source=str(path))


def parse_drill(doc: dict, base: Path = Path("."), source: str = "<memory>") -> Drill:
    """The drill ``doc`` (a parsed drill file; paths relative to ``base``), or DrillError."""
    validate_drill_document(doc)
    plant = _plant(doc.get("plant"), base)
    db = load_database() if plant is None else plant.db
    controllers = dict(doc["controllers"])
    active = controllers.pop("active", None)
    paths = {name: find_file(p, base) for name, p in controllers.items()}
    if not paths:
        raise DrillError("controllers", "name at least one coefficient file")
    coefficients = {name: _coefficients(p, db, f"controllers.{name}") for name, p in paths.items()}
    active = tuple(active or [next(iter(paths))])
    for i, name in enumerate(active):
        if name not in paths:
            raise DrillError(f"controllers.active[{i}]", f"{name!r} is not a listed controller "
                             f"(listed: {', '.join(paths)})")
    try:
        supervisor = parse_supervisor_config(doc.get("supervisor", {}))
    except ConfigurationError as exc:
        raise DrillError(f"supervisor.{exc.field}", exc.reason) from exc
    minutes = float(doc.get("minutes", 30.0))
    loads, windows, actions, input_steps, commands = [], [], [], [], []
    for i, ev in enumerate(doc.get("events", [])):
        where = f"events[{i}]"
        at = 60.0 * ev["at_min"]
        if ev["at_min"] >= minutes:
            raise DrillError(f"{where}.at_min", f"minute {ev['at_min']:g} is at or after the end of the run "
                             f"({minutes:g} min): it would never act")
        if "load_step_kpph" in ev:
            if plant is not None:
                raise DrillError(f"{where}.load_step_kpph", "the boiler's header load; your plant takes disturbance")
            loads.append(LoadStep(at, float(ev["load_step_kpph"])))
        elif "disturbance" in ev:
            input_steps.append(_input_step(ev, at, plant, where))
        elif "fault" in ev:
            windows.append(_fault(ev, at, where))
        elif "command" in ev:
            try:
                command = from_json(json.dumps(ev["command"]))
            except CommandError as exc:
                raise DrillError(f"{where}.command", str(exc)) from exc
            actions.append(TimedAction(at, "command", command))
            commands.append((f"{where}.command", command))
        else:
            deploy = find_file(ev["deploy"], base)
            if not deploy.is_file():
                raise DrillError(f"{where}.deploy", f"no such file: {ev['deploy']} (looked beside the drill, in the "
                                 "working directory and in the installed drills/ and examples/)")
            actions.append(TimedAction(at, "deploy", (deploy, ev.get("name"), bool(ev.get("activate", True)))))
    expect = doc.get("expect", {})
    if not any(expect.values()):
        raise DrillError("expect", "no criteria: a drill without expectations cannot fail")
    names = set(paths) | {a.payload[1] for a in actions if a.kind == "deploy" and a.payload[1]}
    check_drill(windows, expect, commands, plant, sorted(names), minutes)
    return Drill(
        name=str(doc.get("name", source)), minutes=minutes, controllers=paths, active=active,
        supervisor=supervisor, load_steps=tuple(loads),
        faults=FaultSchedule(tuple(windows), seed=int(doc.get("seed", 0))),
        actions=tuple(sorted(actions, key=lambda a: a.at_s)), expect=dict(expect),
        source=source, plant=plant, input_steps=tuple(input_steps), coefficients=coefficients,
    )


def _coefficients(path: Path, db, field: str) -> CoefficientSet:
    if not path.is_file():
        raise DrillError(field, f"no such file: {path} (looked beside the drill, in the working directory and in "
                         "the installed drills/ and examples/)")
    try:
        return load_coefficients(path, db=db)
    except (CoefficientError, OSError) as exc:
        raise DrillError(field, f"{path}: {exc}") from exc


def _input_step(ev: dict, at: float, plant: Plant | None, where: str) -> InputStep:
    inputs = [] if plant is None else [s.name for s in plant.desc.inputs]
    if ev["disturbance"] not in inputs:
        raise DrillError(f"{where}.disturbance", f"{ev['disturbance']!r} is not an input of the plant; "
                         f"inputs: {', '.join(inputs) or 'none (the boiler takes load_step_kpph)'}")
    return InputStep(at, str(ev["disturbance"]), float(ev.get("delta", 0.0)))


def _fault(ev: dict, at: float, where: str) -> FaultWindow:
    until = ev.get("until_min")
    try:
        return FaultWindow(kind=ev["fault"], start_s=at, end_s=None if until is None else 60.0 * until,
                           target=ev.get("target"), rate=float(ev.get("rate", 0.0)),
                           position=None if ev.get("position") is None else float(ev["position"]))
    except ValueError as exc:
        key = "until_min" if "end" in str(exc) else ("rate" if "rate" in str(exc) else "fault")
        raise DrillError(f"{where}.{key}", str(exc)) from exc


def _plant(section: dict | None, base: Path) -> Plant | None:
    """The ``[plant]`` table: a plant file (and optionally a DBC with its binding map)."""
    if section is None:
        return None
    paths = {k: find_file(v, base) for k, v in section.items()}
    for key, path in paths.items():
        if not path.is_file():
            raise DrillError(f"plant.{key}", f"no such file: {section[key]}")
    try:
        return load_plant(paths["file"], paths.get("dbc"), paths.get("bindings"))
    except (PlantModelError, ProtocolError, ValueError, OSError) as exc:
        field = "plant.bindings" if isinstance(exc, BindingMapError) else "plant.file"
        raise DrillError(field, str(exc)) from exc
