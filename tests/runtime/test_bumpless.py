"""Bumpless transfer on the boiler in virtual time, against a naive switch that must bump.

Requirement: at steady state a switch changes each output by less than 1e-6 of its
range in the switching cycle; during a transient no output step at the switch exceeds the
larger of du_max and the step the outgoing source made in the previous cycle. The rate
limiter would turn any bump into a ramp of du_max per cycle and hide it, so the transient
cases run with the limiter opened (du_max ten times each output's range) and judge the step
against the baseline file's du_max: what is measured is the transfer mechanism alone.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from fieldloop.drill_file import parse_drill
from fieldloop.drills import run_drill
from protocol.coefficients import dump_coefficients, seal

REPO = Path(__file__).resolve().parents[2]
PI = REPO / "examples" / "boiler_pi.json"
HIGH = REPO / "examples" / "boiler_pi_high_load.json"
BASE_DU = np.array(json.loads(PI.read_text())["limits"]["du_max"])
RANGE = np.array([163.83, 1.6383, 8.1915])  # actuator signals' DBC ranges
SWITCH_MIN = 40.0  # 30 min after a 30 kpph load step: settled
TRANSIENT_MIN = 41.0  # one minute into a second, 20 kpph, load step


def _variant(src: Path, dst: Path, open_limits: bool = False, overlap: float = 0.0) -> Path:
    """A copy of a coefficient file; optionally with the rate limiter opened, or with the
    firing rate also seeing steam temperature (a MIMO, overlapping-structured controller)."""
    doc = json.loads(src.read_text())
    doc.pop("sha256")
    if open_limits:
        doc["limits"]["du_max"] = list(10.0 * RANGE)
    if overlap:
        doc["controller"]["D"][1][2] = overlap  # firing rate per degC of steam temperature error
        doc["metadata"]["method"] = "pi-with-overlap"
    dump_coefficients(seal(doc), dst)
    return dst


def _drill(tmp_path, controllers, events, minutes, active=None):
    ctl = {name: str(p) for name, p in controllers.items()}
    if active:
        ctl["active"] = active
    loads = [{"at_min": 10, "load_step_kpph": 30}, {"at_min": 40, "load_step_kpph": 20}]
    return parse_drill({"name": "bumpless", "minutes": minutes, "controllers": ctl,
                        "events": [e for e in loads if e["at_min"] < minutes] + events, "expect": {"max_deviation": {"DrumLevel": 0.3}}}, base=tmp_path)


def _switch_step(run, at_min):
    """|u(k) - u(k-1)| at the cycle the action took effect, and the outgoing step before."""
    k = int(round(at_min * 60.0 / run.supervisor.Ts))
    u = run.log.view("u")
    return np.abs(u[k] - u[k - 1]), np.abs(u[k - 1] - u[k - 2])


def _steady_ok(step):
    return bool(np.all(step < 1e-6 * RANGE))


def _transient_ok(step, before):
    return bool(np.all(step <= np.maximum(BASE_DU, before) + 1e-12))


SELECT_HIGH = [{"at_min": None, "command": {"op": "select_controller", "name": "high"}}]


def _at(events, minute):
    return [dict(e, at_min=minute) for e in events]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bumpless")
    return {
        "pi_open": _variant(PI, d / "pi_open.json", open_limits=True),
        "high_open": _variant(HIGH, d / "high_open.json", open_limits=True),
        "mimo": _variant(HIGH, d / "mimo.json", overlap=-2e-4),
        "mimo_open": _variant(HIGH, d / "mimo_open.json", open_limits=True, overlap=-2e-4),
    }


@pytest.mark.parametrize("tracking", [True, False], ids=["bumpless", "naive"])
def test_controller_a_to_b_at_steady_state(db, tmp_path, tracking):
    drill = _drill(tmp_path, {"pi": PI, "high": HIGH}, _at(SELECT_HIGH, SWITCH_MIN), SWITCH_MIN + 2)
    step, _ = _switch_step(run_drill(drill, db, tracking=tracking), SWITCH_MIN)
    assert _steady_ok(step) is tracking, step


@pytest.mark.parametrize("tracking", [True, False], ids=["bumpless", "naive"])
def test_controller_a_to_b_during_a_transient(db, tmp_path, files, tracking):
    drill = _drill(tmp_path, {"pi": files["pi_open"], "high": files["high_open"]},
                   _at(SELECT_HIGH, TRANSIENT_MIN), TRANSIENT_MIN + 2)
    step, before = _switch_step(run_drill(drill, db, tracking=tracking), TRANSIENT_MIN)
    assert _transient_ok(step, before) is tracking, (step, before)


MANUAL_THEN_AUTO = [
    {"at_min": 20, "command": {"op": "set_mode", "loop": "FiringRate", "mode": "MANUAL"}},
    {"at_min": 21, "command": {"op": "set_manual_output", "loop": "FiringRate", "value": 0.45}},
    {"at_min": 30, "command": {"op": "set_mode", "loop": "FiringRate", "mode": "AUTO"}},
]  # in MANUAL at 0.45 the header pressure runs off its setpoint: a transient at the switch


@pytest.mark.parametrize("tracking", [True, False], ids=["bumpless", "naive"])
def test_manual_to_auto_after_the_operator_moved_the_output(db, tmp_path, files, tracking):
    drill = _drill(tmp_path, {"pi": files["pi_open"]}, MANUAL_THEN_AUTO, 32)
    step, before = _switch_step(run_drill(drill, db, tracking=tracking), 30)
    assert _transient_ok(step, before) is tracking, (step, before)


def test_auto_to_manual_starts_from_the_applied_output(db, tmp_path, files):
    drill = _drill(tmp_path, {"pi": files["pi_open"]}, MANUAL_THEN_AUTO[:1], 22)
    step, before = _switch_step(run_drill(drill, db), 20)
    assert _transient_ok(step, before)
    assert step[1] == 0.0


@pytest.mark.parametrize("tracking", [True, False], ids=["bumpless", "naive"])
def test_decentralized_to_mimo_and_back(db, tmp_path, files, tracking):
    events = [{"at_min": TRANSIENT_MIN, "command": {"op": "select_controller", "name": "mimo"}},
              {"at_min": TRANSIENT_MIN + 3, "command": {"op": "select_controller", "name": "pi"}}]
    drill = _drill(tmp_path, {"pi": files["pi_open"], "mimo": files["mimo_open"]}, events, TRANSIENT_MIN + 5)
    run = run_drill(drill, db, tracking=tracking)
    ok = [_transient_ok(*_switch_step(run, m)) for m in (TRANSIENT_MIN, TRANSIENT_MIN + 3)]
    assert all(ok) is tracking, ok


def test_the_mimo_controller_owns_firing_and_spray_as_one_group(db, tmp_path, files):
    events = [{"at_min": 5, "command": {"op": "select_controller", "name": "mimo"}},
              {"at_min": 7, "command": {"op": "set_mode", "loop": "SprayFlow", "mode": "MANUAL"}}]
    run = run_drill(_drill(tmp_path, {"pi": PI, "mimo": files["mimo"]}, events, 8), db)
    modes = run.log.view("mode")[-1]
    assert list(modes) == [2, 1, 1]  # level AUTO; firing and spray MANUAL together


def test_fallback_to_auto_on_recovery_is_bumpless(db, tmp_path, files):
    events = [{"at_min": 40.5, "fault": "sensor_fail", "target": "HeaderPressure", "until_min": 41.5}]
    run = run_drill(_drill(tmp_path, {"pi": files["pi_open"]}, events, 46), db)
    back = next(e for e in run.supervisor.events if e.kind == "mode" and "-> AUTO" in e.detail)
    step, before = _switch_step(run, back.cycle * run.supervisor.Ts / 60.0)
    assert _transient_ok(step, before), (step, before)


MPC = REPO / "examples" / "boiler_mpc_firing.json"


@pytest.mark.parametrize("tracking", [True, False], ids=["bumpless", "naive"])
def test_lti_to_laguerre_mpc_and_back_at_steady_state(db, tmp_path, tracking):
    events = [{"at_min": SWITCH_MIN, "command": {"op": "select_controller", "name": "mpc"}},
              {"at_min": SWITCH_MIN + 5, "command": {"op": "select_controller", "name": "pi"}}]
    drill = _drill(tmp_path, {"pi": PI, "mpc": MPC}, events, SWITCH_MIN + 6)
    run = run_drill(drill, db, tracking=tracking)
    to_mpc, _ = _switch_step(run, SWITCH_MIN)
    assert _steady_ok(to_mpc) is tracking, to_mpc
    if tracking:  # the way back, after 5 min under MPC (30 kpph disturbance settled by then)
        back, before = _switch_step(run, SWITCH_MIN + 5)
        assert _transient_ok(back, before), (back, before)


def test_every_cycle_records_the_qp_of_the_loop_that_runs_mpc(db, tmp_path):
    events = [{"at_min": 2, "command": {"op": "select_controller", "name": "mpc"}}]
    run = run_drill(_drill(tmp_path, {"pi": PI, "mpc": MPC}, events, 12), db)
    k = int(2 * 60 / run.supervisor.Ts)
    status, iters, solve = (run.log.view(c) for c in ("solver_status", "solver_iterations", "solve_time"))
    assert np.all(iters[:k] == 0) and np.all(solve[:k] == 0)  # PI: no solver
    assert np.all(solve[k + 1:, 1] > 0) and np.all(iters[k + 1:, [0, 2]] == 0)  # firing loop only
    run.log.write_csv(tmp_path / "c.csv")
    assert "qp_iterations_FiringRate" in (tmp_path / "c.csv").read_text().splitlines()[0]
