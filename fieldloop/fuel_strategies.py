"""The fuel-economy strategies and one closed-loop run of each.

Three strategies on the same plant, limits and scenario (:mod:`fieldloop.fuel_scenario`):

- ``pi``: the PI baseline ``examples/multi_boiler_pi.json``; the CO boilers hold 375 kpph
  each on their steam-flow loops, whatever the off-gas supply;
- ``supervisory``: what a plant engineer builds without MPC,
  ``examples/multi_boiler_pi_offgas.json``: one off-gas master PI on the off-gas balance
  moving both CO firing rates alike (the CO boilers burn what the cokers send, shared
  equally, within the burners' limits), the utility boilers' header master taking the rest;
- ``mpc``: the PI set without CO loops (``examples/multi_boiler_pi_ub.json``) and the Laguerre
  MPC that owns both CO firing rates (``examples/multi_boiler_mpc.json``), in one supervisor.

A run is the real runtime stack (:class:`~runtime.runtime.Runtime`: python-can ``virtual``
bus, the CAN adapter, the supervisor, the executor in virtual time) against
:class:`~simplant.multi_boiler_node.MultiBoilerNode`; what it returns is the plant's truth at
every exchange, the runtime's cycle log and, for an MPC with output bands, its kernel's band
counters (:class:`BandActivity`).
"""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from fieldloop.fuel_scenario import FuelScenario
from fieldloop.shipped import shipped
from protocol.coefficients import CoefficientSet, load_coefficients
from runtime.clock import VirtualClock
from runtime.record import CycleLog
from runtime.runtime import Runtime
from simplant.multi_boiler import MultiBoilerHeader
from simplant.multi_boiler_node import MultiBoilerNode

_EXAMPLES = shipped("examples")


@dataclass(frozen=True)
class Strategy:
    """A strategy: its name, a table label and its coefficient files (supervisor name, path)."""

    name: str
    label: str
    files: tuple[tuple[str, Path], ...]


STRATEGIES = (
    Strategy("pi", "PI baseline (CO on fixed steam)", (("pi", _EXAMPLES / "multi_boiler_pi.json"),)),
    Strategy("supervisory", "off-gas master PI (no MPC)", (("pi", _EXAMPLES / "multi_boiler_pi_offgas.json"),)),
    Strategy("mpc", "Laguerre MPC + UB PI",
             (("pi", _EXAMPLES / "multi_boiler_pi_ub.json"), ("mpc", _EXAMPLES / "multi_boiler_mpc.json"))),
)
STRATEGY_NAMES = tuple(s.name for s in STRATEGIES)


def strategy(name: str) -> Strategy:
    """The strategy called ``name``; ValueError naming the known ones otherwise."""
    for s in STRATEGIES:
        if s.name == name:
            return s
    raise ValueError(f"strategy: expected one of {list(STRATEGY_NAMES)}, got {name!r}")


def load_controllers(db, which: Strategy) -> dict[str, CoefficientSet]:
    """The strategy's coefficient sets, validated against the DBC."""
    return {name: load_coefficients(path, db=db) for name, path in which.files}


@dataclass(frozen=True)
class BandActivity:
    """An MPC kernel's output-band counters at the end of a run (``runtime.mpc.MpcKernel``):
    per band output, the cycles any of its rows was active and its largest predicted
    violation (the QP's slack, the signal's unit)."""

    names: tuple[str, ...]
    active_cycles: tuple[int, ...]
    slack_max: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class StrategyRun:
    """One closed-loop run: the plant's truth at every exchange and the runtime's log.

    ``t`` s; ``y`` the model outputs (``simplant.multi_boiler.OUTPUT_NAMES``); ``u`` the
    applied inputs; ``fuel`` the cumulative integrals of ``simplant.multi_boiler.FUEL_USE``,
    pu s; ``gas`` the utility boilers' cumulative gas, pu s; ``offgas`` the off-gas available, pu.
    """

    strategy: Strategy
    scenario: FuelScenario
    controllers: dict[str, CoefficientSet]
    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    fuel: np.ndarray
    gas: np.ndarray
    offgas: np.ndarray
    log: CycleLog
    outputs: tuple[str, ...]  # the log's u columns, qualified signal names
    inputs: tuple[str, ...]  # the log's y columns
    safe_moves: int
    integrity_errors: int
    burner_limited_steps: int  # integration steps in which a CO burner did not follow its command
    wall_time_s: float  # the executor's loop
    plant_wall_s: float  # of it, inside the plant node's advance_to (its bus I/O included)
    events: tuple  # the supervisor's event log (runtime.supervisor.Event)
    bands: BandActivity | None = None  # the MPC's band counters; None without an MPC with bands


def run_strategy(which: Strategy, db, scenario: FuelScenario,
                 controllers: dict[str, CoefficientSet] | None = None,
                 model: MultiBoilerHeader | None = None) -> StrategyRun:
    """Run the plant (``model``, default the nominal one) against the strategy's controllers
    (default its files; all active, each on the loops it binds) over a fresh python-can
    virtual bus in virtual time through ``scenario``."""
    controllers = controllers if controllers is not None else load_controllers(db, which)
    first = next(iter(controllers.values()))
    channel = f"fuel-economy-{which.name}-{uuid.uuid4().hex}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    runtime_bus = can.Bus(interface="virtual", channel=channel)
    try:
        plant = MultiBoilerNode(plant_bus, db, model=model, scenario=scenario.load, offgas=scenario.offgas)
        n = int(round(scenario.duration_s / first.Ts)) + 1
        runtime = Runtime(runtime_bus, db, controllers, n, active=list(controllers))
        plant_wall = [0.0]

        def advance(t: float) -> None:  # times the plant's share of the run (bench/multi_boiler_speed.py)
            t0 = time.perf_counter()
            plant.advance_to(t)
            plant_wall[0] += time.perf_counter() - t0

        stats = runtime.run(VirtualClock(advance))
    finally:
        plant_bus.shutdown()
        runtime_bus.shutdown()
    rio, supervisor = runtime.io_map, runtime.supervisor
    counters = plant.counters()
    return StrategyRun(
        strategy=which, scenario=scenario, controllers=dict(controllers),
        t=np.array(plant.history_t), y=np.array(plant.history_y), u=np.array(plant.history_u),
        fuel=np.array(plant.history_fuel), gas=np.array(plant.history_gas), offgas=np.array(plant.history_offgas),
        log=runtime.log, outputs=tuple(rio.outputs), inputs=tuple(rio.inputs),
        safe_moves=supervisor.safe_moves,
        integrity_errors=runtime.io.counters().integrity_errors + counters.integrity_errors,
        burner_limited_steps=counters.co_firing_limited_steps,
        wall_time_s=stats.wall_time_s, plant_wall_s=plant_wall[0], events=tuple(supervisor.events),
        bands=_band_activity(supervisor),
    )


def _band_activity(supervisor) -> BandActivity | None:
    """The band counters of the first loaded kernel that has bands (the MPC's), or None."""
    for name in supervisor.controller_names:
        kernel = supervisor.kernel(name)
        if getattr(kernel, "band_names", ()):
            return BandActivity(names=tuple(kernel.band_names),
                                active_cycles=tuple(int(v) for v in kernel.band_active_cycles),
                                slack_max=tuple(float(v) for v in kernel.band_slack_max))
    return None
