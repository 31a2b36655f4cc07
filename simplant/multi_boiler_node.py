"""The multi-boiler header plant as a CAN node (protocol/multi_boiler.dbc).

The bus side is :class:`simplant.plant_node.PlantBusNode`, as for :mod:`simplant.node`: each
exchange reads the actuator frames (E2E checked; a bad frame is counted and the last good
command held), integrates the model with RK4 at a fixed step (0.5 s: the fastest pole, the
header's line split at -1.81 1/s, gives ``h |lambda| = 0.9``, inside RK4's stability region)
to the exchange time, and sends the six sensor frames, the five actuator-feedback frames (the
positions actually applied) and the heartbeat. Sensors saturate at their DBC ranges and are
counted. Faults and safe values name signals qualified (``"UB1Sensors.DrumLevel"``), since
the boilers share signal names.

The CO burners enforce their own limits (:data:`simplant.multi_boiler.CO_FIRING_LIMITS`):
the applied firing rate slews toward the command at most 0.16 per minute and stays in
0.25..1, whatever the command; the applied value is what ``COnActuatorFeedback.FiringRateFb``
reports. Every drive takes its command at the start of each integration step (not at the
exchange), the burners through their limits.

Fuel: :meth:`MultiBoilerNode.natural_gas_used` is the time integral of each utility
boiler's gas flow since plant time 0 (per unit of design fuel flow times seconds), and
:meth:`MultiBoilerNode.fuel_used` that of every flow of :data:`simplant.multi_boiler.FUEL_USE`
(UB gas, CO co-fired gas, off-gas burned, off-gas flared), both by the trapezoid rule on every
integration step, so they need no sampling by the caller; ``history_gas`` and ``history_fuel``
hold them at every exchange next to ``history_t`` and ``history_y``, ``history_offgas`` the
off-gas available (pu). The off-gas available follows the node's
:class:`~simplant.multi_boiler.OffGasSupply` (held over each integration step, as the inputs
are) and is reported on ``OffGasSensors.Available``.
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass

import can
import numpy as np
from cantools.database.can import Database

from protocol.database import load_database
from simplant.boiler_header import KPPH_TO_KG_S
from simplant.faults import FaultSchedule
from simplant.integrate import rk4_step
from simplant.multi_boiler import (
    BOILERS,
    CO_BOILERS,
    CO_FIRING_LIMITS,
    FUEL_USE,
    INPUT_NAMES,
    OUTPUT_NAMES,
    UTILITY_BOILERS,
    FiringLimits,
    MultiBoilerHeader,
    OffGasSupply,
    input_index,
)
from simplant.node import Scenario
from simplant.node_wiring import ActuatorWire, NodeWiring, SensorWire
from simplant.plant_node import FixedStepNode

DBC_FILE = "multi_boiler.dbc"
HEARTBEAT_MESSAGE = "Heartbeat_Plant"
SYNC_MESSAGE = "Sync"
LOAD_SIGNAL = "HeaderSensors.HeaderLoad"
OFFGAS_SIGNAL = "OffGasSensors.Available"


def load_multi_boiler_database():
    """The packaged protocol/multi_boiler.dbc (not cached; treat it as read-only)."""
    return load_database(importlib.resources.files("protocol").joinpath(DBC_FILE))


@dataclass(frozen=True)
class SensorSignal:
    """DBC signal ``Message.Signal`` carrying model output ``output`` times ``scale``."""

    signal: str
    output: str
    scale: float = 1.0


def _sensor_signals() -> tuple[SensorSignal, ...]:
    out = [SensorSignal("HeaderSensors.HeaderPressure", "header_pressure")]
    for b in BOILERS:
        msg = f"{b.upper()}Sensors"
        out += [
            SensorSignal(f"{msg}.DrumLevel", f"{b}_drum_level"),
            SensorSignal(f"{msg}.SteamTemp", f"{b}_steam_temperature"),
            SensorSignal(f"{msg}.SteamFlow", f"{b}_steam_flow", 1.0 / KPPH_TO_KG_S),
        ]
        if b in UTILITY_BOILERS:
            out.append(SensorSignal(f"{msg}.GasFlow", f"{b}_gas_flow"))
    out += [SensorSignal("OffGasSensors.Surplus", "offgas_surplus"),
            SensorSignal("OffGasSensors.SteamSplit", "co_steam_split", 1.0 / KPPH_TO_KG_S)]
    return tuple(out)


_FIELDS = {"feedwater_flow": "FeedwaterFlow", "firing_rate": "FiringRate", "spray_flow": "SprayFlow"}


def _actuator_signals() -> tuple[tuple[str, str], ...]:
    """(DBC command signal, model input name) for every actuator."""
    out = []
    for name in INPUT_NAMES:
        boiler, _, what = name.partition("_")
        if boiler in CO_BOILERS and what == "firing_rate":
            out.append((f"COFiring.{boiler.upper()}FiringRate", name))
        else:
            out.append((f"{boiler.upper()}Actuators.{_FIELDS[what]}", name))
    return tuple(out)


def _feedback_signals() -> tuple[tuple[str, str], ...]:
    """(DBC feedback signal, model input name): the applied position of every actuator."""
    out = []
    for name in INPUT_NAMES:
        boiler, _, what = name.partition("_")
        out.append((f"{boiler.upper()}ActuatorFeedback.{_FIELDS[what]}Fb", name))
    return tuple(out)


SENSOR_SIGNALS = _sensor_signals()
ACTUATOR_SIGNALS = _actuator_signals()
FEEDBACK_SIGNALS = _feedback_signals()


def _wiring() -> NodeWiring:
    feedback = {name: signal for signal, name in FEEDBACK_SIGNALS}
    return NodeWiring(
        sensors=tuple(SensorWire(s.signal, OUTPUT_NAMES.index(s.output), s.signal, s.scale) for s in SENSOR_SIGNALS),
        # ACTUATOR_SIGNALS lists the inputs in model order, as the wiring needs them.
        actuators=tuple(ActuatorWire(signal, signal, feedback[name]) for signal, name in ACTUATOR_SIGNALS),
        disturbances=(LOAD_SIGNAL, OFFGAS_SIGNAL),
        heartbeat=HEARTBEAT_MESSAGE,
        sync=SYNC_MESSAGE,
    )


WIRING = _wiring()


@dataclass(frozen=True)
class MultiBoilerCounters:
    frames_tx: int
    frames_rx: int
    integrity_errors: int
    sensor_saturations: int
    co_firing_limited_steps: int  # integration steps in which a CO burner did not follow its command


class MultiBoilerNode(FixedStepNode):
    """One simulated multi-boiler plant on one bus (:data:`WIRING`)."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        model: MultiBoilerHeader | None = None,
        scenario: Scenario = Scenario(),
        step_s: float = 0.5,
        co_limits: FiringLimits = CO_FIRING_LIMITS,
        faults: FaultSchedule | None = None,
        watchdog_s: float | None = None,
        safe_u: dict[str, float] | None = None,
        offgas: OffGasSupply = OffGasSupply(),
    ):
        """``safe_u``: qualified actuator signal -> value on watchdog trip (absent: hold last);
        ``offgas``: the off-gas the cokers send (default: the nominal point's use throughout)."""
        self.model = model or MultiBoilerHeader()
        self.scenario = scenario
        self.offgas = offgas
        self.co_limits = co_limits
        op = self.model.operating_point()
        self.x = np.array(op.x)
        self._load0, self._offgas0 = op.d
        self._co_firing = [input_index(b, "firing_rate") for b in CO_BOILERS]
        self._gas_used = np.zeros(len(UTILITY_BOILERS))
        self._fuel_used = np.zeros(len(FUEL_USE))
        self._limited = 0
        # Truth, for reports, beside the base's: the cumulative fuel use at every exchange.
        self.history_gas: list[np.ndarray] = []
        self.history_fuel: list[np.ndarray] = []
        self.history_offgas: list[float] = []
        super().__init__(bus, db, WIRING, op.u, step_s, faults, watchdog_s, safe_u)

    def header_load(self, t: float | None = None) -> float:
        """Header demand at ``t`` (default now), kg/s."""
        return self.scenario.header_load(self.t if t is None else t, self._load0)

    def offgas_available(self, t: float | None = None) -> float:
        """Off-gas available at ``t`` (default now), pu."""
        return self.offgas.available(self.t if t is None else t, self._offgas0)

    def disturbances(self, t: float | None = None) -> np.ndarray:
        """The model's disturbance vector at ``t`` (default now): header load kg/s, off-gas pu."""
        return np.array((self.header_load(t), self.offgas_available(t)))

    def outputs(self) -> np.ndarray:
        """Model outputs now, in the order of ``simplant.multi_boiler.OUTPUT_NAMES``."""
        return self.model.h(self.x, self.u, self.disturbances())

    def natural_gas_used(self) -> np.ndarray:
        """Per utility boiler, the integral of its gas flow since t = 0, pu s."""
        return self._gas_used.copy()

    def fuel_used(self) -> np.ndarray:
        """The integral since t = 0 of every flow of :data:`simplant.multi_boiler.FUEL_USE`, pu s."""
        return self._fuel_used.copy()

    def counters(self) -> MultiBoilerCounters:
        c = super().counters()
        return MultiBoilerCounters(c.frames_tx, c.frames_rx, c.integrity_errors, c.sensor_saturations, self._limited)

    def _apply_commands(self) -> None:
        """The drives move only while the plant integrates (:meth:`_drive`)."""

    def _step(self, h: float) -> None:
        self._drive(h)
        d = self.disturbances()
        gas0, fuel0 = self.model.gas_flows(self.x), self.model.fuel_use(self.x, float(d[1]))
        self.x = rk4_step(self.model, self.x, self.u, d, h)
        # The off-gas at the step's end for the accounting: burned never exceeds what is there.
        fuel1 = self.model.fuel_use(self.x, self.offgas_available(self.t + h))
        self._gas_used += 0.5 * h * (gas0 + self.model.gas_flows(self.x))
        self._fuel_used += 0.5 * h * (fuel0 + fuel1)

    def _drive(self, h: float) -> None:
        """Inputs for the next ``h`` seconds: the commands, the CO firing through its burner."""
        limited = False
        for i in range(len(self.u)):
            if i in self._co_firing:
                applied = self.co_limits.apply(float(self.u[i]), float(self.command[i]), h)
                limited |= applied != self.command[i]
                self.u[i] = applied
            else:
                self.u[i] = self.command[i]
        self._limited += int(limited)

    def _disturbance_readings(self) -> tuple[float, ...]:
        return (self.header_load() / KPPH_TO_KG_S, self.offgas_available())

    def _record_truth(self, y: np.ndarray) -> None:
        super()._record_truth(y)
        self.history_gas.append(self._gas_used.copy())
        self.history_fuel.append(self._fuel_used.copy())
        self.history_offgas.append(self.offgas_available())
