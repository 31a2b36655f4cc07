"""The drill file's schema: every key, its type and unit, as one JSON Schema (draft 2020-12).

The drill loader validates each file against :data:`DRILL_SCHEMA` before it reads anything
else, and ``docs/drill.schema.json`` is this dictionary written out (``python -m
fieldloop.drill_schema``; a test holds the two equal), so the published schema cannot drift
from the one enforced. ``x-unit`` annotates a number's unit. What a schema cannot know (the
plant's signals, loops and the listed controllers) is checked afterwards by
:mod:`fieldloop.drill_check`.

Numbers must be finite: TOML admits ``inf`` and ``nan``, and a drill bound of ``nan`` would
make every comparison false.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from fieldloop.schema_check import SchemaChecker
from protocol.errors import ConfigurationError
from runtime.modes import Fault, LoopMode
from simplant.faults import KINDS

FAULT_NAMES = tuple(f.name for f in Fault if f.name and f.name != "NONE")
MODE_NAMES = tuple(m.name for m in LoopMode)
COMMAND_OPS = ("set_mode", "set_manual_output", "set_setpoint", "select_controller", "rollback", "acknowledge")
ACTIONS = ("load_step_kpph", "disturbance", "fault", "command", "deploy")


def _num(description: str, unit: str, **bounds: float) -> dict:
    return {"type": "number", "description": description, "x-unit": unit, **bounds}


def _path(description: str) -> dict:
    return {"type": "string", "minLength": 1, "description": description + " Resolved against the drill file's "
            "folder, then the working directory, then the installed fieldloop's drills/ and examples/."}


_SIGNAL_BOUNDS = {"type": "object", "additionalProperties": _num("bound on |setpoint - y|", "the signal's DBC unit",
                                                                 minimum=0)}

_EVENT = {
    "type": "object",
    "description": "One timed action: exactly one of " + ", ".join(ACTIONS) + ".",
    "additionalProperties": False,
    "required": ["at_min"],
    "properties": {
        "at_min": _num("when, in plant time from the start of the run", "min", minimum=0),
        "load_step_kpph": _num("a step of the boiler's header steam load (the boiler only)", "kpph"),
        "disturbance": {"type": "string", "description": "a load step on this input of your plant (its name in "
                        "the plant file)"},
        "delta": _num("the disturbance step's size", "the input's unit"),
        "fault": {"enum": list(KINDS), "description": "a plant fault (simplant.faults)"},
        "target": {"type": "string", "description": "the transmitter or actuator signal a targeted fault acts on "
                   "(sensor_fail, sensor_frozen: a sensor; actuator_stuck, output_frozen: an actuator)"},
        "until_min": _num("when the fault ends (default: never)", "min", minimum=0),
        "rate": _num("corrupt: probability that a frame is corrupted", "1 per frame", exclusiveMinimum=0, maximum=1),
        "position": _num("actuator_stuck: where the actuator sticks (default: where it is)", "the actuator's unit"),
        "command": {
            "type": "object", "description": "an operator command (runtime.commands' JSON form)",
            "required": ["op"], "additionalProperties": False,
            "properties": {
                "op": {"enum": list(COMMAND_OPS)},
                "loop": {"type": "string", "description": "a loop, by its actuator signal"},
                "mode": {"enum": list(MODE_NAMES)},
                "value": _num("set_manual_output: the output; set_setpoint: the setpoint", "the signal's unit"),
                "input": {"type": "string", "description": "set_setpoint: the measured signal"},
                "name": {"type": "string", "description": "select_controller: a listed controller"},
            },
        },
        "deploy": _path("a coefficient file deployed while running."),
        "name": {"type": "string", "description": "deploy: the controller's name (default: its method)"},
        "activate": {"type": "boolean", "description": "deploy: switch to it (default true) or only stage it"},
    },
    "oneOf": [{"required": [a]} for a in ACTIONS],
    "dependentRequired": {"delta": ["disturbance"], "target": ["fault"], "until_min": ["fault"], "rate": ["fault"],
                          "position": ["fault"], "name": ["deploy"], "activate": ["deploy"]},
}

DRILL_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://fieldloop.invalid/drill.schema.json",
    "title": "fieldloop failure drill",
    "description": "A timeline of load steps, faults, commands and deployments run on a plant in virtual time, "
                   "with pass/fail expectations. TOML on disk; this schema applies to the parsed document.",
    "type": "object",
    "additionalProperties": False,
    "required": ["controllers"],
    "properties": {
        "name": {"type": "string", "description": "shown in reports (default: the file name)"},
        "description": {"type": "string"},
        "minutes": _num("length of the run in plant time (default 30)", "min", exclusiveMinimum=0, maximum=1e4),
        "seed": {"type": "integer", "minimum": 0, "description": "seed of the random faults (corrupt)"},
        "plant": {
            "type": "object", "description": "your own plant instead of the boiler", "additionalProperties": False,
            "required": ["file"], "dependentRequired": {"dbc": ["bindings"], "bindings": ["dbc"]},
            "properties": {"file": _path("a fieldloop.plant/2 file."), "dbc": _path("your DBC."),
                           "bindings": _path("the binding map of your DBC to the plant file.")},
        },
        "controllers": {
            "type": "object", "description": "name = coefficient file; 'active' lists the ones that start "
            "(default: the first)", "minProperties": 1,
            "properties": {"active": {"type": "array", "items": {"type": "string"}, "minItems": 1}},
            "additionalProperties": _path("a coefficient file."),
        },
        "supervisor": {
            "type": "object", "description": "the runtime's supervision (runtime.config's schema, docs/supervisor.md)",
            "additionalProperties": False,
            "properties": {"detection": {"type": "object"}, "inputs": {"type": "object"},
                           "loops": {"type": "object"}},
        },
        "events": {"type": "array", "items": _EVENT, "maxItems": 10000},
        "expect": {
            "type": "object", "description": "pass/fail criteria, all optional", "additionalProperties": False,
            "properties": {
                "detected": {"type": "array", "items": {
                    "type": "object", "additionalProperties": False, "required": ["fault"],
                    "properties": {"fault": {"enum": list(FAULT_NAMES)},
                                   "loop": {"type": "string", "description": "default: any loop"},
                                   "within_cycles": {"type": "integer", "minimum": 0, "x-unit": "cycles",
                                                     "description": "latency from the first injected fault"}}}},
                "modes": {"type": "array", "items": {
                    "type": "object", "additionalProperties": False, "required": ["loop", "at_min", "mode"],
                    "properties": {"loop": {"type": "string"}, "at_min": _num("when", "min", minimum=0),
                                   "mode": {"enum": list(MODE_NAMES)}}}},
                "always_auto": {"type": "array", "items": {"type": "string"},
                                "description": "loops that must never leave AUTO"},
                "max_deviation": dict(_SIGNAL_BOUNDS, description="peak |setpoint - y| over the run (plant truth)"),
                "final_error": dict(_SIGNAL_BOUNDS, description="|setpoint - y| at the end of the run"),
            },
        },
    },
}


class DrillError(ConfigurationError):
    """A drill file that cannot be run; ``field`` names the culprit (``events[2].at_min``)."""


_CHECKER = SchemaChecker(DRILL_SCHEMA, DrillError)


def validate_drill_document(doc: Mapping[str, Any]) -> None:
    """Raise DrillError for the first schema violation of ``doc`` (a parsed drill file),
    naming the key and, for an unknown key, the nearest known one."""
    _CHECKER.check(doc)


def schema_json() -> str:
    """The schema as published in docs/drill.schema.json."""
    return json.dumps(DRILL_SCHEMA, indent=2) + "\n"


if __name__ == "__main__":
    print(schema_json(), end="")
