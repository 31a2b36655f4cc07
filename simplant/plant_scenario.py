"""Scripted disturbances for a described plant: steps on its inputs and outputs in plant time.

An input step is a load on the plant's input: it adds to what the actuator applies (the
actuator's feedback still reports its own position). An output step adds to the true output
(an unmeasured disturbance at the measurement point, e.g. a level offset). Both act from
``time_s`` on, in the signal's unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.plant_file import PlantDescription


@dataclass(frozen=True)
class InputStep:
    """``delta`` (input's unit) added to input ``input_name`` from plant time ``time_s`` s on."""

    time_s: float
    input_name: str
    delta: float


@dataclass(frozen=True)
class OutputStep:
    """``delta`` (output's unit) added to output ``output_name`` from plant time ``time_s`` s on."""

    time_s: float
    output_name: str
    delta: float


@dataclass(frozen=True)
class PlantScenario:
    """The scripted disturbances of one run."""

    input_steps: tuple[InputStep, ...] = ()
    output_steps: tuple[OutputStep, ...] = ()

    def resolve(self, desc: PlantDescription) -> ScenarioOffsets:
        """Bound to ``desc``'s signals; ValueError naming a step whose signal it lacks."""
        inputs = [s.name for s in desc.inputs]
        outputs = [s.name for s in desc.outputs]
        for step in self.input_steps:
            if step.input_name not in inputs:
                raise ValueError(f"{step}: plant {desc.name!r} has no input {step.input_name!r}; inputs: {inputs}")
        for step in self.output_steps:
            if step.output_name not in outputs:
                raise ValueError(f"{step}: plant {desc.name!r} has no output {step.output_name!r}; outputs: {outputs}")
        return ScenarioOffsets(
            input_steps=tuple((s.time_s, inputs.index(s.input_name), s.delta) for s in self.input_steps),
            output_steps=tuple((s.time_s, outputs.index(s.output_name), s.delta) for s in self.output_steps),
            n_inputs=len(inputs),
            n_outputs=len(outputs),
        )


@dataclass(frozen=True)
class ScenarioOffsets:
    """A scenario bound to a plant: (time s, signal index, delta) per step."""

    input_steps: tuple[tuple[float, int, float], ...]
    output_steps: tuple[tuple[float, int, float], ...]
    n_inputs: int
    n_outputs: int

    def inputs(self, t: float) -> np.ndarray:
        """What the input steps add to each input at plant time ``t``."""
        return _offsets(self.input_steps, self.n_inputs, t)

    def outputs(self, t: float) -> np.ndarray:
        """What the output steps add to each output at plant time ``t``."""
        return _offsets(self.output_steps, self.n_outputs, t)

    def input_times_between(self, t0: float, t1: float) -> list[float]:
        """Input step times strictly inside (t0, t1), ascending: where a held input changes."""
        return sorted({time_s for time_s, _, _ in self.input_steps if t0 < time_s < t1})


def _offsets(steps: tuple[tuple[float, int, float], ...], n: int, t: float) -> np.ndarray:
    out = np.zeros(n)
    for time_s, index, delta in steps:
        if t >= time_s:
            out[index] += delta
    return out
