"""The figures of one fuel-economy run, from the plant's truth and the runtime's log.

Fuel, over the scenario's accounting window (from ``window_start_s`` to the end), each the
node's trapezoid integral over every integration step, pu of design fuel flow times s:
purchased natural gas (utility boilers' gas + the CO burners' co-firing), off-gas burned,
flared and available, and the total fuel energy (purchased + off-gas burned, by construction:
``balance_error`` is the check).

Excursions, at every exchange: header pressure, and per boiler drum level, drum pressure and
steam temperature (min, max, largest deviation from the target; the drum pressure's from its
value at the start).

Constraint activity, in cycles of the runtime's log (the commands it sent): each CO firing
at its floor (0.25) or ceiling (1) and at its rate limit (0.016 per 6 s); the UB firing at
its floor (0.05); besides, cycles with off-gas flared or co-fired beyond
:data:`ECONOMIC_BAND_PU`. QP figures of the MPC's loops (solve time, iterations, not-optimal
solves) and the supervisor's safe moves; none for a strategy without an MPC.

Output bands (the MPC file's ``output_constraints``; for a strategy without an MPC, the
shipped MPC's bands, :data:`design.plants.multi_boiler_mpc.BANDS`, for comparison): per band,
the cycles the MPC's QP had it active and its largest predicted violation (the slack; none
without an MPC), and how far the plant's true output went outside it over the run (0: inside).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from design.plants.multi_boiler_mpc import BANDS
from fieldloop.fuel_strategies import StrategyRun
from runtime.modes import LoopMode
from runtime.qp import QpStatus
from simplant.multi_boiler import BOILERS, CO_BOILERS, CO_FIRING_LIMITS, FUEL_USE, OUTPUT_NAMES

HEADER_SETPOINT_MPA = 6.306
LEVEL_TARGET_M = 1.0
STEAM_TEMP_TARGET_C = 500.0
UB_FIRING_FLOOR = 0.05
GRID = 1e-4  # the firing frames' resolution: a command within half of it of a limit is at it
ECONOMIC_BAND_PU = 0.002  # off-gas flared or short by more than this counts as such


@dataclass(frozen=True)
class Excursion:
    """One signal over the run: ``target`` its setpoint (or start value), unit as named."""

    signal: str
    unit: str
    target: float
    minimum: float
    maximum: float

    @property
    def largest_deviation(self) -> float:
        """Signed: the extreme farther from the target."""
        lo, hi = self.minimum - self.target, self.maximum - self.target
        return hi if abs(hi) >= abs(lo) else lo


@dataclass(frozen=True)
class QpFigures:
    """The MPC loops' solves: wall solve time (us), iterations, solves not OPTIMAL, safe moves."""

    solves: int
    solve_time_p50_us: float
    solve_time_p99_us: float
    solve_time_max_us: float
    iterations_mean: float
    iterations_max: int
    not_optimal: int
    safe_moves: int


@dataclass(frozen=True)
class BandFigures:
    """One output band over a run (module docstring); ``active_cycles``, ``slack_max`` None
    without an MPC; ``outside`` >= 0, the signal's unit."""

    signal: str
    y_min: float
    y_max: float
    active_cycles: int | None
    slack_max: float | None
    outside: float


@dataclass(frozen=True)
class StrategyFigures:
    """One strategy's figures on one scenario (module docstring)."""

    strategy: str
    label: str
    controllers: dict[str, str]  # name -> sha256
    purchased_gas_pu_s: float
    ub_gas_pu_s: float
    co_gas_pu_s: float
    offgas_burned_pu_s: float
    offgas_flared_pu_s: float
    offgas_available_pu_s: float
    total_fuel_pu_s: float
    balance_error_pu_s: float  # total - purchased - off-gas burned
    header_iae_mpa_s: float
    excursions: tuple[Excursion, ...]
    constraints: dict[str, int]  # constraint -> cycles active
    qp: QpFigures | None
    bands: tuple[BandFigures, ...]
    fallback_cycles: int
    integrity_errors: int
    burner_limited_steps: int
    wall_time_s: float

    def excursion(self, signal: str) -> Excursion:
        return next(e for e in self.excursions if e.signal == signal)

    def as_dict(self) -> dict:
        out = asdict(self)
        for e, raw in zip(self.excursions, out["excursions"]):
            raw["largest_deviation"] = e.largest_deviation
        return out


def window_index(run: StrategyRun) -> int:
    """The exchange at which the scenario's accounting window starts."""
    return int(np.searchsorted(run.t, run.scenario.window_start_s - 1e-9))


def strategy_figures(run: StrategyRun) -> StrategyFigures:
    i0 = window_index(run)
    used = run.fuel[-1] - run.fuel[i0]
    fuel = dict(zip(FUEL_USE, used.tolist()))
    purchased = fuel["ub_natural_gas"] + fuel["co_natural_gas"]
    total = purchased + fuel["offgas_burned"]
    header = run.y[i0:, OUTPUT_NAMES.index("header_pressure")]
    t = run.t[i0:]
    return StrategyFigures(
        strategy=run.strategy.name, label=run.strategy.label,
        controllers={k: c.sha256 for k, c in run.controllers.items()},
        purchased_gas_pu_s=purchased, ub_gas_pu_s=fuel["ub_natural_gas"], co_gas_pu_s=fuel["co_natural_gas"],
        offgas_burned_pu_s=fuel["offgas_burned"], offgas_flared_pu_s=fuel["offgas_flared"],
        offgas_available_pu_s=fuel["offgas_burned"] + fuel["offgas_flared"],
        total_fuel_pu_s=total,
        balance_error_pu_s=total - (fuel["ub_natural_gas"] + fuel["co_natural_gas"] + fuel["offgas_burned"]),
        header_iae_mpa_s=float(np.sum(np.abs(HEADER_SETPOINT_MPA - header[:-1]) * np.diff(t))),
        excursions=excursions(run, i0),
        constraints=constraint_activity(run),
        qp=qp_figures(run),
        bands=band_figures(run),
        fallback_cycles=int(np.any(run.log.view("mode") == LoopMode.FALLBACK, axis=1).sum()),
        integrity_errors=run.integrity_errors,
        burner_limited_steps=run.burner_limited_steps,
        wall_time_s=run.wall_time_s,
    )


def excursions(run: StrategyRun, i0: int = 0) -> tuple[Excursion, ...]:
    """Header pressure and every boiler's drum level, drum pressure and steam temperature."""
    def one(name: str, unit: str, target: float) -> Excursion:
        v = run.y[i0:, OUTPUT_NAMES.index(name)]
        return Excursion(name, unit, target, float(v.min()), float(v.max()))

    out = [one("header_pressure", "MPa", HEADER_SETPOINT_MPA)]
    for b in BOILERS:
        out += [one(f"{b}_drum_level", "m", LEVEL_TARGET_M),
                one(f"{b}_drum_pressure", "MPa", float(run.y[0, OUTPUT_NAMES.index(f"{b}_drum_pressure")])),
                one(f"{b}_steam_temperature", "degC", STEAM_TEMP_TARGET_C)]
    return tuple(out)


def constraint_activity(run: StrategyRun) -> dict[str, int]:
    """Cycles each constraint was active in the commands sent (module docstring)."""
    u = run.log.view("u")
    du_max = CO_FIRING_LIMITS.rate_per_s * run.controllers[next(iter(run.controllers))].Ts
    out: dict[str, int] = {}
    for b in CO_BOILERS:
        c = u[:, run.outputs.index(f"COFiring.{b.upper()}FiringRate")]
        out[f"{b} firing at floor {CO_FIRING_LIMITS.minimum:g}"] = int((c <= CO_FIRING_LIMITS.minimum + GRID / 2).sum())
        out[f"{b} firing at ceiling {CO_FIRING_LIMITS.maximum:g}"] = int((c >= CO_FIRING_LIMITS.maximum - GRID / 2).sum())
        out[f"{b} firing at rate limit {du_max:g}/sample"] = int((np.abs(np.diff(c)) >= du_max - GRID).sum())
    ub = u[:, run.outputs.index("UB1Actuators.FiringRate")]
    out[f"ub firing at floor {UB_FIRING_FLOOR:g}"] = int((ub <= UB_FIRING_FLOOR + GRID / 2).sum())
    surplus = run.y[:, OUTPUT_NAMES.index("offgas_surplus")]
    out[f"off-gas flared > {ECONOMIC_BAND_PU:g} pu"] = int((surplus > ECONOMIC_BAND_PU).sum())
    out[f"off-gas short > {ECONOMIC_BAND_PU:g} pu (co-firing)"] = int((surplus < -ECONOMIC_BAND_PU).sum())
    return out


def band_figures(run: StrategyRun) -> tuple[BandFigures, ...]:
    """Every band of the run's MPC (or the shipped MPC's bands), module docstring."""
    mpc = run.controllers.get("mpc")
    file_bands = None if mpc is None else mpc.controller.bands
    if file_bands is None:
        limits = [(b.output, b.y_min, b.y_max) for b in BANDS]
    else:
        limits = list(zip(file_bands.names, file_bands.y_min.tolist(), file_bands.y_max.tolist()))
    out = []
    for i, (name, lo, hi) in enumerate(limits):
        v = run.y[:, OUTPUT_NAMES.index(name)]
        counted = run.bands is not None and name in run.bands.names
        k = run.bands.names.index(name) if counted else -1
        out.append(BandFigures(
            signal=name, y_min=float(lo), y_max=float(hi),
            active_cycles=run.bands.active_cycles[k] if counted else None,
            slack_max=run.bands.slack_max[k] if counted else None,
            outside=float(max(0.0, lo - float(v.min()), float(v.max()) - hi)),
        ))
    return tuple(out)


def qp_figures(run: StrategyRun) -> QpFigures | None:
    """The MPC's solves (its output columns), None without an MPC."""
    mpc = run.controllers.get("mpc")
    if mpc is None:
        return None
    cols = [run.outputs.index(b.signal) for b in mpc.outputs]
    # Every output of one MPC carries the same solve: its first column stands for the kernel.
    times = run.log.view("solve_time")[:, cols[0]] * 1e6
    iterations = run.log.view("solver_iterations")[:, cols[0]]
    status = run.log.view("solver_status")[:, cols[0]]
    return QpFigures(
        solves=len(times),
        solve_time_p50_us=float(np.percentile(times, 50)), solve_time_p99_us=float(np.percentile(times, 99)),
        solve_time_max_us=float(times.max()),
        iterations_mean=float(iterations.mean()), iterations_max=int(iterations.max()),
        not_optimal=int((status != int(QpStatus.OPTIMAL)).sum()),
        safe_moves=run.safe_moves,
    )


def saving_percent(baseline: float, other: float) -> float:
    """``100 (baseline - other) / baseline``; ValueError unless the baseline is positive."""
    if not baseline > 0:
        raise ValueError(f"baseline gas must be > 0 to express a saving, got {baseline}")
    return 100.0 * (baseline - other) / baseline
