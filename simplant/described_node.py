"""What every plant built from a :class:`~protocol.plant_file.PlantDescription` shares: its
wiring from the :class:`~protocol.bus_contract.BusContract`, and the scripted steps.

Faults and safe values name the description's signals (``PlantSignal.name``). Each
transmitter saturates at its declared range (``minimum``..``maximum``, within its DBC
signal's); a failed one reads the bottom of the DBC signal's range, which on a generated DBC
lies below the declared range (its headroom) where the runtime sees it as implausible.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import can
import numpy as np
from cantools.database.can import Database

from protocol.bus_contract import BusContract
from protocol.plant_file import PlantDescription
from simplant.faults import FaultSchedule
from simplant.node_wiring import ActuatorWire, NodeWiring, SensorWire
from simplant.plant_node import PlantBusNode
from simplant.plant_scenario import PlantScenario


@dataclass(frozen=True)
class NodeOptions:
    """What a run does to a described plant node: the scripted disturbances, the faults, and
    the actuator watchdog (plant seconds without good command frames before the inputs named
    in ``safe_u`` take their safe values; absent inputs hold)."""

    scenario: PlantScenario = PlantScenario()
    faults: FaultSchedule | None = None
    watchdog_s: float | None = None
    safe_u: Mapping[str, float] | None = None


def described_wiring(desc: PlantDescription, contract: BusContract) -> NodeWiring:
    """The node wiring of ``desc`` on ``contract``; ValueError when their sizes differ."""
    sizes = {
        "sensors": (len(contract.sensors), len(desc.outputs), "outputs"),
        "actuators": (len(contract.actuators), len(desc.inputs), "inputs"),
        "feedback": (len(contract.feedback), len(desc.inputs), "inputs"),
    }
    for field, (got, want, what) in sizes.items():
        if got != want:
            raise ValueError(f"the bus contract has {got} {field}, plant {desc.name!r} has {want} {what}")
    return NodeWiring(
        sensors=tuple(
            SensorWire(signal, i, out.name, span=(out.minimum, out.maximum))
            for i, (signal, out) in enumerate(zip(contract.sensors, desc.outputs))
        ),
        actuators=tuple(
            ActuatorWire(signal, inp.name, fb) for signal, inp, fb in zip(contract.actuators, desc.inputs, contract.feedback)
        ),
        heartbeat=contract.heartbeat,
        sync=contract.sync,
    )


class DescribedNode(PlantBusNode):
    """A described plant on a bus. Subclasses integrate the dynamics between input changes
    (:meth:`_integrate_piece`) and give the model outputs (:meth:`_model_outputs`)."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        desc: PlantDescription,
        contract: BusContract,
        options: NodeOptions = NodeOptions(),
    ):
        self.description = desc
        self.scenario = options.scenario
        self._offsets = options.scenario.resolve(desc)
        self._u0 = desc.u0
        self._y0 = desc.y0
        super().__init__(bus, db, described_wiring(desc, contract), desc.u0, options.faults, options.watchdog_s,
                         None if options.safe_u is None else dict(options.safe_u))

    def plant_inputs(self, t: float) -> np.ndarray:
        """What acts on the plant at ``t``: the applied inputs plus the scripted input steps."""
        return self.u + self._offsets.inputs(t)

    def outputs(self) -> np.ndarray:
        """True outputs now (absolute), the scripted output steps included."""
        return self._model_outputs() + self._offsets.outputs(self.t)

    @abstractmethod
    def _model_outputs(self) -> np.ndarray:
        """The dynamics' outputs now (absolute)."""

    @abstractmethod
    def _integrate_piece(self, t: float) -> None:
        """Integrate from ``self.t`` to ``t`` with ``plant_inputs(self.t)`` held throughout."""

    def _integrate_to(self, t: float) -> None:
        # A scripted input step changes the held input: integrate up to it, then on from it.
        for end in self._offsets.input_times_between(self.t, t) + [t]:
            self._integrate_piece(end)
            self.t = max(self.t, end)
