"""The main job for any described plant: its coefficient file against the simulated plant over
CAN, with setpoint steps (by default 10 % of each output's range, each output in turn) and
input disturbances, figured per loop and per step.

A setpoint step is an operator command (``SetSetpoint``) submitted to the runtime at the cycle
of its time, as an operator would; the figures use the setpoint the runtime held at each
plant sample. Per step: the error just before the next event (step or disturbance) or the end,
as a fraction of the step: settled when under :data:`SETTLED_FRACTION`.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import Future
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fieldloop.hil import BusConfig, HilReport, RunConfig, run_plant_hil
from fieldloop.plant import Plant
from protocol.bus_contract import BusContract
from protocol.coefficients import CoefficientSet
from design.plant_model import LinearPlant
from protocol.plant_file import PlantDescription
from runtime.io_map import runtime_io
from runtime.commands import SetSetpoint
from runtime.record import CycleLog
from simplant.described import described_node
from simplant.plant_scenario import InputStep, PlantScenario

DEFAULT_STEP_FRACTION = 0.10  # of the output's declared range
SETTLED_FRACTION = 0.02  # a step has settled when its error is below this share of the step
MIN_WINDOW_SAMPLES = 50
WINDOW_TIME_CONSTANTS = 8.0  # per step: this many of the plant's slowest open-loop time constants


@dataclass(frozen=True)
class SetpointStep:
    """``delta`` (the output's unit) on plant output ``output``'s setpoint at plant minute ``minute``."""

    output: str
    delta: float
    minute: float


@dataclass(frozen=True)
class StepFigures:
    """One setpoint step: the error ``settle_error`` (output unit, setpoint - y) at the last
    sample before the next event or the end, and whether it is within SETTLED_FRACTION;
    ``refused``: why the runtime did not take the step (None: it did). A step the runtime did
    not take, or that falls after the end of the run, is never settled."""

    output: str
    delta: float
    minute: float
    settle_error: float
    settled: bool
    refused: str | None = None


def window_minutes(model: LinearPlant, Ts: float) -> float:
    """Plant minutes per step: WINDOW_TIME_CONSTANTS of the slowest open-loop mode of the
    plant's linear model (a callable plant's linearization; a discrete plant's delay states,
    at z = 0, count one period each), at least MIN_WINDOW_SAMPLES periods, in whole periods."""
    slowest = 0.0
    if model.A_nominal.size:
        eig = np.linalg.eigvals(model.A_nominal)
        if model.time == "continuous":
            rates = -eig.real[eig.real < -1e-12]
            slowest = float(1.0 / rates.min()) if rates.size else 0.0
        else:
            mags = np.abs(eig[(np.abs(eig) > 1e-12) & (np.abs(eig) < 1.0)])
            slowest = float(-Ts / np.log(mags.max())) if mags.size else 0.0
            slowest += Ts * int(np.sum(np.abs(eig) <= 1e-12))
    seconds = max(WINDOW_TIME_CONSTANTS * slowest, MIN_WINDOW_SAMPLES * Ts)
    return math.ceil(seconds / Ts) * Ts / 60.0


def default_steps(plant: Plant, coeffs: CoefficientSet) -> tuple[SetpointStep, ...]:
    """A step of DEFAULT_STEP_FRACTION of the range on each controlled output in turn, one
    window apart, the first after one window at the operating point; each step goes towards
    the end of the range with more room (a composition near 100 % steps down)."""
    window = window_minutes(plant.model, plant.desc.Ts)
    outputs = {s.name: s for s in plant.desc.outputs}
    names = [b.name for b in coeffs.inputs if b.name in outputs]
    steps = []
    for k, name in enumerate(names):
        s = outputs[name]
        up = s.maximum - s.nominal >= s.nominal - s.minimum
        delta = DEFAULT_STEP_FRACTION * (s.maximum - s.minimum)
        steps.append(SetpointStep(name, delta if up else -delta, window * (k + 1)))
    return tuple(steps)


@dataclass(frozen=True, eq=False)
class PlantHilResult:
    """A run's figures per loop (``report``), per setpoint step (``steps``) and its cycle log."""

    report: HilReport
    steps: list[StepFigures]
    log: CycleLog


def run_hil(plant: Plant, coeffs: CoefficientSet, steps: Sequence[SetpointStep] | None = None,
            disturbances: Sequence[InputStep] = (), minutes: float | None = None,
            bus: BusConfig = BusConfig(), run: RunConfig = RunConfig()) -> PlantHilResult:
    """The main job for ``plant``: ``steps`` (default :func:`default_steps`) and input
    ``disturbances``, for ``minutes`` of plant time (default: one step window,
    :func:`window_minutes`, after the last event), on ``bus`` (default: python-can
    ``virtual``)."""
    steps = default_steps(plant, coeffs) if steps is None else tuple(steps)
    if minutes is None:
        last = max([s.minute for s in steps] + [d.time_s / 60.0 for d in disturbances] + [0.0])
        minutes = last + window_minutes(plant.model, plant.desc.Ts)
    run = dataclasses.replace(run, minutes=minutes)
    report, log, figures = run_described_hil(plant.desc, plant.contract, plant.db, coeffs, bus, run, steps,
                                             disturbances)
    return PlantHilResult(report, figures, log)


def run_described_hil(desc: PlantDescription, contract: BusContract, db, coeffs: CoefficientSet, bus: BusConfig,
                      run: RunConfig, steps: Sequence[SetpointStep] = (),
                      disturbances: Sequence[InputStep] = ()) -> tuple[HilReport, CycleLog, list[StepFigures]]:
    """Run ``desc`` as a bus node against ``coeffs`` with the scheduled setpoint steps (each a
    ``SetSetpoint`` on the step's bound signal, as an operator sends it) and input
    disturbances; raise ValueError naming an unknown output."""
    bindings = {b.name: b for b in coeffs.inputs}
    for s in steps:
        if s.output not in bindings:
            raise ValueError(f"--step {s.output}: not a controlled output; the file controls {', '.join(bindings)}")
    base = {b.name: float(sp) for b, sp in zip(coeffs.inputs, coeffs.setpoints)}
    schedule = sorted(steps, key=lambda s: s.minute)
    sent: dict[int, Future] = {}

    def before_cycle(runtime, t: float) -> None:
        for k, s in enumerate(schedule):
            if k not in sent and t >= 60.0 * s.minute - 1e-9:
                value = base[s.output] + sum(x.delta for x in schedule[: k + 1] if x.output == s.output)
                command = SetSetpoint(bindings[s.output].signal, value)
                sent[k] = runtime.supervisor.submit(command, origin="scenario")

    scenario = PlantScenario(input_steps=tuple(disturbances))
    report, log = run_plant_hil(lambda plant_bus: described_node(plant_bus, db, desc, contract, scenario=scenario),
                                db, coeffs, bus, run, before_cycle=before_cycle if schedule else None)
    events = sorted({60.0 * s.minute for s in schedule} | {d.time_s for d in disturbances})
    io = runtime_io(db)
    columns = {name: io.input_index(b.signal) for name, b in bindings.items()}
    refusals = [_refusal(sent.get(k)) for k in range(len(schedule))]
    return report, log, _step_figures(schedule, refusals, events, log, columns, run.minutes)


def _refusal(future: Future | None) -> str | None:
    """Why a submitted step was not taken (None: taken)."""
    if future is None or not future.done():
        return "not sent: after the end of the run"
    result = future.result()
    return None if result.accepted else f"refused by the runtime: {result.reason}"


def _step_figures(schedule: Sequence[SetpointStep], refusals: Sequence[str | None], events: Sequence[float],
                  log: CycleLog, columns: dict[str, int], minutes: float) -> list[StepFigures]:
    """Per step, from the runtime's log of the plant's readings (quantized by the DBC's grid:
    a few parts in 1e5 of the range, far below SETTLED_FRACTION of a step)."""
    t = log.view("t")
    out = []
    for s, refused in zip(schedule, refusals):
        end = min([e for e in events if e > 60.0 * s.minute + 1e-9] + [60.0 * minutes])
        i = columns[s.output]
        before = np.nonzero(t < end - 1e-9)[0]
        if refused is not None or before.size == 0:
            out.append(StepFigures(s.output, s.delta, s.minute, math.nan, False, refused))
            continue
        j = before[-1]
        e = float(log.view("setpoint")[j, i] - log.view("y")[j, i])
        out.append(StepFigures(s.output, s.delta, s.minute, e, abs(e) <= SETTLED_FRACTION * abs(s.delta)))
    return out
