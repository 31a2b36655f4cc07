"""runtime.mpc.MpcKernel when the QP fails: the shifted previous plan, checked against Laguerre
functions computed here independently (impulse responses of the Laguerre filters in z), the
safe move when that plan breaks a limit or is used up; and a plant feedthrough predicted
exactly by the augmented model (its B carries Dn)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from design.laguerre import MpcTuning, design_laguerre_mpc
from design.laguerre.emit import mpc_document
from design.laguerre.plant import select_plant
from design.plants.boiler_mpc import boiler_mpc_fields, boiler_mpc_plant
from protocol.coefficients import parse_coefficients, seal
from runtime.mpc import MpcKernel
from runtime.qp import DaqpSolver, QpConfig, QpSolver, QpStatus
from simplant.boiler_header import BoilerHeader

TS = 6.0
MODEL = BoilerHeader()
TUNING = MpcTuning(a=(0.7,), N=(6,), Np=100, R=(0.3,), q_weights=(1e4,))


def laguerre_impulse(a: float, N: int, steps: int) -> np.ndarray:
    """``steps x N``: ``l_i(k)``, the impulse response of
    ``sqrt(1 - a^2) / (1 - a z^-1) ((z^-1 - a) / (1 - a z^-1))^(i-1)`` (Wang 2004), by filtering."""
    x = np.zeros(steps)
    x[0] = 1.0
    out = np.empty((steps, N))
    x = lfilter([np.sqrt(1 - a * a)], [1.0, -a], x)
    for i in range(N):
        out[:, i] = x
        x = lfilter([-a, 1.0], [1.0, -a], x)
    return out


class Failing(QpSolver):
    """Every solve ends at the iteration limit."""

    def _solve(self, f, lo, hi):
        return QpStatus.ITERATION_LIMIT


@pytest.fixture(scope="module")
def firing():
    """Firing rate -> header pressure, CO-boiler limits 0.25..1, 0.016 per sample."""
    design = design_laguerre_mpc(boiler_mpc_plant(["firing_rate"], ["header_pressure"], TS, MODEL), TUNING)
    doc = mpc_document(design, TS, boiler_mpc_fields(MODEL, ["firing_rate"], ["header_pressure"], TS,
                                                     [0.25], [1.0], [0.016]))
    return parse_coefficients(seal(doc))


def _fail_from_now(kernel: MpcKernel, coeffs, how: str = "stub") -> None:
    """From now on the kernel's QP fails: a stub at its iteration limit, or DAQP allowed one
    iteration (on a QP with active constraints)."""
    c = coeffs.controller
    A = np.vstack([c.M_du, c.M_u])
    kernel.solver = Failing(c.Omega, A) if how == "stub" else DaqpSolver(c.Omega, A, iteration_limit=1)


def test_laguerre_functions_by_filtering_agree_with_the_files_constraint_rows(firing):
    """The independent functions are the ones the file's rows were built from (M_du at instants 0..9)."""
    c = firing.controller
    L = laguerre_impulse(c.a[0], c.N[0], 10)
    assert np.allclose(c.M_du, L, rtol=0, atol=1e-12)


@pytest.mark.parametrize("how, y_mpa", [("stub", 6.30), ("daqp-1-iteration", 6.30)])
def test_a_failed_qp_applies_the_previous_plans_next_moves(firing, how, y_mpa):
    r = np.array(firing.setpoints)
    k = MpcKernel(firing)
    y = np.array([y_mpa])  # 6 kPa low: the plan raises the firing rate, first at its rate limit
    u = k.step(y, r).copy()
    assert not k.safe_move
    k.commit(u)
    eta = np.array(k.plan)  # the committed plan's coefficients
    L = laguerre_impulse(firing.controller.a[0], firing.controller.N[0], 12)
    assert L[0] @ eta == pytest.approx(u[0] - firing.u0[0], abs=1e-12)  # its first move was applied
    _fail_from_now(k, firing, how)
    for j in range(1, 4):  # the plan's moves 1, 2, 3, open loop
        u_prev = k.u_prev.copy()
        u = k.step(y, r).copy()
        assert k.safe_move and k.shifted_plan and k.solver_status == QpStatus.ITERATION_LIMIT
        assert u[0] - u_prev[0] == pytest.approx(L[j] @ eta, abs=1e-12)
        k.commit(u)
    assert k.safe_moves == 3 and k.shifted_plans == 3


def test_the_shifted_plan_is_used_for_at_most_the_checked_horizon_then_the_safe_move(firing):
    r = np.array(firing.setpoints)
    k = MpcKernel(firing)
    y = np.array([6.30])
    k.commit(k.step(y, r).copy())
    _fail_from_now(k, firing)
    cap = firing.controller.instants[-1]  # 9: the plan's limits were checked that far ahead
    for _ in range(cap):
        k.commit(k.step(y, r).copy())
        assert k.shifted_plan
    k.step(y, r)
    assert k.safe_move and not k.shifted_plan  # the plan is used up: the clamped unconstrained move


def test_a_shifted_plan_that_breaks_a_limit_gives_way_to_the_clamped_move(firing):
    r = np.array(firing.setpoints)
    k = MpcKernel(firing)
    y = np.array([6.20])  # 0.1 MPa low: the plan rides the rate limit up
    k.step(y, r)
    eta = np.array(k.solver.x)  # this step's plan (an OPTIMAL solve), committed below
    top = firing.u_max[0]
    k.commit(np.array([top]))  # someone else put the firing rate at its maximum meanwhile
    L = laguerre_impulse(firing.controller.a[0], firing.controller.N[0], 12)
    assert np.max(top + np.cumsum(L[1:11] @ eta)) > top + 1e-3  # the rest of the plan would exceed it
    _fail_from_now(k, firing)
    u = k.step(y, r)
    assert k.safe_move and not k.shifted_plan
    assert top - firing.du_max[0] - 1e-12 <= u[0] <= top  # the clamped move, within the limits


@pytest.mark.parametrize("fallback", ["hold", "iterate"])
def test_an_explicit_hold_or_iterate_fallback_is_not_preempted_by_the_plan(firing, fallback):
    r = np.array(firing.setpoints)
    k = MpcKernel(firing, QpConfig("daqp", fallback=fallback))
    y = np.array([6.30])
    k.commit(k.step(y, r).copy())
    _fail_from_now(k, firing)
    u_prev = k.u_prev.copy()
    u = k.step(y, r)
    assert k.safe_move and not k.shifted_plan
    if fallback == "hold":
        assert np.array_equal(u, u_prev)


def test_reset_and_a_cycle_without_a_step_drop_the_plan(firing):
    r = np.array(firing.setpoints)
    k = MpcKernel(firing)
    k.commit(k.step(np.array([6.30]), r).copy())
    assert k.plan is not None
    k.commit(k.u_prev.copy())  # no step this cycle: a sample passed without a plan for it
    assert k.plan is None
    k.commit(k.step(np.array([6.30]), r).copy())
    k.reset()
    assert k.plan is None


# --- feedthrough ------------------------------------------------------------------------------


def _feedthrough_plant():
    """A discrete 2-state plant with a feedthrough D = 0.3: y(k) = C x(k) + D u(k-1) as sampled."""
    A = np.array([[0.8, 0.1], [0.0, 0.6]])
    B = np.array([[0.5], [1.0]])
    C = np.array([[1.0, 0.0]])
    D = np.array([[0.3]])
    plant = select_plant("ft", A, B, C, D, ["x0", "x1"], ["u"], ["y"], ["u"], ["y"], 1.0, time="discrete")
    return plant, A, B, C, D


def test_a_plant_feedthrough_is_in_the_augmented_model_and_predicted_exactly():
    plant, A, B, C, D = _feedthrough_plant()
    design = design_laguerre_mpc(plant, MpcTuning(a=(0.5,), N=(4,), Np=40, R=(0.1,)))
    assert np.allclose(design.model.B[2:], C @ B + D)  # the output row carries Dn
    fields = {"operating_point": {"u0": [0.0], "y0": [0.0], "setpoints": [0.0]},
              "limits": {"u_min": [-100.0], "u_max": [100.0], "du_max": [100.0]},
              "bindings": {"inputs": [{"name": "y", "signal": "S.y"}], "outputs": [{"name": "u", "signal": "A.u"}]}}
    coeffs = parse_coefficients(seal(mpc_document(design, 1.0, fields)))
    k = MpcKernel(coeffs)
    x, u_prev, r = np.zeros(2), np.zeros(1), np.array([1.0])  # a unit setpoint step from rest
    innovations, ys = [], []
    for _ in range(60):
        y = C @ x + D @ u_prev  # sampled before this cycle's move
        prediction = k.state[-1]  # xa(k|k-1)'s output block (y0 = 0)
        innovations.append(y[0] - prediction)
        u = k.step(y, r).copy()
        k.commit(u)
        x, u_prev = A @ x + B @ u, u
        ys.append(y[0])
    assert np.ptp(ys) > 0.5 and abs(ys[-1] - 1.0) < 1e-6  # it moved and tracks
    assert np.max(np.abs(innovations[1:])) < 1e-12  # the model predicts the sampled output exactly
