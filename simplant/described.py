"""Any described plant as a bus node, and as a model design/ can linearize.

:func:`described_node` picks the node for a :class:`~protocol.plant_file.PlantDescription`:

- linear continuous: :class:`~simplant.linear_plant.LinearContinuousNode`, integrated exactly
  (zero-order hold through a cached matrix exponential),
- linear discrete: :class:`~simplant.linear_plant.LinearDiscreteNode`, stepping at the
  multiples of ``Ts`` with its input and output delays,
- callable (nonlinear): :class:`~simplant.callable_plant.CallableNode`, RK4 at a fixed step.

Every one of them is a :class:`~simplant.plant_node.PlantBusNode` on the signals the
:class:`~protocol.bus_contract.BusContract` names, with the same faults, watchdog, heartbeat
and SYNC mode as the boiler. :func:`continuous_model` gives the continuous ones as a
:class:`~simplant.model.ContinuousModel`.
"""

from __future__ import annotations

import can
from cantools.database.can import Database

from protocol.bus_contract import BusContract
from protocol.plant_file import CallableDynamics, LinearDynamics, PlantDescription
from simplant.callable_plant import CallableModel, CallableNode
from simplant.described_node import DescribedNode, NodeOptions
from simplant.faults import FaultSchedule
from simplant.linear_plant import LinearContinuousModel, LinearContinuousNode, LinearDiscreteNode
from simplant.model import ContinuousModel
from simplant.plant_scenario import PlantScenario


def described_node(
    bus: can.BusABC,
    db: Database,
    desc: PlantDescription,
    contract: BusContract,
    scenario: PlantScenario = PlantScenario(),
    faults: FaultSchedule | None = None,
    watchdog_s: float | None = None,
    safe_u: dict[str, float] | None = None,
    step_s: float | None = None,
) -> DescribedNode:
    """The bus node simulating ``desc`` on ``bus`` with ``db`` and ``contract``.

    ``safe_u``: input name -> value on watchdog trip. ``step_s``: the RK4 step of a callable
    plant (default ``Ts / 20``); a linear plant is integrated exactly and takes none.
    """
    options = NodeOptions(scenario, faults, watchdog_s, safe_u)
    dyn = desc.dynamics
    if isinstance(dyn, CallableDynamics):
        return CallableNode(bus, db, desc, contract, options, step_s=step_s)
    if not isinstance(dyn, LinearDynamics):
        raise TypeError(f"plant {desc.name!r}: unknown dynamics {type(dyn).__name__}")
    if step_s is not None:
        raise ValueError(f"plant {desc.name!r} is linear and integrated exactly: it takes no step_s")
    if dyn.time == "continuous":
        return LinearContinuousNode(bus, db, desc, contract, options)
    if dyn.time == "discrete":
        return LinearDiscreteNode(bus, db, desc, contract, options)
    raise ValueError(f"plant {desc.name!r}: time must be 'continuous' or 'discrete', got {dyn.time!r}")


def continuous_model(desc: PlantDescription) -> ContinuousModel:
    """``desc`` as a continuous-time model (no disturbances; operating point x0, u0 with its
    residual); ValueError for a discrete plant."""
    dyn = desc.dynamics
    if isinstance(dyn, CallableDynamics):
        return CallableModel(desc)
    if isinstance(dyn, LinearDynamics) and dyn.time == "continuous":
        return LinearContinuousModel(desc)
    raise ValueError(f"plant {desc.name!r} is not continuous time: it has no continuous model")
