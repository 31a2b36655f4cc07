"""A failure drill checked against its plant before anything runs: every name it uses exists.

The schema (fieldloop.drill_schema) has already fixed every key and type; what it cannot know
is the plant. A fault whose target is not a transmitter or actuator of the plant injects
nothing, and the drill would pass while testing nothing; a typo'd loop, signal, mode or
controller in the expectations or commands would fail only after the whole run; a criterion
timed after the end would be decided on the last cycle. Each is a :class:`DrillError` naming
the key, with the nearest valid name suggested.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from fieldloop.drill_schema import DrillError
from fieldloop.schema_check import nearest
from fieldloop.plant import Plant
from protocol.database import load_database
from runtime.io_map import runtime_io
from simplant.described_node import described_wiring
from simplant.faults import FaultWindow
from simplant.node import WIRING
from simplant.node_wiring import NodeWiring

SENSOR_FAULTS = ("sensor_fail", "sensor_frozen")
ACTUATOR_FAULTS = ("actuator_stuck", "output_frozen")


def check_drill(windows: Iterable[FaultWindow], expect: dict, commands: Iterable[tuple[str, object]],
                plant: Plant | None, controllers: Sequence[str], minutes: float) -> None:
    """Raise DrillError unless every fault target, loop, signal and controller a drill uses
    exists on its plant (``plant``; None: the boiler on its packaged DBC) and every timed
    criterion lies inside the run of ``minutes``. ``commands``: ``(field, command)`` of the
    drill's command events; ``controllers``: the names a command may select."""
    wiring = WIRING if plant is None else described_wiring(plant.desc, plant.contract)
    _check_faults(windows, wiring)
    io = runtime_io(load_database() if plant is None else plant.db)
    loops = [io.loop_label(j) for j in range(len(io.outputs))]
    signals = [w.signal.split(".", 1)[1] for w in wiring.sensors]
    inputs = [name.split(".", 1)[1] for name in io.inputs]
    _check_expect(expect, loops, signals, minutes)
    for field, command in commands:
        for key, names, what in (("loop", loops, "loop of this plant"), ("input", inputs, "measured input of this plant"),
                                 ("name", controllers, "listed or deployed controller")):
            value = getattr(command, key, None)
            if isinstance(value, str):
                _known(value, names, f"{field}.{key}", what)


def _check_faults(windows: Iterable[FaultWindow], wiring: NodeWiring) -> None:
    sensors = [w.name for w in wiring.sensors]
    actuators = [w.name for w in wiring.actuators]
    for w in windows:
        where = f"fault {w.kind} at {w.start_s / 60:g} min: target"
        if w.kind in SENSOR_FAULTS:
            _known(w.target, sensors, where, "transmitter of this plant")
        elif w.kind in ACTUATOR_FAULTS:
            _known(w.target, actuators, where, "actuator of this plant")
        elif w.target is not None:
            raise DrillError(where, f"{w.kind} acts on the whole sensor frame; it takes no target")


def _check_expect(expect: dict, loops: list[str], signals: list[str], minutes: float) -> None:
    for i, spec in enumerate(expect.get("detected", [])):
        if "loop" in spec:
            _known(spec["loop"], loops, f"expect.detected[{i}].loop", "loop of this plant")
    for i, spec in enumerate(expect.get("modes", [])):
        _known(spec["loop"], loops, f"expect.modes[{i}].loop", "loop of this plant")
        if spec["at_min"] > minutes:
            raise DrillError(f"expect.modes[{i}].at_min", f"minute {spec['at_min']:g} is after the end of the run "
                             f"({minutes:g} min)")
    for i, loop in enumerate(expect.get("always_auto", [])):
        _known(loop, loops, f"expect.always_auto[{i}]", "loop of this plant")
    for key in ("max_deviation", "final_error"):
        for signal in expect.get(key, {}):
            _known(signal, signals, f"expect.{key}.{signal}", "measured signal of this plant")


def _known(name, names: Iterable[str], field: str, what: str) -> None:
    names = list(names)
    if isinstance(name, str) and name in names:
        return
    article = "an" if what[0] in "aeiou" else "a"
    raise DrillError(field, f"{name!r} is not {article} {what} (known: {', '.join(names)}){nearest(name, names)}")

