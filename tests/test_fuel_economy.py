"""Scenario fuel-economy: the coefficient files of the three strategies, the off-gas
accounting, and the strategies in HIL on the multi-boiler plant (virtual time, python-can
virtual bus, the runtime's CanIO, Supervisor and executor). The day-long runs are slow and
run once per session; the 4-hour day and the 60-minute thesis figures are in
docs/fuel_economy.md, these runs are shorter."""

import functools
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.plants.boiler_mpc import boiler_mpc_plant
from design.laguerre.scaled import design_scaled_mpc, scaled_plant
from design.laguerre.synthesis import MpcDesignError, MpcTuning, design_laguerre_mpc
from design.closed_loop import SCHUR_MARGIN
from design.plants.multi_boiler_mpc import TS, build_multi_boiler_mpc_document, pi_closed_loop, single_cv_alternative
from design.plants.multi_boiler_pi import OFFGAS_SURPLUS_SETPOINT, build_multi_boiler_pi_document
from fieldloop.fuel_economy import THESIS_SAVING_PERCENT, format_table, run_fuel_economy, run_scenario
from fieldloop.fuel_figures import saving_percent
from fieldloop.fuel_scenario import day_scenario, thesis_scenario
from fieldloop.fuel_strategies import load_controllers, strategy
from runtime.modes import Fault, LoopMode
from simplant.multi_boiler import BOILERS, CO_BOILERS, CO_FIRING_LIMITS, FUEL_GAIN, MultiBoilerHeader, OffGasSupply
from simplant.multi_boiler_node import load_multi_boiler_database
from tests.numerics import assert_mpc_controller_reproduced, assert_normwise_close, sum_rel

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DU_MAX = CO_FIRING_LIMITS.rate_per_s * TS  # 0.016 per 6 s sample
GRID = 1e-4  # COFiring's resolution: the supervisor rounds every output to it
TEST_DAY_HOURS = 1.0  # the day's events compressed into 1 plant hour (docs: 4)


@pytest.fixture(scope="module")
def db():
    return load_multi_boiler_database()


@pytest.fixture(scope="module")
def mpc_case(db):
    return load_controllers(db, strategy("mpc"))


@pytest.fixture(scope="module")
def pi_ub(mpc_case):
    return mpc_case["pi"]


# --- the coefficient files -------------------------------------------------------------------


@pytest.mark.parametrize("co_loops, name", [("none", "multi_boiler_pi_ub.json"), ("offgas", "multi_boiler_pi_offgas.json")])
def test_shipped_pi_sets_are_what_the_emitter_builds(db, co_loops, name):
    from protocol.coefficients import load_coefficients

    shipped = load_coefficients(EXAMPLES / name, db=db)
    document = build_multi_boiler_pi_document(co_loops=co_loops)
    c = document["controller"]
    for key in ("A", "B", "C", "D", "Kaw"):
        assert getattr(shipped.controller, key) == pytest.approx(np.array(c[key]), abs=1e-15), key
    assert [b.signal for b in shipped.outputs] == [b["signal"] for b in document["bindings"]["outputs"]]


def test_pi_without_co_loops_leaves_exactly_the_cofiring_frame(pi_ub):
    bound = {b.signal for b in pi_ub.outputs}
    assert not any(s.startswith("COFiring.") for s in bound)
    assert len(bound) == 13 and not any(b.name.endswith("steam_flow") for b in pi_ub.inputs)
    assert pi_ub.metadata["design"]["checks"]["closed_loop_spectral_radius"] < 1.0


def test_the_offgas_master_moves_both_co_firing_rates_alike_toward_the_economic_setpoint(db):
    pi = load_controllers(db, strategy("supervisory"))["pi"]
    i = [b.signal for b in pi.inputs].index("OffGasSensors.Surplus")
    rows = [[b.signal for b in pi.outputs].index(f"COFiring.{b.upper()}FiringRate") for b in CO_BOILERS]
    assert pi.setpoints[i] == OFFGAS_SURPLUS_SETPOINT < 0  # a small co-firing margin, never flaring
    assert pi.controller.D[rows[0], i] == pi.controller.D[rows[1], i] < 0  # an excess makes e = r - surplus < 0: more firing
    assert pi.metadata["design"]["checks"]["closed_loop_spectral_radius"] < 1.0


def test_shipped_mpc_is_what_the_emitter_builds_from_the_shipped_pi(mpc_case):
    document = build_multi_boiler_mpc_document(mpc_case["pi"])
    shipped = json.loads((EXAMPLES / "multi_boiler_mpc.json").read_text(encoding="utf-8"))
    assert_mpc_controller_reproduced(document["controller"], shipped["controller"], shipped["metadata"]["design"]["checks"])
    made, held = document["controller"]["output_constraints"], shipped["controller"]["output_constraints"]
    for key in ("outputs", "y_min", "y_max", "weight", "instants"):
        assert made[key] == held[key], key
    horizon_rel = sum_rel(int(shipped["controller"]["Np"]) * len(shipped["controller"]["A"]))
    for key in ("M_y", "P_y"):  # sums over the band instants, as M_u's over the input instants
        assert_normwise_close(made[key], held[key], horizon_rel, key)
    assert mpc_case["mpc"].metadata["design"]["pi_set"]["sha256"] == mpc_case["pi"].sha256


def test_mpc_owns_the_cofiring_frame_with_the_burners_limits_and_the_economic_setpoints(mpc_case):
    mpc = mpc_case["mpc"]
    assert [b.signal for b in mpc.outputs] == ["COFiring.CO1FiringRate", "COFiring.CO2FiringRate"]
    assert [b.signal for b in mpc.inputs] == ["OffGasSensors.Surplus", "OffGasSensors.SteamSplit",
                                              "CO1Sensors.DrumLevel", "CO2Sensors.DrumLevel",
                                              "CO1Sensors.SteamTemp", "CO2Sensors.SteamTemp"]
    assert list(mpc.u_min) == [0.25, 0.25] and list(mpc.u_max) == [1.0, 1.0]
    assert list(mpc.du_max) == pytest.approx([0.016, 0.016], abs=1e-15)
    assert list(mpc.setpoints)[:2] == pytest.approx([OFFGAS_SURPLUS_SETPOINT, 0.0])


def test_the_mpc_bands_the_co_drum_levels_and_steam_temperatures_it_does_not_track(mpc_case):
    c = mpc_case["mpc"].controller
    bands = c.bands
    assert bands.names == ("co1_drum_level", "co2_drum_level", "co1_steam_temperature", "co2_steam_temperature")
    assert list(bands.y_min) == [0.9, 0.9, 495.0, 495.0] and list(bands.y_max) == [1.1, 1.1, 505.0, 505.0]
    n = c.n_plant_states
    # Tracking weight 0: the band outputs' estimate moves nothing, their setpoints are unused.
    assert not np.any(c.Psi[:, [n + i for i in bands.outputs]])
    assert mpc_case["mpc"].metadata["design"]["band_rows_check_error"] < 1e-9


def test_the_mpc_design_checks_the_whole_loop_and_records_the_rejected_arrangements(mpc_case):
    design = mpc_case["mpc"].metadata["design"]
    assert design["checks"]["plant_loop_spectral_radius"] < 1.0
    assert design["checks"]["plant_loop_dc_gain_error"] < 1e-6
    step = design["linear_offgas_step"]
    assert abs(step["with_mpc"]["offgas_surplus"]["final_deviation"]) < 1e-4  # the CO boilers follow the off-gas
    held = step["pi_alone_co_firing_held"]
    assert held["offgas_surplus"]["final_deviation"] == pytest.approx(held["size"])  # nothing follows it
    assert abs(step["with_mpc"]["co_steam_split"]["peak_deviation"]) < 1.0  # kpph: shared alike
    # Two integrators on the header pressure: the load split is left to an eigenvalue at 1.
    assert design["rejected_header_pressure_mpc"]["design_plant_loop_spectral_radius"] < 1.0 - SCHUR_MARGIN
    assert design["rejected_header_pressure_mpc"]["combined_loop_spectral_radius"] == pytest.approx(1.0, abs=1e-9)
    assert "stability margin" in design["rejected_header_pressure_mpc"]["refused"]
    assert "stability margin" in design["rejected_gas_flow_only_mpc"]["refused"]


def test_an_uncontrolled_integrator_is_refused_with_the_margin_not_solved(pi_ub):
    # The balance-only arrangement leaves the CO1-CO2 difference to an eigenvalue at exactly 1,
    # which eigvals puts at 1 +- 1e-13 depending on the BLAS kernels: the check refuses it by
    # the stability margin on every machine, and never solves the singular I - Acl.
    verdict = single_cv_alternative(pi_closed_loop(pi_ub, MultiBoilerHeader(), TS))
    assert verdict["plant_loop_spectral_radius"] == pytest.approx(1.0, abs=1e-9)
    assert f"not below 1 - {SCHUR_MARGIN:g} (the stability margin)" in verdict["refused"]


# --- the off-gas supply and its accounting -----------------------------------------------------


@pytest.mark.parametrize("points, match", [
    (((0.0, 0.5), (0.0, 0.6)), r"points\[1\]: times must increase"),
    (((0.0, -0.1),), r"points\[0\]: availability must be >= 0"),
    (((0.0, float("nan")),), r"points\[0\]: expected \(t_s, pu\)"),
    (((0.0,),), r"points\[0\]"),
])
def test_a_bad_offgas_profile_is_refused_naming_the_point(points, match):
    with pytest.raises(ValueError, match=match):
        OffGasSupply(points)


def test_an_offgas_profile_is_linear_between_points_and_constant_beyond():
    supply = OffGasSupply(((60.0, 0.8), (120.0, 0.4)))
    assert supply.available(0.0, 0.66) == 0.8 and supply.available(600.0, 0.66) == 0.4
    assert supply.available(90.0, 0.66) == pytest.approx(0.6, abs=1e-12)
    assert OffGasSupply().available(90.0, 0.66) == 0.66  # none declared: the nominal use


@functools.cache
def _model() -> MultiBoilerHeader:
    return MultiBoilerHeader()  # frozen; its operating point is solved once


@settings(max_examples=100, deadline=None)
@given(co=st.lists(st.floats(0.0, 1.2), min_size=2, max_size=2), available=st.floats(0.0, 3.0))
def test_fuel_use_splits_the_co_fuel_into_offgas_and_purchased_gas(co, available):
    model = _model()
    x = np.array(model.operating_point().x)
    for j, v in enumerate(co):
        x[12 * (3 + j) + 4] = v * FUEL_GAIN
    ub, co_gas, burned, flared = model.fuel_use(x, available)
    assert burned <= available + 1e-12 and co_gas >= 0.0 and flared >= 0.0
    assert co_gas + burned == pytest.approx(sum(co), abs=1e-12)  # the CO burners' fuel, one or the other gas
    assert burned + flared == pytest.approx(available, abs=1e-12)


def test_the_day_has_every_event_inside_it_and_a_shortfall_below_the_burners_floor():
    day = day_scenario(TEST_DAY_HOURS)
    assert len(day.load.load_steps) == 5 and all(0 < s.time_s < day.duration_s for s in day.load.load_steps)
    assert sum(s.delta_kpph for s in day.load.load_steps) == 0.0  # back to the night's load
    lowest = min(p[1] for p in day.offgas.points)
    assert lowest < 2 * CO_FIRING_LIMITS.minimum  # the burners must co-fire gas to stay lit
    assert all(t < day.duration_s for t, _ in day.offgas.points)
    with pytest.raises(ValueError, match="hours"):
        day_scenario(25.0)


def test_the_thesis_case_supplies_the_offgas_for_the_step_on_the_co_boilers():
    model = MultiBoilerHeader()
    thesis = thesis_scenario(10.0, model)
    nominal = model.operating_point().d[1]
    extra = thesis.offgas.available(0.0, nominal) - nominal
    assert 0.05 < extra < 0.12  # pu: 100 kpph at about 143 kg/s of steam per unit of CO firing
    assert thesis.window_start_s == 120.0


def test_a_saving_needs_a_positive_baseline():
    assert saving_percent(200.0, 150.0) == pytest.approx(25.0)
    with pytest.raises(ValueError, match="baseline"):
        saving_percent(0.0, 1.0)


def test_unknown_scenarios_are_refused():
    with pytest.raises(ValueError, match="scenarios"):
        run_fuel_economy(scenarios=("week",))


# --- design.laguerre.scaled ------------------------------------------------------------------


# A small plant with two CVs of different units (the boiler: level in m, header in MPa).
SMALL_TUNING = MpcTuning(a=(0.7,), N=(6,), Np=100, R=(1e-3, 0.3), q_weights=(1.0, 1.0))


@pytest.fixture(scope="module")
def small_plant():
    return boiler_mpc_plant(("feedwater_flow", "firing_rate"), ("drum_level", "header_pressure"), TS)


def test_scaled_design_with_unit_scale_is_the_plain_design(small_plant):
    plain = design_laguerre_mpc(small_plant, SMALL_TUNING)
    scaled = design_scaled_mpc(small_plant, SMALL_TUNING, (1.0, 1.0))
    for key in ("K", "Kf", "Psi", "Omega"):
        assert getattr(scaled, key) == pytest.approx(getattr(plain, key), rel=1e-12, abs=1e-15), key


def test_scaling_the_cvs_changes_the_estimator_but_not_the_cost(small_plant):
    # Q on scaled outputs is Q with q * s^2 on the signals: the same control law; the Kalman
    # noise per scaled unit is what differs.
    s = np.array([100.0, 1000.0])  # 1 cm of level, 1 kPa of header per scaled unit
    scaled = design_scaled_mpc(small_plant, SMALL_TUNING, tuple(s))
    t = SMALL_TUNING
    plain = design_laguerre_mpc(small_plant, MpcTuning(a=t.a, N=t.N, Np=t.Np, R=t.R, q_weights=tuple(s**2)))
    assert scaled.K == pytest.approx(plain.K, rel=1e-7, abs=1e-9 * np.abs(plain.K).max())
    assert not np.allclose(scaled.Kf, plain.Kf, rtol=1e-3)
    assert scaled.checks["unscaled_plant_loop_spectral_radius"] == pytest.approx(
        scaled.checks["plant_loop_spectral_radius"], abs=1e-9)
    assert scaled.model.A == pytest.approx(plain.model.A, abs=0.0)


@pytest.mark.parametrize("scale", [(1.0,), (1.0, 0.0), (1.0, float("nan")), (-1.0, 1.0)])
def test_a_bad_output_scale_is_refused_naming_the_field(small_plant, scale):
    with pytest.raises(MpcDesignError, match="output_scale"):
        scaled_plant(small_plant, scale)


def test_an_mv_the_pi_set_drives_is_refused(db):
    baseline = load_controllers(db, strategy("pi"))["pi"]
    with pytest.raises(ValueError, match="driven by the PI set"):
        pi_closed_loop(baseline, MultiBoilerHeader(), TS)  # the baseline drives the CO firing


# --- HIL: a short thesis case (fast) ----------------------------------------------------------


@pytest.fixture(scope="module")
def short_thesis(db):
    return run_scenario(db, thesis_scenario(6.0))


def test_every_strategy_burns_what_the_accounting_says_and_reports_every_boiler(short_thesis):
    report, runs = short_thesis
    assert [f.strategy for f in report.strategies] == ["pi", "supervisory", "mpc"]
    for f in report.strategies:
        assert abs(f.balance_error_pu_s) <= 1e-9 * f.total_fuel_pu_s
        assert f.offgas_burned_pu_s <= f.offgas_available_pu_s * (1 + 1e-12)
        names = {e.signal for e in f.excursions}
        assert names == {"header_pressure"} | {f"{b}_{s}" for b in BOILERS
                                               for s in ("drum_level", "drum_pressure", "steam_temperature")}
        assert all(np.isfinite([e.minimum, e.maximum]).all() for e in f.excursions)


def test_the_baseline_flares_the_offgas_the_others_burn_it(short_thesis):
    report, _ = short_thesis
    pi, sup, mpc = (report.figures(n) for n in ("pi", "supervisory", "mpc"))
    assert pi.co_gas_pu_s == 0.0 and pi.offgas_flared_pu_s > 0.1 * pi.offgas_available_pu_s
    assert mpc.offgas_flared_pu_s < sup.offgas_flared_pu_s < pi.offgas_flared_pu_s


@pytest.mark.slow
def test_hil_runs_the_scenario_from_the_command_line(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from fieldloop import fuel_economy
    from fieldloop_cli.main import cli

    monkeypatch.setattr(fuel_economy, "DAY_HOURS", 0.1)  # the day's events in 6 plant minutes
    result = CliRunner().invoke(cli, ["hil", "--scenario", "fuel-economy", "--minutes", "3", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "scenario day" in result.output and "scenario thesis" in result.output
    assert f"thesis: {THESIS_SAVING_PERCENT:g} % saved" in result.output
    report = json.loads((tmp_path / "fuel_economy.json").read_text())
    assert [s["name"] for s in report["scenarios"]] == ["day", "thesis"]
    assert report["thesis_saving_percent"] == 11.5
    png = (tmp_path / "fuel_economy_day.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


# --- HIL: the day (slow, once per session) -----------------------------------------------------


@pytest.fixture(scope="module")
def day(db):
    return run_scenario(db, day_scenario(TEST_DAY_HOURS))


@pytest.mark.slow
def test_offgas_burned_never_exceeds_what_was_available_between_exchanges(day):
    _, runs = day
    for run in runs:
        burned = np.diff(run.fuel[:, 2])
        # The node integrates the profile by the trapezoid rule on every 0.5 s step: so does this
        # bound (the exchanges' own 6 s trapezoid misses a ramp's corner by up to 2e-3 pu s).
        fine = np.arange(run.t[0], run.t[-1] + 0.25, 0.5)
        a = np.array([run.scenario.offgas.available(t, float(run.offgas[0])) for t in fine])
        cumulative = np.concatenate([[0.0], np.cumsum(0.25 * (a[1:] + a[:-1]))])
        available = np.diff(np.interp(run.t, fine, cumulative))
        assert np.all(burned <= available + 1e-9), run.strategy.name


@pytest.mark.slow
def test_the_accounting_balances_over_the_day(day):
    report, _ = day
    for f in report.strategies:
        assert abs(f.total_fuel_pu_s - (f.purchased_gas_pu_s + f.offgas_burned_pu_s)) <= 1e-9 * f.total_fuel_pu_s
        assert f.offgas_burned_pu_s + f.offgas_flared_pu_s == pytest.approx(f.offgas_available_pu_s, rel=1e-12)


@pytest.mark.slow
def test_the_mpc_hits_the_burners_floor_in_the_shortfall_and_their_rate_limit(day):
    report, _ = day
    c = report.figures("mpc").constraints
    for b in CO_BOILERS:
        # The drum switch: both burners reach their minimum, briefly: the level band slows the drop.
        assert c[f"{b} firing at floor 0.25"] > 0
        assert c[f"{b} firing at rate limit {DU_MAX:g}/sample"] > 0  # the drop and the recovery
    assert report.figures("pi").constraints["co1 firing at floor 0.25"] == 0  # the baseline never gets there


@pytest.mark.slow
def test_every_band_binds_in_the_day_and_the_co_boilers_stay_inside_them(day):
    report, _ = day
    mpc = report.figures("mpc")
    for band in mpc.bands:
        assert band.active_cycles > 0, band.signal  # each band is a constraint the QP meets
        # Margins, not digits: measured 3 mm and 0.16 degC outside over this 1-hour day
        # (the nonlinear plant against the linear prediction; docs/fuel_economy.md).
        assert band.outside <= (0.01 if band.signal.endswith("level") else 1.0), band.signal
    # Without the bands the MPC swung the CO levels by 0.15 m or more; the master still does.
    assert report.figures("supervisory").bands[0].outside > 0.02


@pytest.mark.slow
def test_the_mpc_commands_stay_within_the_burners_limits(day):
    _, runs = day
    run = runs[2]
    cols = [run.outputs.index(f"COFiring.{b.upper()}FiringRate") for b in CO_BOILERS]
    u = run.log.view("u")[:, cols]
    assert u.min() >= 0.25 - 1e-12 and u.max() <= 1.0 + 1e-12
    assert np.abs(np.diff(u, axis=0)).max() <= DU_MAX + GRID / 2 + 1e-12


@pytest.mark.slow
def test_the_qp_solved_every_cycle_no_safe_move_no_fallback(day):
    report, runs = day
    qp = report.figures("mpc").qp
    assert qp.not_optimal == 0 and qp.safe_moves == 0 and qp.solves == runs[2].log.rows
    assert not (runs[2].log.view("faults") & int(Fault.SAFE_MOVE)).any()
    for f in report.strategies:
        assert f.fallback_cycles == 0 and f.integrity_errors == 0
    assert not (runs[2].log.view("mode") == LoopMode.FALLBACK).any()


@pytest.mark.slow
def test_burning_the_offgas_buys_less_gas_than_the_baseline(day):
    # Margins, not digits: measured 8.1 % (MPC) and 5.7 % (off-gas master) over this 1-hour day,
    # 8.6 % and 8.1 % over the 4-hour one (docs/fuel_economy.md).
    report, _ = day
    assert report.saving_percent("supervisory") > 3.0
    assert report.saving_percent("mpc") > 3.0
    sup, mpc = report.figures("supervisory"), report.figures("mpc")
    assert mpc.offgas_flared_pu_s < sup.offgas_flared_pu_s
    # The MPC buys no more than the classical scheme, to 0.5 % of the baseline's gas.
    assert mpc.purchased_gas_pu_s <= sup.purchased_gas_pu_s + 0.005 * report.strategies[0].purchased_gas_pu_s


@pytest.mark.slow
def test_the_co_boilers_share_the_offgas_alike(day):
    report, _ = day
    for name in ("supervisory", "mpc"):
        f = report.figures(name)
        co1, co2 = f.excursion("co1_drum_level"), f.excursion("co2_drum_level")
        assert co1.minimum == pytest.approx(co2.minimum, abs=0.01) and co1.maximum == pytest.approx(co2.maximum, abs=0.01)


@pytest.mark.slow
def test_the_table_names_every_strategy_and_the_constraints(day):
    report, _ = day

    class One:  # a FuelEconomyReport of the one scenario
        scenarios = (report,)

    table = format_table(One())
    for label in [f.label for f in report.strategies] + ["purchased natural gas", "off-gas flared", "CO2 drum level",
                                                         "firing at floor", "QP solve time",
                                                         "co1_drum_level band 0.9..1.1 m: cycles active"]:
        assert label in table
