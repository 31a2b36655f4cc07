"""Scenario fuel-economy: the coefficient files, the constrained MPC in HIL on the
multi-boiler plant (virtual time, python-can virtual bus, the runtime's CanIO, Supervisor and
executor), the saving and its report. The full 60-minute figures are in docs/fuel_economy.md;
these runs are shorter."""

import json
from pathlib import Path

import numpy as np
import pytest

from design.plants.boiler_mpc import boiler_mpc_plant
from design.laguerre.scaled import design_scaled_mpc, scaled_plant
from design.laguerre.synthesis import MpcDesignError, MpcTuning, design_laguerre_mpc
from design.closed_loop import SCHUR_MARGIN
from design.plants.multi_boiler_mpc import TS, build_multi_boiler_mpc_document, pi_closed_loop, single_cv_alternative
from design.plants.multi_boiler_pi import build_multi_boiler_pi_document
from fieldloop.fuel_economy import (
    THESIS_SAVING_PERCENT, format_table, load_cases, run_case, run_fuel_economy, saving_percent,
)
from runtime.modes import Fault, LoopMode
from runtime.mpc import MpcKernel
from simplant.multi_boiler import CO_FIRING_LIMITS, MultiBoilerHeader
from simplant.multi_boiler_node import load_multi_boiler_database
from simplant.node import LoadStep
from tests.numerics import assert_mpc_controller_reproduced

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DU_MAX = CO_FIRING_LIMITS.rate_per_s * TS  # 0.016 per 6 s sample
GRID = 1e-4  # COFiring's resolution: the supervisor rounds every output to it


@pytest.fixture(scope="module")
def db():
    return load_multi_boiler_database()


@pytest.fixture(scope="module")
def cases(db):
    return load_cases(db)


@pytest.fixture(scope="module")
def pi_ub(cases):
    return cases[1]["pi"]


# --- the coefficient files -------------------------------------------------------------------


def test_shipped_pi_without_co_loops_is_what_the_emitter_builds(pi_ub):
    document = build_multi_boiler_pi_document(co_steam_flow=False)
    c = document["controller"]
    for key in ("A", "B", "C", "D", "Kaw"):
        assert getattr(pi_ub.controller, key) == pytest.approx(np.array(c[key]), abs=1e-15), key
    assert [b.signal for b in pi_ub.outputs] == [b["signal"] for b in document["bindings"]["outputs"]]


def test_pi_without_co_loops_leaves_exactly_the_cofiring_frame(pi_ub, db):
    bound = {b.signal for b in pi_ub.outputs}
    assert not any(s.startswith("COFiring.") for s in bound)
    assert len(bound) == 13 and not any(b.name.endswith("steam_flow") for b in pi_ub.inputs)
    assert pi_ub.metadata["design"]["checks"]["closed_loop_spectral_radius"] < 1.0


def test_shipped_mpc_is_what_the_emitter_builds_from_the_shipped_pi(cases):
    mpc = cases[1]["mpc"]
    document = build_multi_boiler_mpc_document(cases[1]["pi"])
    shipped = json.loads((EXAMPLES / "multi_boiler_mpc.json").read_text(encoding="utf-8"))
    assert_mpc_controller_reproduced(document["controller"], shipped["controller"], shipped["metadata"]["design"]["checks"])
    assert mpc.metadata["design"]["pi_set"]["sha256"] == cases[1]["pi"].sha256


def test_mpc_owns_the_cofiring_frame_with_the_burners_limits(cases):
    mpc = cases[1]["mpc"]
    assert [b.signal for b in mpc.outputs] == ["COFiring.CO1FiringRate", "COFiring.CO2FiringRate"]
    assert [b.signal for b in mpc.inputs] == ["UB1Sensors.GasFlow", "CO2Sensors.SteamFlow"]
    assert list(mpc.u_min) == [0.25, 0.25] and list(mpc.u_max) == [1.0, 1.0]
    assert list(mpc.du_max) == pytest.approx([0.016, 0.016], abs=1e-15)
    assert list(mpc.setpoints) == pytest.approx([0.4, 375.0])


def test_the_mpc_design_checks_the_whole_loop_and_records_the_rejected_arrangements(cases):
    design = cases[1]["mpc"].metadata["design"]
    assert design["checks"]["plant_loop_spectral_radius"] < 1.0
    assert design["checks"]["plant_loop_dc_gain_error"] < 1e-6
    step = design["linear_load_step"]["with_mpc"]
    assert abs(step["ub1_gas_flow"]["final_deviation"]) < 1e-4  # the gas goes back: CO1 took the load
    assert abs(design["linear_load_step"]["pi_alone_co_firing_held"]["ub1_gas_flow"]["final_deviation"]) > 0.03
    # Two integrators on the header pressure: the load split is left to an eigenvalue at 1.
    assert design["rejected_header_pressure_mpc"]["design_plant_loop_spectral_radius"] < 1.0 - SCHUR_MARGIN
    assert design["rejected_header_pressure_mpc"]["combined_loop_spectral_radius"] == pytest.approx(1.0, abs=1e-9)
    assert "stability margin" in design["rejected_header_pressure_mpc"]["refused"]
    assert "stability margin" in design["rejected_gas_flow_only_mpc"]["refused"]


def test_an_uncontrolled_integrator_is_refused_with_the_margin_not_solved(cases):
    # The gas-only arrangement leaves the CO1-CO2 difference to an eigenvalue at exactly 1,
    # which eigvals puts at 1 +- 1e-13 depending on the BLAS kernels: the check refuses it by
    # the stability margin on every machine, and never solves the singular I - Acl.
    verdict = single_cv_alternative(pi_closed_loop(cases[1]["pi"], MultiBoilerHeader(), TS))
    assert verdict["plant_loop_spectral_radius"] == pytest.approx(1.0, abs=1e-9)
    assert f"not below 1 - {SCHUR_MARGIN:g} (the stability margin)" in verdict["refused"]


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


def test_an_mv_the_pi_set_drives_is_refused(cases):
    with pytest.raises(ValueError, match="driven by the PI set"):
        pi_closed_loop(cases[0]["pi"], MultiBoilerHeader(), TS)  # the baseline drives the CO firing


# --- HIL: the constrained MPC on the multi-boiler plant --------------------------------------


@pytest.fixture(scope="module")
def hard_run(db, cases):
    # +300 kpph at minute 1 (the CO1 ramp hits the rate limit), then -450 at minute 10 (the
    # firing rates hit their 0.25 floor): both kinds of constraint active in 20 minutes.
    return run_case("mpc", db, cases[1], 20.0, (LoadStep(60.0, 300.0), LoadStep(600.0, -450.0)))


def _co_columns(run):
    return [run.outputs.index(s) for s in ("COFiring.CO1FiringRate", "COFiring.CO2FiringRate")]


def test_mpc_commands_stay_within_the_firing_limits_and_reach_them(hard_run):
    u = hard_run.log.view("u")[:, _co_columns(hard_run)]
    du = np.diff(u, axis=0)
    assert u.min() >= 0.25 - 1e-12 and u.max() <= 1.0 + 1e-12
    assert np.abs(du).max() <= DU_MAX + 1e-9
    assert (np.abs(du) >= DU_MAX - 1e-9).sum() > 20  # the rate limit was active
    assert (u <= 0.25 + 1e-12).sum() > 10  # and the floor


def test_the_burners_applied_firing_stays_within_limits(hard_run):
    co = hard_run.firing[:, 3:]
    assert co.min() >= 0.25 - 1e-12 and co.max() <= 1.0 + 1e-12
    assert np.abs(np.diff(co, axis=0)).max() <= DU_MAX + 1e-9


def test_the_qp_solved_every_cycle_no_safe_move_no_fallback(hard_run):
    assert hard_run.safe_moves == 0
    assert not (hard_run.log.view("faults") & int(Fault.SAFE_MOVE)).any()
    assert not (hard_run.log.view("mode") == LoopMode.FALLBACK).any()
    assert hard_run.integrity_errors == 0


def test_the_mpc_itself_respects_the_limits_the_supervisor_never_cut_a_move(hard_run, cases):
    # Replay the run's measurements through a fresh kernel built from the same file: its raw
    # output is what the supervisor got from the MPC each cycle.
    coeffs = cases[1]["mpc"]
    kernel = MpcKernel(coeffs)
    inputs = [hard_run.inputs.index(b.signal) for b in coeffs.inputs]
    cols = _co_columns(hard_run)
    y, r, u = hard_run.log.view("y")[:, inputs], hard_run.log.view("setpoint")[:, inputs], hard_run.log.view("u")[:, cols]
    raw = np.empty_like(u)
    kernel.align(np.round(np.array(coeffs.u0) / GRID) * GRID, y[0], r[0])  # the supervisor starts from the feedback
    for k in range(len(u)):
        raw[k] = kernel.step(y[k], r[k])
        kernel.commit(u[k])
    assert kernel.safe_moves == 0
    prev = np.vstack([np.round(np.array(coeffs.u0) / GRID) * GRID, u[:-1]])
    assert np.abs(raw - prev).max() <= DU_MAX * (1 + 1e-9)
    assert raw.min() >= 0.25 - 1e-12 and raw.max() <= 1.0 + 1e-12
    assert np.abs(raw - u).max() <= GRID / 2 + 1e-12  # applied = the MPC's move, rounded to the frame


# --- the scenario's figures -------------------------------------------------------------------


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    return run_fuel_economy(out_dir=tmp_path_factory.mktemp("fuel"), minutes=30.0)


def test_the_mpc_case_saves_natural_gas(report):
    assert report.mpc.gas_used_pu_s < report.baseline.gas_used_pu_s
    assert report.saving_percent > 5.0  # measured 7.79 % over 30 min (8.05 % over 60)
    assert report.extra_gas_saving_percent > 80.0  # the CO boilers took the step


def test_the_baseline_co_steam_stays_at_750_kpph(report):
    b = report.baseline
    assert b.co_steam_kpph_final == pytest.approx(750.0, abs=3.0)  # 748.5 at 30 min, 749.9 at 60
    assert 700.0 < b.co_steam_kpph_min and b.co_steam_kpph_max < 800.0  # transient through the line law
    assert b.co_firing_min >= 0.25 and b.co_firing_largest_step <= DU_MAX


def test_the_mpc_case_returns_the_gas_and_the_header(report):
    m = report.mpc
    assert m.gas_flow_final_pu == pytest.approx(m.gas_flow_before_pu, abs=2e-3)
    assert abs(m.header_final_deviation_mpa) < 0.005
    assert abs(m.header_peak_deviation_mpa) < abs(report.baseline.header_peak_deviation_mpa)
    assert m.safe_moves == 0 and m.fallback_cycles == 0 and m.integrity_errors == 0


def test_the_report_has_the_table_the_json_and_the_plot(report):
    table = format_table(report)
    assert f"thesis {THESIS_SAVING_PERCENT:g} %" in table and f"{report.saving_percent:.2f} % saved" in table
    assert "header IAE" in table and "header peak deviation" in table
    data = json.loads(Path(report.files["report"]).read_text())
    assert data["saving_percent"] == pytest.approx(report.saving_percent)
    assert data == json.loads(json.dumps(report.as_dict()))
    png = Path(report.files["plot"]).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_a_saving_needs_a_positive_baseline():
    assert saving_percent(200.0, 150.0) == pytest.approx(25.0)
    with pytest.raises(ValueError, match="baseline"):
        saving_percent(0.0, 1.0)


def test_a_run_must_contain_the_step():
    with pytest.raises(ValueError, match="minutes"):
        run_fuel_economy(minutes=2.0, step_minute=2.0)


def test_hil_runs_the_scenario_from_the_command_line(tmp_path):
    import json as _json

    from click.testing import CliRunner

    from fieldloop_cli.main import cli

    result = CliRunner().invoke(cli, ["hil", "--scenario", "fuel-economy", "--minutes", "8", "--json",
                                      "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    report = _json.loads((tmp_path / "fuel_economy.json").read_text())
    assert report["minutes"] == 8 and report["saving_percent"] > 0 and report["thesis_saving_percent"] == 11.5
    assert (tmp_path / "fuel_economy.png").stat().st_size > 10_000
