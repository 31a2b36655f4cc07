"""The main job: the boiler and 900# header plant against a coefficient file, over CAN, with a
header load step (and, for the loop-failure studies, a frozen actuator)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fieldloop.hil import BusConfig, HilReport, RunConfig, run_plant_hil
from protocol.coefficients import CoefficientSet
from runtime.config import LoopPolicy, SupervisorConfig
from runtime.record import CycleLog
from simplant.faults import FaultSchedule, FaultWindow
from simplant.node import LoadStep, PlantNode, Scenario

if TYPE_CHECKING:  # zenoh loads only with a link
    from runtime.zenoh_link import ZenohSettings


@dataclass(frozen=True)
class HilConfig:
    """The main job's settings: :class:`fieldloop.hil.RunConfig`'s, plus the load step (kpph
    at a plant minute), the plant's RK4 step (s) and the loop failure."""

    minutes: float = 60.0
    load_step_kpph: float = 30.0
    load_step_minute: float = 10.0
    clock: str = "virtual"  # or "wall"
    rate_hz: float | None = None  # wall clock only: cycles per wall second
    spin_s: float = 0.0
    overrun_policy: str = "skip"
    plant_step_s: float = 0.5
    zenoh_listen: tuple[str, ...] = ()  # e.g. ("tcp/127.0.0.1:7447",): serve deploy/status/commands
    bench: str = "default"
    capture: tuple[str, ...] = ()  # bus capture files (.asc, .blf, .log), python-can writers
    # Loop failure (the independent-design studies): this actuator signal holds its value
    # from this plant minute on, and the supervisor is not told (no mismatch detection on it),
    # so the controller keeps running with that loop open.
    freeze_output: str | None = None
    freeze_minute: float = 0.0
    progress: Callable[[int, int], None] | None = None  # (cycles done, cycles in the run)
    zenoh: ZenohSettings | None = None  # the runtime peer's TLS identity and ACL (None: a plain peer)


def run_hil(coeffs: CoefficientSet, db, bus: BusConfig, config: HilConfig) -> tuple[HilReport, CycleLog]:
    """Run the boiler plant against ``coeffs``; return the figures and the cycle log."""
    scenario = Scenario((LoadStep(config.load_step_minute * 60.0, config.load_step_kpph),))
    faults, supervision = _loop_failure(config)
    run = RunConfig(minutes=config.minutes, clock=config.clock, rate_hz=config.rate_hz, spin_s=config.spin_s,
                    overrun_policy=config.overrun_policy, zenoh_listen=config.zenoh_listen, bench=config.bench,
                    capture=config.capture, supervision=supervision, progress=config.progress, zenoh=config.zenoh)
    return run_plant_hil(
        lambda plant_bus: PlantNode(plant_bus, db, scenario=scenario, step_s=config.plant_step_s, faults=faults),
        db, coeffs, bus, run)


def _loop_failure(config: HilConfig) -> tuple[FaultSchedule, SupervisorConfig]:
    if config.freeze_output is None:
        return FaultSchedule(), SupervisorConfig()
    window = FaultWindow("output_frozen", 60.0 * config.freeze_minute, target=config.freeze_output)
    unsupervised = LoopPolicy(mismatch_tolerance=1e9)  # the failure goes unnoticed, as in the study
    return FaultSchedule((window,)), SupervisorConfig(loops={f"BoilerActuators.{config.freeze_output}": unsupervised})
