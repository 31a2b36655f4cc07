"""runtime.mpc.MpcKernel: the ControllerKernel contract, the safe move, and the closed loop on the
linearized boiler (pure numpy) keeping u and du within their limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import cont2discrete

from design.laguerre import MpcTuning, design_laguerre_mpc
from design.plants.boiler_mpc import boiler_mpc_plant
from design.plants.boiler_mpc import CVS, MVS, boiler_mpc_fields
from design.laguerre.checks import plant_loop
from design.laguerre.emit import mpc_document
from design.linearize import linearize
from protocol.coefficients import load_coefficients, parse_coefficients, seal
from runtime.kernels import make_kernel
from runtime.lti import LtiKernel
from runtime.mpc import MpcKernel
from runtime.qp import QpConfig, QpSolver, QpStatus
from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader

TS = 6.0
MODEL = BoilerHeader()
LIN = linearize(MODEL)
POINT = MODEL.operating_point()
_AD, _BED, _CD, _DED, _ = cont2discrete(
    (LIN.A, np.hstack([LIN.B, LIN.E]), LIN.C, np.hstack([LIN.D, LIN.F])), TS, method="zoh")
FIRING_TUNING = MpcTuning(a=(0.7,), N=(6,), Np=100, R=(0.3,), q_weights=(1e4,))


def _coeffs(mvs, cvs, tuning, **limits):
    design = design_laguerre_mpc(boiler_mpc_plant(mvs, cvs, TS, MODEL), tuning)
    doc = mpc_document(design, TS, boiler_mpc_fields(MODEL, mvs, cvs, TS, **limits))
    return parse_coefficients(seal(doc)), design


@pytest.fixture(scope="module")
def firing():
    """Firing rate -> header pressure with the CO-boiler limits of the issue: 0.25..1, 0.16/min."""
    return _coeffs(["firing_rate"], ["header_pressure"], FIRING_TUNING, u_min=[0.25], u_max=[1.0], du_max=[0.016])


@pytest.fixture(scope="module")
def example():
    return load_coefficients("examples/boiler_mpc.json")


def simulate(coeffs, kernel, steps=200, load_kpph=100.0, at=10):
    """The linearized boiler (all 11 states, ZOH) with the kernel's raw output applied as is;
    inputs that are not MVs stay at the operating point. Returns (u, y) of the MVs and CVs."""
    iu = [MVS.index(b.name) for b in coeffs.outputs]
    iy = [CVS.index(b.name) for b in coeffs.inputs]
    u0, y0 = np.array(POINT.u), np.array(POINT.y)
    x, u = np.zeros(11), u0.copy()
    us, ys = [], []
    for k in range(steps):
        y = y0 + _CD @ x + _DED[:, :3] @ (u - u0)  # sampled before the new move
        u[iu] = kernel.step(y[iy], np.array(coeffs.setpoints))
        kernel.commit(u[iu])
        x = _AD @ x + _BED[:, :3] @ (u - u0) + _BED[:, 3] * (load_kpph * KPPH_TO_KG_S if k >= at else 0.0)
        us.append(u[iu].copy())
        ys.append(y[iy].copy())
    return np.array(us), np.array(ys)


def _assert_within_limits(coeffs, u):
    tol = 1e-6 * coeffs.du_max
    du = np.diff(np.vstack([coeffs.u0, u]), axis=0)
    assert np.all(np.abs(du) <= coeffs.du_max + tol)
    assert np.all(u >= coeffs.u_min - tol) and np.all(u <= coeffs.u_max + tol)


# --- closed loop on the linearized boiler ---------------------------------------------------


def test_firing_rate_mpc_rides_its_rate_limit_through_a_100_kpph_step_and_settles(firing):
    coeffs, _ = firing
    kernel = MpcKernel(coeffs)
    u, y = simulate(coeffs, kernel)
    _assert_within_limits(coeffs, u)
    du = np.abs(np.diff(u[:, 0]))
    assert np.isclose(du.max(), coeffs.du_max[0], rtol=1e-9)  # the constraint was active
    assert np.sum(du > 0.999 * coeffs.du_max[0]) >= 3
    assert kernel.safe_moves == 0 and abs(y[-1, 0] - coeffs.setpoints[0]) < 1e-6


def test_the_3x3_example_keeps_every_actuator_within_limits_and_tracks(example):
    kernel = MpcKernel(example)
    u, y = simulate(example, kernel, steps=300)
    _assert_within_limits(example, u)
    assert kernel.safe_moves == 0
    error = np.abs(y - example.setpoints)
    # Settled after 30 min: each error below 1 % of its peak and below one sensor quantum
    # (level 1 mm, header 0.1 kPa, temperature 0.1 degC).
    assert np.all(error[-1] < 0.01 * error.max(axis=0)) and np.all(error[-1] < [1e-3, 1e-4, 0.1])
    # The header's peak below the PI baseline's on the nonlinear plant for this step (7.2 kPa, docs/mpc.md).
    assert error[:, 1].max() < 0.006


def test_hildreth_with_the_thesis_fallback_also_keeps_the_limits(firing):
    coeffs, _ = firing
    kernel = MpcKernel(coeffs, QpConfig("hildreth", fallback="iterate"))
    u, y = simulate(coeffs, kernel)
    _assert_within_limits(coeffs, u)
    assert abs(y[-1, 0] - coeffs.setpoints[0]) < 1e-5


def test_unconstrained_the_kernel_is_the_designs_linear_controller(firing):
    """On the design plant with a small input disturbance (no limit reached), the kernel's
    moves equal the design's own LTI realization of estimator plus gain
    (design.laguerre.checks.plant_loop), simulated separately."""
    coeffs, design = firing
    plant = design.plant
    Acl, _, _ = plant_loop(plant, design.K, design.Kf, design.model.C, design.model.A, design.model.B)
    n, na = plant.n_states, design.model.n_states
    w = 0.002  # firing-rate units, an input disturbance from sample 5 on
    kernel = MpcKernel(coeffs)
    x, z = np.zeros(n), np.zeros(n + na + 1)
    u_kernel, u_loop = [], []
    for k in range(80):
        y = coeffs.setpoints + plant.C @ x
        u = kernel.step(y, np.array(coeffs.setpoints)).copy()
        kernel.commit(u)
        x = plant.A @ x + plant.B @ (u - coeffs.u0 + (w if k >= 5 else 0.0))
        z = Acl @ z
        z[:n] += plant.B[:, 0] * (w if k >= 5 else 0.0)
        u_kernel.append(u[0])
        u_loop.append(z[-1] + coeffs.u0[0])
    assert np.max(np.abs(np.diff(u_kernel))) < 0.5 * coeffs.du_max[0] and np.ptp(u_kernel) > 1e-3
    assert np.allclose(u_kernel, u_loop, rtol=0, atol=1e-12)


# --- contract -------------------------------------------------------------------------------


def test_make_kernel_dispatches_by_kind(firing, baseline_coeffs):
    assert isinstance(make_kernel(firing[0]), MpcKernel)
    assert isinstance(make_kernel(baseline_coeffs), LtiKernel)
    with pytest.raises(ValueError, match="kernel for coefficient kind"):
        make_kernel(dataclasses.replace(baseline_coeffs, kind="fuzzy"))
    with pytest.raises(TypeError):
        MpcKernel(baseline_coeffs)


def test_step_does_not_advance_the_state_and_returns_one_buffer(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs)
    y, r = np.array([6.30]), np.array(coeffs.setpoints)
    first = k.step(y, r)
    a = first.copy()
    state = k.state.copy()
    second = k.step(y, r)
    assert second is first and np.array_equal(second, a) and np.array_equal(k.state, state)
    k.commit(a)
    assert not np.array_equal(k.state, state) and np.array_equal(k.u_prev, a)


def test_a_solver_that_hits_its_limit_gives_the_clamped_unconstrained_move(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs, QpConfig("daqp", iteration_limit=1))
    y, r = np.array([6.2]), np.array(coeffs.setpoints)  # 0.1 MPa low: a big move wanted
    u = k.step(y, r).copy()
    c = coeffs.controller
    n = c.n_plant_states
    unconstrained = -(c.K[:, n:] @ (y - r))  # the prior is [0; y] before the first commit
    expected = np.clip(coeffs.u0 + np.clip(unconstrained, -coeffs.du_max, coeffs.du_max), coeffs.u_min, coeffs.u_max)
    assert k.safe_move and k.solver_status == QpStatus.ITERATION_LIMIT
    assert np.allclose(u, expected) and abs(unconstrained[0]) > coeffs.du_max[0]
    assert k.safe_moves == 0  # counted when the cycle is committed
    k.commit(u)
    assert k.safe_moves == 1


def test_the_hold_fallback_holds(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs, QpConfig("daqp", iteration_limit=1, fallback="hold"))
    assert np.array_equal(k.step(np.array([6.2]), np.array(coeffs.setpoints)), coeffs.u0) and k.safe_move


def test_a_solver_that_raises_never_raises_in_the_loop(firing):
    class Broken(QpSolver):
        def _solve(self, f, lo, hi):
            raise RuntimeError("solver crashed")

    coeffs, _ = firing
    k = MpcKernel(coeffs)
    k.solver = Broken(coeffs.controller.Omega, np.vstack([coeffs.controller.M_du, coeffs.controller.M_u]))
    u = k.step(np.array([6.30]), np.array(coeffs.setpoints))
    assert k.safe_move and k.solver_status == QpStatus.NUMERICAL and np.all(np.isfinite(u))


def test_a_non_finite_measurement_gives_a_held_output_and_repair_restarts_the_estimate(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs)
    r = np.array(coeffs.setpoints)
    k.commit(k.step(np.array([6.306]), r).copy())
    u = k.step(np.array([np.nan]), r)
    assert k.safe_move and np.array_equal(u, k.u_prev)
    k.commit(u.copy())
    poisoned = np.zeros(1, dtype=bool)
    assert k.repair(poisoned) and poisoned.all()
    assert np.all(np.isfinite(k.step(np.array([6.306]), r)))
    assert not k.repair(poisoned) and not poisoned.any()


def test_a_non_finite_applied_input_is_held_and_repaired_to_u0(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs)
    k._u_prev[0] = np.nan  # as if memory were corrupted
    poisoned = np.zeros(1, dtype=bool)
    assert k.repair(poisoned) and poisoned.all() and np.array_equal(k.u_prev, coeffs.u0)


def test_bumpless_the_next_output_continues_from_whatever_was_applied(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs)
    r = np.array(coeffs.setpoints)
    for _ in range(5):
        k.commit(k.step(np.array([6.306]), r).copy())
    manual = np.array([0.7])  # the supervisor applied something else (manual, another kernel)
    k.step(np.array([6.306]), r)
    k.commit(manual)
    u = k.step(np.array([6.306]), r)
    assert abs(u[0] - manual[0]) <= coeffs.du_max[0] * (1 + 1e-6)


def test_align_takes_the_target_as_the_applied_input_and_returns_the_first_move(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs)
    r = np.array(coeffs.setpoints)
    residual = k.align(np.array([0.6]), np.array([6.306]), r)
    assert np.array_equal(k.u_prev, [0.6]) and residual <= coeffs.du_max[0] * (1 + 1e-6)
    assert residual == pytest.approx(abs(k.step(np.array([6.306]), r)[0] - 0.6))


def test_reset_returns_to_u0_at_zero_error(firing):
    coeffs, _ = firing
    k = MpcKernel(coeffs)
    r = np.array(coeffs.setpoints)
    for _ in range(3):
        k.commit(k.step(np.array([6.2]), r).copy())
    k.reset()
    assert np.allclose(k.step(r.copy(), r), coeffs.u0) and not k.safe_move
