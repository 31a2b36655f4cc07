"""The fuel-economy report as Markdown tables: one per scenario, one column per strategy."""

from __future__ import annotations

from typing import Callable

from fieldloop.fuel_figures import StrategyFigures
from simplant.multi_boiler import BOILERS

_Row = tuple[str, Callable[[StrategyFigures], str]]


def _fuel_rows(report) -> list[_Row]:
    base = report.strategies[0]

    def saving(f: StrategyFigures, attr: str) -> str:
        return "" if f is base else f" ({report.saving_percent(f.strategy, attr):.2f} % saved)"

    rows: list[_Row] = [
        ("purchased natural gas (pu s)", lambda f: f"{f.purchased_gas_pu_s:.1f}{saving(f, 'purchased_gas_pu_s')}"),
        ("of it UB gas / CO co-firing (pu s)", lambda f: f"{f.ub_gas_pu_s:.1f} / {f.co_gas_pu_s:.1f}"),
        ("off-gas burned / available (pu s)", lambda f: f"{f.offgas_burned_pu_s:.1f} / {f.offgas_available_pu_s:.1f}"),
        ("off-gas flared (pu s)", lambda f: f"{f.offgas_flared_pu_s:.1f}"),
        ("total fuel energy (pu s)", lambda f: f"{f.total_fuel_pu_s:.1f}"),
    ]
    if report.name == "thesis":
        rows.append((f"UB gas alone (pu s; thesis: {report.thesis_saving_percent:g} % saved)",
                     lambda f: f"{f.ub_gas_pu_s:.1f}{saving(f, 'ub_gas_pu_s')}"))
    return rows


def _excursion_rows() -> list[_Row]:
    def rng(signal: str, fmt: str) -> Callable[[StrategyFigures], str]:
        def cell(f: StrategyFigures) -> str:
            e = f.excursion(signal)
            return f"{e.minimum:{fmt}} / {e.maximum:{fmt}}"
        return cell

    rows: list[_Row] = [("header IAE (MPa s)", lambda f: f"{f.header_iae_mpa_s:.1f}"),
                        ("header pressure min / max (MPa)", rng("header_pressure", ".3f"))]
    for b in BOILERS:
        rows += [(f"{b.upper()} drum level min / max (m)", rng(f"{b}_drum_level", ".3f")),
                 (f"{b.upper()} drum pressure min / max (MPa)", rng(f"{b}_drum_pressure", ".3f")),
                 (f"{b.upper()} steam temperature min / max (degC)", rng(f"{b}_steam_temperature", ".1f"))]
    return rows


def _constraint_rows(report) -> list[_Row]:
    names = list(report.strategies[0].constraints)
    return [(f"cycles: {name}", lambda f, n=name: str(f.constraints[n])) for name in names]


def _band_rows(report) -> list[_Row]:
    """Per output band: the MPC's active cycles and worst predicted slack, and how far the
    plant's output went outside the band."""
    rows: list[_Row] = []
    for i, band in enumerate(report.strategies[0].bands):
        unit = "m" if band.signal.endswith("level") else "degC"
        label = f"{band.signal} band {band.y_min:g}..{band.y_max:g} {unit}"

        def activity(f: StrategyFigures, i=i) -> str:
            b = f.bands[i]
            return "-" if b.active_cycles is None else f"{b.active_cycles}, {b.slack_max:.3g}"

        rows += [(f"{label}: cycles active, worst predicted slack ({unit})", activity),
                 (f"{label}: outside it by ({unit}, measured)", lambda f, i=i: f"{f.bands[i].outside:.3g}")]
    return rows


def _qp_rows() -> list[_Row]:
    def qp(fmt: Callable) -> Callable[[StrategyFigures], str]:
        return lambda f: "-" if f.qp is None else fmt(f.qp)

    return [
        ("QP solve time p50 / p99 / max (us, wall)",
         qp(lambda q: f"{q.solve_time_p50_us:.0f} / {q.solve_time_p99_us:.0f} / {q.solve_time_max_us:.0f}")),
        ("QP iterations mean / max, solves not optimal",
         qp(lambda q: f"{q.iterations_mean:.2f} / {q.iterations_max}, {q.not_optimal} of {q.solves}")),
        ("safe moves, fallback cycles, integrity errors",
         lambda f: f"{'-' if f.qp is None else f.qp.safe_moves}, {f.fallback_cycles}, {f.integrity_errors}"),
        ("wall time of the run (s)", lambda f: f"{f.wall_time_s:.1f}"),
    ]


def scenario_table(report) -> str:
    """One scenario (a :class:`fieldloop.fuel_economy.ScenarioReport`) as a Markdown table."""
    strategies = report.strategies
    lines = [f"scenario {report.name}: {report.description}", "",
             "| | " + " | ".join(f.label for f in strategies) + " |",
             "|---|" + "---|" * len(strategies)]
    for label, cell in _fuel_rows(report) + _excursion_rows() + _constraint_rows(report) + _band_rows(report) \
            + _qp_rows():
        lines.append(f"| {label} | " + " | ".join(cell(f) for f in strategies) + " |")
    return "\n".join(lines)


def format_table(report) -> str:
    """Every scenario of a :class:`fieldloop.fuel_economy.FuelEconomyReport`, one table each."""
    head = "fuel-economy: purchased natural gas with the coker off-gas a limited by-product, virtual time\n\n"
    return head + "\n\n".join(scenario_table(s) for s in report.scenarios)
