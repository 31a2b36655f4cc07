"""A failure drill checked before anything runs: every name it uses must exist.

A fault whose target is not a transmitter or actuator of the plant injects nothing, and the
drill would pass while testing nothing; a typo'd loop, signal or mode in the expectations
would fail only after the whole run. Each is a :class:`DrillError` naming the key, with the
nearest valid name suggested.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

from fieldloop.plant import Plant
from protocol.database import load_database
from protocol.errors import ConfigurationError
from runtime.io_map import runtime_io
from runtime.modes import Fault, LoopMode
from simplant.described_node import described_wiring
from simplant.faults import FaultWindow
from simplant.node import WIRING
from simplant.node_wiring import NodeWiring

class DrillError(ConfigurationError):
    """A drill file that cannot be run; ``field`` names the culprit."""


SENSOR_FAULTS = ("sensor_fail", "sensor_frozen")
ACTUATOR_FAULTS = ("actuator_stuck", "output_frozen")
EXPECT_KEYS = ("detected", "modes", "always_auto", "max_deviation", "final_error")


def check_drill(windows: Iterable[FaultWindow], expect: dict, commands: Iterable[tuple[str, object]],
                plant: Plant | None) -> None:
    """Raise DrillError unless every fault target, loop, signal, mode and fault name a drill
    uses exists on its plant (``plant``; None: the boiler on its packaged DBC). ``commands``:
    ``(field, command)`` of the drill's command events."""
    wiring = WIRING if plant is None else described_wiring(plant.desc, plant.contract)
    _check_faults(windows, wiring)
    io = runtime_io(load_database() if plant is None else plant.db)
    loops = [io.loop_label(j) for j in range(len(io.outputs))]
    signals = [w.signal.split(".", 1)[1] for w in wiring.sensors]
    _check_expect(expect, loops, signals)
    for field, command in commands:
        loop = getattr(command, "loop", None)
        if isinstance(loop, str):
            _known(loop, loops, f"{field}.loop", "loop")


def _check_faults(windows: Iterable[FaultWindow], wiring: NodeWiring) -> None:
    sensors = [w.name for w in wiring.sensors]
    actuators = [w.name for w in wiring.actuators]
    for w in windows:
        if w.kind in SENSOR_FAULTS:
            _known(w.target, sensors, f"fault {w.kind} at {w.start_s / 60:g} min: target", "transmitter")
        elif w.kind in ACTUATOR_FAULTS:
            _known(w.target, actuators, f"fault {w.kind} at {w.start_s / 60:g} min: target", "actuator")
        elif w.target is not None:
            raise DrillError(f"fault {w.kind} at {w.start_s / 60:g} min: target",
                             f"{w.kind} acts on the whole sensor frame; it takes no target")


def _check_expect(expect: dict, loops: list[str], signals: list[str]) -> None:
    for key in expect:
        _known(key, EXPECT_KEYS, f"expect.{key}", "expectation")
    faults = [f.name for f in Fault if f.name and f.name != "NONE"]
    modes = [m.name for m in LoopMode]
    for i, spec in enumerate(_list(expect.get("detected", []), "expect.detected")):
        where = f"expect.detected[{i}]"
        _known(_field(spec, "fault", where), faults, f"{where}.fault", "fault")
        if "loop" in spec:
            _known(spec["loop"], loops, f"{where}.loop", "loop")
        number(spec.get("within_cycles", 0), f"{where}.within_cycles")
    for i, spec in enumerate(_list(expect.get("modes", []), "expect.modes")):
        where = f"expect.modes[{i}]"
        _known(_field(spec, "loop", where), loops, f"{where}.loop", "loop")
        _known(_field(spec, "mode", where), modes, f"{where}.mode", "mode")
        number(_field(spec, "at_min", where), f"{where}.at_min")
    for i, loop in enumerate(_list(expect.get("always_auto", []), "expect.always_auto")):
        _known(loop, loops, f"expect.always_auto[{i}]", "loop")
    for key in ("max_deviation", "final_error"):
        bounds = expect.get(key, {})
        if not isinstance(bounds, dict):
            raise DrillError(f"expect.{key}", f"must be a table signal = bound, got {type(bounds).__name__}")
        for signal, bound in bounds.items():
            _known(signal, signals, f"expect.{key}.{signal}", "measured signal")
            number(bound, f"expect.{key}.{signal}")


def _known(name, names: Iterable[str], field: str, what: str) -> None:
    names = list(names)
    if isinstance(name, str) and name in names:
        return
    near = difflib.get_close_matches(str(name), names, n=1, cutoff=0.5) if isinstance(name, str) else []
    hint = f"; did you mean {near[0]!r}?" if near else ""
    raise DrillError(field, f"{name!r} is not a {what} of this plant (known: {', '.join(names)}){hint}")


def _list(value, field: str) -> list:
    if not isinstance(value, list):
        raise DrillError(field, f"must be a list, got {type(value).__name__}")
    return value


def _field(spec, key: str, where: str):
    if not isinstance(spec, dict) or key not in spec:
        raise DrillError(f"{where}.{key}", "missing")
    return spec[key]


def number(value, field: str) -> float:
    """``value`` as a float; DrillError naming ``field`` unless it is a finite TOML number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value or abs(value) == float("inf"):
        raise DrillError(field, f"must be a finite number, got {value!r}")
    return float(value)
