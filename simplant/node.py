"""The boiler-header plant as a CAN node (protocol/boiler_header.dbc).

The bus side (E2E-checked commands, actuator faults and watchdog, transmitter saturation,
sensor and frame faults, feedback, heartbeat, SYNC mode) is :class:`simplant.plant_node.PlantBusNode`;
this module wires it to ``BoilerSensors``, ``BoilerActuators``, ``BoilerActuatorFeedback``,
``Heartbeat_Plant`` and ``Sync`` and supplies the model. Between bus exchanges the node
integrates it with RK4 at a fixed step (default 0.5 s; halving it changes the outputs of a
one-hour run with a 30 kpph load step and input moves by less than 0.1 % of each output's
excursion, see tests/simplant/test_integration_accuracy.py), holding the last good actuator
values. The header load, a measured disturbance, travels in ``BoilerSensors.HeaderLoad``
(kpph), saturated like a sensor but not subject to sensor faults.

Scripted disturbances: header load steps in kpph at given plant times.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np
from cantools.database.can import Database

from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader
from simplant.faults import FaultSchedule
from simplant.integrate import rk4_step
from simplant.node_wiring import ActuatorWire, NodeWiring, SensorWire
from simplant.plant_node import FixedStepNode

SYNC_MESSAGE = "Sync"
SENSOR_MESSAGE = "BoilerSensors"
FEEDBACK_MESSAGE = "BoilerActuatorFeedback"
ACTUATOR_MESSAGE = "BoilerActuators"
HEARTBEAT_MESSAGE = "Heartbeat_Plant"
# Model input index <- actuator signal; sensor signal <- model output index.
ACTUATOR_SIGNALS = ("FeedwaterFlow", "FiringRate", "SprayFlow")
SENSOR_SIGNALS = ("DrumLevel", "HeaderPressure", "SteamTemp")
FEEDBACK_SIGNALS = ("FeedwaterFlowFb", "FiringRateFb", "SprayFlowFb")
LOAD_SIGNAL = "HeaderLoad"


@dataclass(frozen=True)
class LoadStep:
    """A step of ``delta_kpph`` in header steam demand at plant time ``time_s``."""

    time_s: float
    delta_kpph: float


@dataclass(frozen=True)
class Scenario:
    """Scripted disturbances of one run."""

    load_steps: tuple[LoadStep, ...] = ()

    def header_load(self, t: float, nominal_kg_s: float) -> float:
        """Header steam demand at plant time ``t``, kg/s."""
        delta = sum(s.delta_kpph for s in self.load_steps if t >= s.time_s)
        return nominal_kg_s + delta * KPPH_TO_KG_S


WIRING = NodeWiring(
    sensors=tuple(SensorWire(f"{SENSOR_MESSAGE}.{s}", i, s) for i, s in enumerate(SENSOR_SIGNALS)),
    actuators=tuple(
        ActuatorWire(f"{ACTUATOR_MESSAGE}.{a}", a, f"{FEEDBACK_MESSAGE}.{f}")
        for a, f in zip(ACTUATOR_SIGNALS, FEEDBACK_SIGNALS)
    ),
    disturbances=(f"{SENSOR_MESSAGE}.{LOAD_SIGNAL}",),
    heartbeat=HEARTBEAT_MESSAGE,
    sync=SYNC_MESSAGE,
)


class PlantNode(FixedStepNode):
    """One simulated boiler-header plant on one bus (:data:`WIRING`); faults and safe values
    name the bare DBC signals (``"DrumLevel"``, ``"FiringRate"``)."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        model: BoilerHeader | None = None,
        scenario: Scenario = Scenario(),
        step_s: float = 0.5,
        faults: FaultSchedule | None = None,
        watchdog_s: float | None = None,
        safe_u: dict[str, float] | None = None,
    ):
        """``safe_u``: actuator signal -> value on watchdog trip (absent: hold last)."""
        self.model = model or BoilerHeader()
        self.scenario = scenario
        op = self.model.operating_point()
        self.x = np.array(op.x)
        self._load0 = op.d[0]
        super().__init__(bus, db, WIRING, op.u, step_s, faults, watchdog_s, safe_u)

    def header_load(self, t: float | None = None) -> float:
        """Header demand at ``t`` (default now), kg/s."""
        return self.scenario.header_load(self.t if t is None else t, self._load0)

    def outputs(self) -> np.ndarray:
        """Model outputs now: level m, header MPa, steam degC."""
        return self.model.h(self.x, self.u, np.array((self.header_load(),)))

    def _step(self, h: float) -> None:
        d = np.array((self.header_load(),))
        self.x = rk4_step(self.model, self.x, self.u, d, h)

    def _disturbance_readings(self) -> tuple[float, ...]:
        return (self.header_load() / KPPH_TO_KG_S,)
