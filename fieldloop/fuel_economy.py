"""Scenario ``fuel-economy``: purchased natural gas with the coker off-gas a limited by-product.

The entry point the command line calls (``fieldloop hil --scenario fuel-economy``):
:func:`run_fuel_economy` runs every strategy of :mod:`fieldloop.fuel_strategies` (the PI
baseline, the classical off-gas master, the Laguerre MPC) on each scenario of
:mod:`fieldloop.fuel_scenario` (the plant day with an off-gas shortfall, the thesis's single
100 kpph step), computes their figures (:mod:`fieldloop.fuel_figures`) and returns them as a
:class:`FuelEconomyReport`; :func:`format_table` prints it (:mod:`fieldloop.fuel_table`).
The thesis reports 11.5 % less utility-boiler gas during a 100 kpph header load increase
(its chapter 5); the thesis table carries both that figure's analogue (UB gas alone) and the
purchased gas, which counts the CO burners' co-firing too. docs/fuel_economy.md discusses it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldloop.fuel_figures import HEADER_SETPOINT_MPA, StrategyFigures, saving_percent, strategy_figures
from fieldloop.fuel_scenario import DAY_HOURS, FuelScenario, day_scenario, thesis_scenario
from fieldloop.fuel_strategies import STRATEGIES, Strategy, StrategyRun, run_strategy
from fieldloop.fuel_table import format_table
from simplant.multi_boiler import CO_BOILERS, OUTPUT_NAMES, input_index
from simplant.multi_boiler_node import load_multi_boiler_database

__all__ = ["FuelEconomyReport", "ScenarioReport", "format_table", "run_fuel_economy", "run_scenario"]

THESIS_SAVING_PERCENT = 11.5  # the thesis's figure: UB natural gas during a 100 kpph header load increase
SCENARIOS = ("day", "thesis")


@dataclass(frozen=True)
class ScenarioReport:
    """One scenario's figures, one entry per strategy, the first the baseline."""

    name: str
    description: str
    duration_s: float
    window_start_s: float
    strategies: tuple[StrategyFigures, ...]
    thesis_saving_percent: float = THESIS_SAVING_PERCENT

    def figures(self, strategy: str) -> StrategyFigures:
        return next(f for f in self.strategies if f.strategy == strategy)

    def saving_percent(self, strategy: str, attr: str = "purchased_gas_pu_s") -> float:
        """``strategy``'s saving of ``attr`` (a fuel figure) against the baseline, percent."""
        return saving_percent(getattr(self.strategies[0], attr), getattr(self.figures(strategy), attr))

    def as_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("name", "description", "duration_s", "window_start_s",
                                             "thesis_saving_percent")}
        out["strategies"] = [f.as_dict() for f in self.strategies]
        out["purchased_gas_saving_percent"] = {f.strategy: self.saving_percent(f.strategy) for f in self.strategies}
        out["ub_gas_saving_percent"] = {f.strategy: self.saving_percent(f.strategy, "ub_gas_pu_s")
                                        for f in self.strategies}
        return out


@dataclass(frozen=True)
class FuelEconomyReport:
    scenarios: tuple[ScenarioReport, ...]
    thesis_saving_percent: float = THESIS_SAVING_PERCENT
    files: dict[str, str] = field(default_factory=dict)  # what was written

    def scenario(self, name: str) -> ScenarioReport:
        return next(s for s in self.scenarios if s.name == name)

    def as_dict(self) -> dict:
        return {"thesis_saving_percent": self.thesis_saving_percent, "files": dict(self.files),
                "scenarios": [s.as_dict() for s in self.scenarios]}


def run_scenario(db, scenario: FuelScenario, strategies: tuple[Strategy, ...] = STRATEGIES
                 ) -> tuple[ScenarioReport, tuple[StrategyRun, ...]]:
    """Every strategy on ``scenario``: the report and the runs."""
    runs = tuple(run_strategy(s, db, scenario) for s in strategies)
    report = ScenarioReport(name=scenario.name, description=scenario.description, duration_s=scenario.duration_s,
                            window_start_s=scenario.window_start_s,
                            strategies=tuple(strategy_figures(r) for r in runs))
    return report, runs


def run_fuel_economy(db=None, out_dir: str | Path | None = None, minutes: float = 60.0,
                     day_hours: float | None = None, scenarios: tuple[str, ...] = SCENARIOS) -> FuelEconomyReport:
    """Every strategy on each of ``scenarios``: ``"day"`` (the plant day in ``day_hours`` plant
    hours, default :data:`fieldloop.fuel_scenario.DAY_HOURS`) and ``"thesis"`` (``minutes``
    long). With ``out_dir``: ``fuel_economy.json``, one plot per scenario
    (``fuel_economy_<scenario>.png``) and one cycle CSV per run (``<scenario>_<strategy>_cycles.csv``).
    ``db``: multi_boiler.dbc (default: the packaged one)."""
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown or not scenarios:
        raise ValueError(f"scenarios: expected some of {list(SCENARIOS)}, got {list(scenarios)}")
    db = db if db is not None else load_multi_boiler_database()
    build = {"day": lambda: day_scenario(DAY_HOURS if day_hours is None else day_hours),
             "thesis": lambda: thesis_scenario(minutes)}
    results = [run_scenario(db, build[name]()) for name in scenarios]
    report = FuelEconomyReport(scenarios=tuple(r for r, _ in results))
    if out_dir is None:
        return report
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {"report": str(out / "fuel_economy.json")}
    for scenario_report, runs in results:
        for run in runs:
            key = f"{scenario_report.name}_{run.strategy.name}_cycles"
            written[key] = str(out / f"{key}.csv")
            run.log.write_csv(written[key])
        written[f"plot_{scenario_report.name}"] = str(out / f"fuel_economy_{scenario_report.name}.png")
        plot(runs, written[f"plot_{scenario_report.name}"], scenario_report)
    report = dataclasses.replace(report, files=written)
    Path(written["report"]).write_text(json.dumps(report.as_dict(), indent=2) + "\n", encoding="utf-8")
    return report


def plot(runs: tuple[StrategyRun, ...], path: str | Path, report: ScenarioReport | None = None) -> None:
    """Purchased gas, off-gas, CO firing, header pressure and CO drum levels of every run, PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 1, figsize=(11, 13), sharex=True)
    colors = ("tab:gray", "tab:orange", "tab:blue")
    for run, color in zip(runs, colors):
        t, name = run.t / 60.0, run.strategy.name
        rate = np.gradient(run.fuel[:, 0] + run.fuel[:, 1], run.t)  # purchased gas flow, pu
        axes[0].plot(t, rate, color=color, label=f"{name}: purchased natural gas")
        surplus = run.y[:, OUTPUT_NAMES.index("offgas_surplus")]
        axes[1].plot(t, run.offgas - np.maximum(surplus, 0.0), color=color, label=f"{name}: off-gas burned")
        for j, b in enumerate(CO_BOILERS):
            axes[2].plot(t, run.u[:, input_index(b, "firing_rate")], color=color, ls="-" if j == 0 else "--",
                         label=f"{name}: {b.upper()} firing")
            axes[4].plot(t, run.y[:, OUTPUT_NAMES.index(f"{b}_drum_level")], color=color,
                         ls="-" if j == 0 else "--", label=f"{name}: {b.upper()} level")
        axes[3].plot(t, run.y[:, OUTPUT_NAMES.index("header_pressure")], color=color, label=name)
    axes[1].plot(runs[0].t / 60.0, runs[0].offgas, color="k", lw=0.8, ls=":", label="off-gas available")
    axes[3].axhline(HEADER_SETPOINT_MPA, color="k", lw=0.8, ls=":", label="setpoint 6.306")
    for ax, label in zip(axes, ("natural gas, pu", "off-gas, pu", "CO firing rate", "header pressure, MPa",
                                "CO drum level, m")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7, ncol=3)
    axes[-1].set_xlabel("plant time, min")
    if report is not None:
        savings = ", ".join(f"{f.strategy} {report.saving_percent(f.strategy):+.2f} %" for f in report.strategies[1:])
        fig.suptitle(f"fuel-economy, {report.name}: purchased gas saved against the PI baseline: {savings}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
