"""Scenario ``fuel-economy``: natural gas saved when the CO boilers take part.

Two runs of the multi-boiler plant (:mod:`simplant.multi_boiler_node`) against the runtime
(:class:`~runtime.runtime.Runtime`: python-can ``virtual`` bus, the CAN adapter, one
supervisor, the executor in virtual time), each with the same
header-load step (100 kpph at minute 2 by default):

- **baseline**: the PI set ``examples/multi_boiler_pi.json``; the CO boilers hold 375 kpph
  each on their steam-flow loops, so the utility boilers' gas takes the whole step;
- **mpc**: the PI set without the CO steam-flow loops (``examples/multi_boiler_pi_ub.json``)
  and the Laguerre MPC firing-rate master of the CO boilers (``examples/multi_boiler_mpc.json``,
  :mod:`design.plants.multi_boiler_mpc`) in one supervisor, each owning its loops.

Figures, from the plant's truth (not what the runtime saw), at the plant's 6 s exchanges:
natural gas of the three utility boilers integrated from the step to the end of the run
(pu of design fuel flow times s, the node's trapezoid integral over every RK4 step), the
saving in percent of the baseline's, and the same for the gas burned above the pre-step rate;
header-pressure IAE (MPa s) and peak deviation (MPa, signed) against 6.306 MPa; the CO steam
and firing; MPC safe moves, fallback cycles and integrity errors. The thesis reports an
11.5 % saving on its own plant and CO model (thesis chapter 5); docs/fuel_economy.md compares.
"""

from __future__ import annotations

import dataclasses
import json
import time
import uuid
from dataclasses import asdict, dataclass, field
from pathlib import Path

import can
import numpy as np

from fieldloop.hil import loop_figures
from protocol.coefficients import CoefficientSet, load_coefficients
from runtime.clock import VirtualClock
from runtime.modes import LoopMode
from runtime.record import CycleLog
from runtime.runtime import Runtime
from simplant.boiler_header import KPPH_TO_KG_S
from simplant.multi_boiler import CO_BOILERS, OUTPUT_NAMES, UTILITY_BOILERS, input_index
from simplant.multi_boiler_node import MultiBoilerNode, load_multi_boiler_database
from simplant.node import LoadStep, Scenario
from fieldloop.shipped import shipped

THESIS_SAVING_PERCENT = 11.5  # the thesis's figure: UB natural gas during a 100 kpph header load increase
HEADER_SETPOINT_MPA = 6.306
_EXAMPLES = shipped("examples")


@dataclass(frozen=True)
class FuelEconomyFiles:
    """The coefficient files of the two cases."""

    baseline_pi: Path = _EXAMPLES / "multi_boiler_pi.json"
    pi_ub: Path = _EXAMPLES / "multi_boiler_pi_ub.json"
    mpc: Path = _EXAMPLES / "multi_boiler_mpc.json"


@dataclass(frozen=True, eq=False)
class CaseRun:
    """One closed-loop run: what the plant did (truth, at every exchange) and the runtime's log.

    ``t`` s; ``header`` MPa; ``gas`` per UB, pu; ``gas_used`` per UB, cumulative pu s;
    ``steam`` per boiler (UB1..3, CO1..2) kpph; ``firing`` applied per boiler.
    """

    name: str
    controllers: dict[str, CoefficientSet]
    t: np.ndarray
    header: np.ndarray
    gas: np.ndarray
    gas_used: np.ndarray
    steam: np.ndarray
    firing: np.ndarray
    log: CycleLog
    outputs: tuple[str, ...]  # the log's u columns, qualified signal names
    inputs: tuple[str, ...]  # the log's y columns
    safe_moves: int
    integrity_errors: int
    sensor_saturations: int
    wall_time_s: float  # the executor's loop
    plant_wall_s: float  # of it, inside the plant node's advance_to (its bus I/O included)
    events: tuple  # the supervisor's event log (runtime.supervisor.Event)


@dataclass(frozen=True)
class CaseFigures:
    """One case's figures (module docstring for where they come from)."""

    name: str
    controllers: dict[str, str]  # name -> sha256
    gas_used_pu_s: float  # three UBs, from the step to the end
    extra_gas_pu_s: float  # the same above the pre-step rate
    gas_flow_before_pu: float  # three UBs, just before the step
    gas_flow_final_pu: float
    header_iae_mpa_s: float
    header_peak_deviation_mpa: float
    header_final_deviation_mpa: float
    co_steam_kpph_min: float  # CO1 + CO2
    co_steam_kpph_max: float
    co_steam_kpph_final: float
    co_firing_min: float
    co_firing_max: float
    co_firing_largest_step: float  # largest change of an applied CO firing rate per sample
    safe_moves: int
    fallback_cycles: int
    integrity_errors: int
    wall_time_s: float


@dataclass(frozen=True)
class FuelEconomyReport:
    minutes: float
    step_minute: float
    step_kpph: float
    baseline: CaseFigures
    mpc: CaseFigures
    saving_percent: float  # of the baseline's UB gas from the step to the end
    extra_gas_saving_percent: float  # of the baseline's gas above the pre-step rate
    thesis_saving_percent: float = THESIS_SAVING_PERCENT
    files: dict[str, str] = field(default_factory=dict)  # what was written

    def as_dict(self) -> dict:
        return asdict(self)


def load_cases(db, files: FuelEconomyFiles = FuelEconomyFiles()) -> tuple[dict, dict]:
    """The controllers of each case, validated against the DBC: (baseline, mpc)."""
    return ({"pi": load_coefficients(files.baseline_pi, db=db)},
            {"pi": load_coefficients(files.pi_ub, db=db), "mpc": load_coefficients(files.mpc, db=db)})


def run_case(name: str, db, controllers: dict[str, CoefficientSet], minutes: float,
             load_steps: tuple[LoadStep, ...]) -> CaseRun:
    """Run the plant against ``controllers`` (all active, each on the loops it binds) over
    a fresh python-can virtual bus in virtual time, with the header-load ``load_steps``."""
    first = next(iter(controllers.values()))
    channel = f"fuel-economy-{name}-{uuid.uuid4().hex}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    runtime_bus = can.Bus(interface="virtual", channel=channel)
    try:
        plant = MultiBoilerNode(plant_bus, db, scenario=Scenario(tuple(load_steps)))
        n = int(round(minutes * 60.0 / first.Ts)) + 1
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
    y = np.array(plant.history_y)
    u = np.array(plant.history_u)
    boilers = UTILITY_BOILERS + CO_BOILERS
    return CaseRun(
        name=name, controllers=dict(controllers), t=np.array(plant.history_t),
        header=y[:, OUTPUT_NAMES.index("header_pressure")],
        gas=y[:, [OUTPUT_NAMES.index(f"{b}_gas_flow") for b in UTILITY_BOILERS]],
        gas_used=np.array(plant.history_gas),
        steam=y[:, [OUTPUT_NAMES.index(f"{b}_steam_flow") for b in boilers]] / KPPH_TO_KG_S,
        firing=u[:, [input_index(b, "firing_rate") for b in boilers]],
        log=runtime.log, outputs=tuple(rio.outputs), inputs=tuple(rio.inputs),
        safe_moves=supervisor.safe_moves,
        integrity_errors=runtime.io.counters().integrity_errors + plant.counters().integrity_errors,
        sensor_saturations=plant.counters().sensor_saturations,
        wall_time_s=stats.wall_time_s,
        plant_wall_s=plant_wall[0],
        events=tuple(supervisor.events),
    )


def case_figures(run: CaseRun, step_s: float) -> CaseFigures:
    """The figures of one run, the gas integrated from ``step_s`` to the end."""
    t = run.t
    i0 = int(np.searchsorted(t, step_s - 1e-9))  # the exchange at the step
    if not 0 <= i0 < len(t) - 1:
        raise ValueError(f"step at {step_s} s is outside the run (0..{t[-1]} s)")
    used = run.gas_used.sum(axis=1)
    gas_used = float(used[-1] - used[i0])
    before = float(run.gas[i0].sum())
    header = loop_figures("header_pressure", HEADER_SETPOINT_MPA, t, run.header)
    dev = run.header - HEADER_SETPOINT_MPA
    co = run.steam[:, len(UTILITY_BOILERS):].sum(axis=1)
    co_firing = run.firing[:, len(UTILITY_BOILERS):]
    modes = run.log.view("mode")
    return CaseFigures(
        name=run.name,
        controllers={k: c.sha256 for k, c in run.controllers.items()},
        gas_used_pu_s=gas_used,
        extra_gas_pu_s=gas_used - before * float(t[-1] - t[i0]),
        gas_flow_before_pu=before,
        gas_flow_final_pu=float(run.gas[-1].sum()),
        header_iae_mpa_s=header.iae,
        header_peak_deviation_mpa=float(dev[np.argmax(np.abs(dev))]),
        header_final_deviation_mpa=float(dev[-1]),
        co_steam_kpph_min=float(co.min()), co_steam_kpph_max=float(co.max()), co_steam_kpph_final=float(co[-1]),
        co_firing_min=float(co_firing.min()), co_firing_max=float(co_firing.max()),
        co_firing_largest_step=float(np.max(np.abs(np.diff(co_firing, axis=0)))),
        safe_moves=run.safe_moves,
        fallback_cycles=int(np.any(modes == LoopMode.FALLBACK, axis=1).sum()),
        integrity_errors=run.integrity_errors,
        wall_time_s=run.wall_time_s,
    )


def saving_percent(baseline: float, other: float) -> float:
    """``100 (baseline - other) / baseline``; ValueError unless the baseline is positive."""
    if not baseline > 0:
        raise ValueError(f"baseline gas must be > 0 to express a saving, got {baseline}")
    return 100.0 * (baseline - other) / baseline


def run_fuel_economy(db=None, out_dir: str | Path | None = None, minutes: float = 60.0,
                     step_minute: float = 2.0, step_kpph: float = 100.0,
                     files: FuelEconomyFiles = FuelEconomyFiles()) -> FuelEconomyReport:
    """Both cases; with ``out_dir``: ``fuel_economy.json``, ``fuel_economy.png`` and one
    cycle CSV per case. ``db``: multi_boiler.dbc (default: the packaged one)."""
    if not minutes > step_minute >= 0:
        raise ValueError(f"minutes must exceed step_minute >= 0, got {minutes} and {step_minute}")
    db = db if db is not None else load_multi_boiler_database()
    runs = _run_both(db, minutes, step_minute, step_kpph, files)
    report = _report(runs, minutes, step_minute, step_kpph)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        written = {"report": str(out / "fuel_economy.json"), "plot": str(out / "fuel_economy.png")}
        for run in runs:
            written[f"{run.name}_cycles"] = str(out / f"{run.name}_cycles.csv")
            run.log.write_csv(written[f"{run.name}_cycles"])
        plot(runs[0], runs[1], written["plot"], report)
        report = dataclasses.replace(report, files=written)
        Path(written["report"]).write_text(json.dumps(report.as_dict(), indent=2) + "\n", encoding="utf-8")
    return report


def _run_both(db, minutes, step_minute, step_kpph, files) -> tuple[CaseRun, CaseRun]:
    baseline, mpc = load_cases(db, files)
    steps = (LoadStep(60.0 * step_minute, step_kpph),)
    return (run_case("baseline", db, baseline, minutes, steps), run_case("mpc", db, mpc, minutes, steps))


def _report(runs: tuple[CaseRun, CaseRun], minutes, step_minute, step_kpph) -> FuelEconomyReport:
    base, mpc = (case_figures(r, 60.0 * step_minute) for r in runs)
    return FuelEconomyReport(
        minutes=minutes, step_minute=step_minute, step_kpph=step_kpph, baseline=base, mpc=mpc,
        saving_percent=saving_percent(base.gas_used_pu_s, mpc.gas_used_pu_s),
        extra_gas_saving_percent=saving_percent(base.extra_gas_pu_s, mpc.extra_gas_pu_s),
    )


def format_table(report: FuelEconomyReport) -> str:
    """The comparison as a Markdown table."""
    b, m = report.baseline, report.mpc
    rows = [
        ("UB natural gas, step to end (pu s)", f"{b.gas_used_pu_s:.1f}", f"{m.gas_used_pu_s:.1f}",
         f"{report.saving_percent:.2f} % saved (thesis {report.thesis_saving_percent:g} %)"),
        ("UB gas above the pre-step rate (pu s)", f"{b.extra_gas_pu_s:.1f}", f"{m.extra_gas_pu_s:.1f}",
         f"{report.extra_gas_saving_percent:.1f} % saved"),
        ("UB gas flow, before -> end (pu, 3 UBs)", f"{b.gas_flow_before_pu:.4f} -> {b.gas_flow_final_pu:.4f}",
         f"{m.gas_flow_before_pu:.4f} -> {m.gas_flow_final_pu:.4f}", ""),
        ("header IAE (MPa s)", f"{b.header_iae_mpa_s:.2f}", f"{m.header_iae_mpa_s:.2f}", ""),
        ("header peak deviation (MPa)", f"{b.header_peak_deviation_mpa:+.4f}", f"{m.header_peak_deviation_mpa:+.4f}", ""),
        ("header at the end (MPa from 6.306)", f"{b.header_final_deviation_mpa:+.4f}", f"{m.header_final_deviation_mpa:+.4f}", ""),
        ("CO steam min / max / end (kpph)",
         f"{b.co_steam_kpph_min:.1f} / {b.co_steam_kpph_max:.1f} / {b.co_steam_kpph_final:.1f}",
         f"{m.co_steam_kpph_min:.1f} / {m.co_steam_kpph_max:.1f} / {m.co_steam_kpph_final:.1f}", ""),
        ("CO firing min / max, largest step per 6 s",
         f"{b.co_firing_min:.4f} / {b.co_firing_max:.4f}, {b.co_firing_largest_step:.4f}",
         f"{m.co_firing_min:.4f} / {m.co_firing_max:.4f}, {m.co_firing_largest_step:.4f}", "limits 0.25..1, 0.016"),
        ("MPC safe moves, fallback cycles, integrity errors",
         f"{b.safe_moves}, {b.fallback_cycles}, {b.integrity_errors}",
         f"{m.safe_moves}, {m.fallback_cycles}, {m.integrity_errors}", ""),
    ]
    head = (f"fuel-economy: {report.step_kpph:g} kpph header load step at minute {report.step_minute:g}, "
            f"{report.minutes:g} min, virtual time\n\n")
    lines = ["| | baseline (PI, CO on fixed steam) | MPC (CO firing master + UB PI) | |", "|---|---|---|---|"]
    lines += [f"| {a} | {c1} | {c2} | {note} |" for a, c1, c2, note in rows]
    return head + "\n".join(lines)


def plot(baseline: CaseRun, mpc: CaseRun, path: str | Path, report: FuelEconomyReport | None = None) -> None:
    """Fuel flow, firing rates, header pressure and CO steam of both runs against plant time, PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    styles = {"baseline": dict(color="tab:gray"), "mpc": dict(color="tab:blue")}
    for run in (baseline, mpc):
        t, st = run.t / 60.0, styles[run.name]
        axes[0].plot(t, run.gas.sum(axis=1), label=f"{run.name}: UB natural gas (3 UBs)", **st)
        axes[1].plot(t, run.firing[:, 0], label=f"{run.name}: UB1..3 firing", **st)
        for j, b in enumerate(CO_BOILERS):
            axes[1].plot(t, run.firing[:, len(UTILITY_BOILERS) + j], "--" if j else ":",
                         label=f"{run.name}: {b.upper()} firing", **st)
        axes[2].plot(t, run.header, label=run.name, **st)
        axes[3].plot(t, run.steam[:, len(UTILITY_BOILERS):].sum(axis=1), label=f"{run.name}: CO1 + CO2", **st)
    axes[2].axhline(HEADER_SETPOINT_MPA, color="k", lw=0.8, ls=":", label="setpoint 6.306")
    for ax, label in zip(axes, ("natural gas, pu of design fuel", "firing rate", "header pressure, MPa",
                                "CO steam, kpph")):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7, ncol=2)
    axes[-1].set_xlabel("plant time, min")
    title = "fuel-economy"
    if report is not None:
        title += (f": {report.step_kpph:g} kpph step; UB gas saved {report.saving_percent:.2f} % "
                  f"(thesis {report.thesis_saving_percent:g} %)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
