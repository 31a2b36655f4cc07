"""runtime.mpc with output bands: soft rows in the QP, bounds that move with the estimate, the
band activity counted per cycle, and the compiled step in step with the numpy one."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.coefficients import parse_coefficients, seal
from runtime.mpc import COMPILED_STEP, MpcKernel, NumpyStep
from design.laguerre import OutputBand
from runtime.qp import DaqpSolver, HildrethSolver, QpStatus
from tests.mpc_bands_case import banded_boiler_document


@pytest.fixture(scope="module")
def banded():
    return parse_coefficients(seal(banded_boiler_document()))


@pytest.fixture(scope="module")
def out_of_reach():
    """A band 20 degC above the operating point: no move within the rate limit reaches it."""
    return parse_coefficients(seal(banded_boiler_document(OutputBand("steam_temperature", 520.0, 522.0, 1e3))))


def _measurement(coeffs, dy_temperature=0.0):
    y = np.array(coeffs.y0)
    y[1] += dy_temperature
    return y


def test_an_unreachable_band_is_violated_not_a_refused_qp(out_of_reach):
    kernel = MpcKernel(out_of_reach)
    r = np.array(out_of_reach.setpoints)
    for _ in range(5):
        u = kernel.step(_measurement(out_of_reach), r).copy()
        assert kernel.solver_status == int(QpStatus.OPTIMAL) and not kernel.safe_move
        assert np.all(kernel.band_active) and np.all(kernel.band_slack[:3] > 1.0)  # degC, predicted
        kernel.commit(u)
    assert list(kernel.band_active_cycles) == [5] and kernel.band_slack_max[0] > 1.0
    # The rate limit still holds: the soft rows never override a hard one.
    assert abs(u[0] - out_of_reach.u0[0]) <= 5 * out_of_reach.du_max[0] + 1e-12


def test_a_band_binds_when_the_estimate_moves_its_bounds(banded):
    kernel = MpcKernel(banded)
    r = np.array(banded.setpoints)
    kernel.step(_measurement(banded), r)
    assert not kernel.band_active.any() and list(kernel.band_slack) == [0.0] * kernel.band_slack.size
    kernel = MpcKernel(banded)
    kernel.step(_measurement(banded, 1.5), r)  # 0.5 degC above the band: the QP pulls it back
    # One sample ahead no move reaches the band: that row is active, its slack what is left.
    assert kernel.band_active[0] and 0.0 < kernel.band_slack[0] <= 1.5
    assert kernel.solver_status == int(QpStatus.OPTIMAL) and not kernel.safe_move


def test_the_band_bounds_are_the_band_less_the_free_response_of_the_estimate(banded):
    kernel = MpcKernel(banded)
    kernel.step(_measurement(banded, 0.3), np.array(banded.setpoints))
    b = banded.controller.bands
    p = b.P_y @ kernel._xf
    lo, hi = kernel._lo[-b.n_rows:], kernel._hi[-b.n_rows:]
    y0 = banded.y0[1]
    np.testing.assert_allclose(lo, b.y_min[0] - y0 - p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(hi, b.y_max[0] - y0 - p, rtol=0, atol=1e-12)


@pytest.mark.skipif(COMPILED_STEP is None, reason="runtime._mpc_step is not built")
def test_the_compiled_step_computes_the_band_bounds_as_numpy_does(banded):
    c, n = MpcKernel(banded, arithmetic=COMPILED_STEP), MpcKernel(banded, arithmetic=NumpyStep)
    r = np.array(banded.setpoints)
    for k in range(30):
        y = _measurement(banded, 0.8 * np.sin(k / 4.0))
        uc, un = c.step(y, r).copy(), n.step(y, r).copy()
        np.testing.assert_allclose(c._bounds, n._bounds, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(uc, un, rtol=0, atol=1e-9)
        c.commit(uc)
        n.commit(uc)
    assert np.array_equal(c.band_active_cycles, n.band_active_cycles)


@pytest.mark.parametrize("solver", [DaqpSolver, HildrethSolver])
@pytest.mark.parametrize("weight, expected", [(3.0, 4.0), (5.0, 1.0)])
def test_a_soft_row_is_an_exact_penalty_in_every_solver(solver, weight, expected):
    # min 1/2 x^2 - 10 x, 2 x <= 2 at a cost of w per unit of violation: the hard optimum x = 1
    # has multiplier 4.5, so w = 5 keeps the row exactly and w = 3 trades it: 10 - 2 w = 4.
    qp = solver(np.eye(1), np.array([[2.0]]), soft_weight=[weight])
    assert qp.solve(np.array([-10.0]), np.array([-1e30]), np.array([2.0])) == int(QpStatus.OPTIMAL)
    assert qp.x[0] == pytest.approx(expected, abs=2e-3)  # DAQP adds v^2 / (2 rho), rho = 1e4: 1.2e-3 here


def test_daqp_soft_rows_agree_with_explicit_slack_variables(out_of_reach):
    import cvxpy as cp  # the reference only: the runtime never imports cvxpy

    from runtime.qp.daqp_solver import SOFT_RHO

    kernel = MpcKernel(out_of_reach)
    kernel.step(_measurement(out_of_reach), np.array(out_of_reach.setpoints))
    H, A, w = kernel.solver.H, kernel.solver.A, kernel.solver.soft_weight
    soft = w > 0
    x, s = cp.Variable(H.shape[0]), cp.Variable(int(soft.sum()), nonneg=True)
    lo, hi = kernel._lo, kernel._hi
    cost = 0.5 * cp.quad_form(x, cp.psd_wrap(H)) + kernel._f @ x + w[soft] @ s + cp.sum_squares(s) / (2 * SOFT_RHO)
    rows = [A[~soft] @ x <= hi[~soft], A[~soft] @ x >= lo[~soft], A[soft] @ x <= hi[soft] + s, A[soft] @ x >= lo[soft] - s]
    cp.Problem(cp.Minimize(cost), rows).solve(solver=cp.CLARABEL)
    L0 = kernel._L0
    assert abs(float((L0 @ kernel.solver.x)[0]) - float((L0 @ x.value)[0])) <= 1e-4 * out_of_reach.du_max[0]


class _CappedSolver(HildrethSolver):
    """Always at its iteration cap: every cycle falls back."""

    def _solve(self, f, lo, hi) -> int:
        return int(QpStatus.ITERATION_LIMIT)


def test_a_shifted_plan_that_leaves_a_band_is_still_applied(banded):
    kernel = MpcKernel(banded)
    r, y = np.array(banded.setpoints), _measurement(banded, 1.5)  # 0.5 degC above the band
    kernel.commit(kernel.step(y, r).copy())  # a plan whose first band rows are violated
    kernel.solver = _CappedSolver(kernel.solver.H, kernel.solver.A, soft_weight=kernel.solver.soft_weight)
    kernel.step(y, r)
    assert kernel.safe_move and kernel.shifted_plan  # the band rows are soft: they do not refuse the plan
    assert kernel.band_active[0] and kernel.band_slack[0] > 0.0


def test_the_band_bookkeeping_allocates_nothing_per_cycle(banded):
    import tracemalloc

    kernel = MpcKernel(banded)
    r, u = np.array(banded.setpoints), np.zeros(1)
    ys = [_measurement(banded, 1.5 * np.sin(k / 5.0)) for k in range(100)]
    for y in ys:
        kernel.commit(kernel.step(y, r).copy())
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(1000):
            np.copyto(u, kernel.step(ys[k % 100], r))
            kernel.commit(u)
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before <= 2048 and peak - before <= 16384  # DAQP's returned arrays, freed each cycle
    assert kernel.band_active_cycles[0] > 0
