"""A run's traces for the plot: units from the DBC, setpoints only where a controller regulates
the signal, each output's limits from the controller that drives it, events on plant time."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from fieldloop.hil import held
from fieldloop.report_model import TimelineEvent
from fieldloop.run_plots import RunPlot, Trace
from protocol.coefficients import CoefficientSet
from protocol.database import resolve_signal
from runtime.io_map import runtime_io
from runtime.record import CycleLog


MAX_TITLE_CHANGES = 3


def log_plot(log: CycleLog, db, controllers: Sequence[CoefficientSet], events: Iterable[TimelineEvent],
             title: str, truth: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> RunPlot:
    """The plot of a run's cycle log ``log`` on ``db``. ``controllers``: the coefficient files
    the run used (their bindings say which inputs have setpoints, their limits bound the
    outputs; the first that binds an output gives its limits). ``truth``: the plant's true
    values ``(t_s, y)`` by qualified signal, drawn instead of what the runtime received."""
    io = runtime_io(db)
    t = log.view("t")
    regulated = {b.signal for c in controllers for b in c.inputs}
    limits = {}
    for c in controllers:
        for j, b in enumerate(c.outputs):
            limits.setdefault(b.signal, (float(c.u_min[j]), float(c.u_max[j])))
    inputs = []
    for i, (name, signal) in enumerate(zip(log.input_names, io.inputs)):
        unit = resolve_signal(db, signal).unit or ""
        setpoint = log.view("setpoint")[:, i] if signal in regulated else None
        if truth is not None and signal in truth:
            t_true, y_true = truth[signal]
            sp = None if setpoint is None else held(t, setpoint, t_true)
            inputs.append(Trace(name, unit, t_true, y_true, sp, source="plant truth"))
        else:
            inputs.append(Trace(name, unit, t, log.view("y")[:, i], setpoint, source="as received"))
    outputs = tuple(Trace(name, resolve_signal(db, signal).unit or "", t, log.view("u")[:, j], None,
                          limits.get(signal))
                    for j, (name, signal) in enumerate(zip(log.output_names, io.outputs)))
    return RunPlot(title=title, inputs=tuple(inputs), outputs=outputs, mode_t_s=t, modes=log.view("mode"),
                   loop_names=tuple(log.output_names), events=tuple(events))


def run_title(kind: str, subject: str, events: Iterable[TimelineEvent], first: str) -> str:
    """``"fieldloop hil: boiler, boiler_pi.json"``, naming every deployment and switch after
    the first file, so the title follows what actually ran."""
    changes = [f"{e.detail} at {e.t_s / 60.0:.1f} min" for e in events if e.kind in ("deploy", "switch", "rollback")]
    if len(changes) > MAX_TITLE_CHANGES:  # the event table has them all; a title must stay one line
        changes = [f"{len(changes) - MAX_TITLE_CHANGES + 1} changes"] + changes[-(MAX_TITLE_CHANGES - 1):]
    return f"fieldloop {kind}: {subject}, {first}" + (f"; then {'; '.join(changes)}" if changes else "")
