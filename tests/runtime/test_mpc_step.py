"""The MPC kernel's per-cycle arithmetic around its QP (C in runtime/_mpc_step.c, or
runtime.mpc.NumpyStep): the same moves as a straightforward numpy reference of the equations, the
two the same to rounding, nothing allocated per cycle, and wrong vectors refused by name."""

from __future__ import annotations

import tracemalloc

import daqp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.mpc_qp import reference_sequence
from design.laguerre import MpcTuning, design_laguerre_mpc
from design.laguerre.emit import mpc_document
from design.plants.boiler_mpc import boiler_mpc_fields, boiler_mpc_plant
from protocol.coefficients import load_coefficients, parse_coefficients, seal
from runtime.mpc import COMPILED_STEP, FEASIBILITY_RTOL, MpcKernel, NumpyStep
from runtime.qp import QpStatus
from simplant.boiler_header import BoilerHeader
from tests.numerics import EPS, sum_rel

TS = 6.0
MODEL = BoilerHeader()
ARITHMETIC = [pytest.param(NumpyStep, id="numpy"),
         pytest.param(COMPILED_STEP, id="C", marks=pytest.mark.skipif(COMPILED_STEP is None,
                                                                      reason="runtime._mpc_step is not built"))]


@pytest.fixture(scope="module")
def firing():
    """Firing rate -> header pressure, CO-boiler limits (0.25..1, 0.016 per sample): rides its rate limit."""
    mvs, cvs = ["firing_rate"], ["header_pressure"]
    design = design_laguerre_mpc(boiler_mpc_plant(mvs, cvs, TS, MODEL),
                                 MpcTuning(a=(0.7,), N=(6,), Np=100, R=(0.3,), q_weights=(1e4,)))
    doc = mpc_document(design, TS, boiler_mpc_fields(MODEL, mvs, cvs, TS, [0.25], [1.0], [0.016]))
    return parse_coefficients(seal(doc))


@pytest.fixture(scope="module")
def example():
    return load_coefficients("examples/boiler_mpc.json")


class Reference:
    """The cycle written as the equations read (module docstring of runtime/mpc.py), nothing stacked:
    ``xf = xp + Kf (y - C xp)``, ``f = Psi (xf - [0; r])``, the bounds per instant, a cold DAQP
    solve, ``du = L0 eta`` checked and clamped, ``xp = A xf + B du_applied``."""

    def __init__(self, coeffs, primal_tol):
        c = coeffs.controller
        self.c, self.coeffs, self.primal_tol = c, coeffs, primal_tol
        self.n, self.s, self.m = c.n_plant_states, len(c.instants), c.B.shape[1]
        self.A_qp = np.vstack([c.M_du, c.M_u])
        self.y0, self.xp, self.u_prev = np.array(coeffs.y0), None, np.array(coeffs.u0)

    def step(self, y, r):
        c, co = self.c, self.coeffs
        yd, rd = y - self.y0, r - self.y0
        xp = np.concatenate([np.zeros(self.n), yd]) if self.xp is None else self.xp
        self.xf = xp + c.Kf @ (yd - c.C @ xp)
        self.f = c.Psi @ (self.xf - np.concatenate([np.zeros(self.n), rd]))
        self.lo = np.concatenate([np.tile(-np.array(co.du_max), self.s), np.tile(co.u_min - self.u_prev, self.s)])
        self.hi = np.concatenate([np.tile(np.array(co.du_max), self.s), np.tile(co.u_max - self.u_prev, self.s)])
        eta, _, flag, _ = daqp.solve(np.array(c.Omega), self.f.copy(), self.A_qp.copy(), self.hi.copy(),
                                     self.lo.copy(), primal_tol=self.primal_tol)
        assert flag >= 1
        du = c.M_du[: self.m] @ eta
        tol = FEASIBILITY_RTOL * np.array(co.du_max)
        u = self.u_prev + du
        assert np.all(np.abs(du) <= co.du_max + tol) and np.all(u >= co.u_min - tol) and np.all(u <= co.u_max + tol)
        u = np.clip(self.u_prev + np.clip(du, -np.array(co.du_max), co.du_max), co.u_min, co.u_max)
        return u

    def commit(self, u_applied):
        du = u_applied - self.u_prev
        self.xp = self.c.A @ self.xf + self.c.B @ du
        self.u_prev = u_applied.copy()


def estimator_gain(c) -> float:
    """How much a rounding error of one cycle's estimate can add up over the run: ``sum_j ||E^j||``
    for the estimate's error dynamics ``E = (I - Kf C) A``, to 500 terms (spectral radius < 1)."""
    E = (np.eye(c.A.shape[0]) - c.Kf @ c.C) @ c.A
    total, power = 0.0, np.eye(E.shape[0])
    for _ in range(500):
        total += np.linalg.norm(power, 2)
        power = E @ power
    return total


@pytest.mark.parametrize("arithmetic", ARITHMETIC)
@pytest.mark.parametrize("case", ["firing", "example"])
def test_the_cycle_gives_the_moves_of_a_straightforward_numpy_reference(arithmetic, case, request):
    """Fed the same measurements and applied inputs, kernel and reference agree normwise: the
    estimate and the QP vector within the rounding of their products times the estimator's error
    gain; the moves within that perturbation through the QP (``cond(Omega)``) plus DAQP's
    feasibility tolerance; with constraints active on the way (the rate limit ridden)."""
    coeffs = request.getfixturevalue(case)
    c = coeffs.controller
    ys, us = reference_sequence(coeffs, 120)
    kernel = MpcKernel(coeffs, arithmetic=arithmetic)
    ref = Reference(coeffs, kernel.solver.primal_tol)
    r = np.array(coeffs.setpoints)
    na, n_eta = c.A.shape[0], c.n_eta
    vector_rel = sum_rel(na + 2 * len(r)) * estimator_gain(c)
    kappa = float(np.linalg.cond(c.Omega))
    du_max = np.array(coeffs.du_max)
    limited = 0
    for y, u_applied in zip(ys, us):
        u = kernel.step(y, r).copy()
        u_ref = ref.step(y, r)
        scale = np.linalg.norm(ref.xf) + np.linalg.norm(r - ref.y0)
        assert np.linalg.norm(kernel._xf - ref.xf) <= vector_rel * scale
        assert np.linalg.norm(kernel._f - ref.f) <= vector_rel * np.linalg.norm(c.Psi, 2) * scale
        assert np.array_equal(kernel._lo, ref.lo) and np.array_equal(kernel._hi, ref.hi)  # one term per row: exact
        f_rel = np.linalg.norm(kernel._f - ref.f) / max(np.linalg.norm(ref.f), 1e-300) + EPS
        move_tol = 10 * n_eta * kappa * f_rel * np.linalg.norm(u_ref - ref.u_prev) + 10 * ref.primal_tol
        assert kernel.solver_status == QpStatus.OPTIMAL and not kernel.safe_move
        assert np.linalg.norm(u - u_ref) <= move_tol + EPS * np.linalg.norm(u_ref)
        limited += bool(np.any(np.abs(u_ref - ref.u_prev) >= (1 - 1e-9) * du_max))
        kernel.commit(u_applied)
        ref.commit(u_applied)
    if case == "firing":
        assert limited >= 3


@pytest.fixture(scope="module")
def both(example):
    """The 3x3 example's kernel twice: on the numpy arithmetic and on the C one."""
    if COMPILED_STEP is None:
        pytest.skip("runtime._mpc_step is not built")
    return MpcKernel(example, arithmetic=NumpyStep), MpcKernel(example, arithmetic=COMPILED_STEP)


def _product_bound(M, v) -> float:
    """Normwise rounding bound of ``M v`` summed in any order: ``sum_rel(cols) || |M| |v| ||``."""
    return sum_rel(M.shape[1]) * float(np.linalg.norm(np.abs(M) @ np.abs(v)))


_FINITE = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(y=st.lists(_FINITE, min_size=3, max_size=3), r=st.lists(_FINITE, min_size=3, max_size=3),
       xp=st.lists(st.floats(-1.0, 1.0), min_size=14, max_size=14),
       x=st.lists(st.floats(-0.1, 0.1), min_size=18, max_size=18),
       u_applied=st.lists(st.one_of(_FINITE, st.just(float("nan")), st.just(float("inf"))), min_size=3, max_size=3),
       initialized=st.booleans(), stepped=st.booleans())
def test_the_c_and_numpy_steps_compute_the_same_buffers(both, y, r, xp, x, u_applied, initialized, stepped):
    """Each operation on arbitrary vectors (limits broken or kept, non-finite inputs applied) leaves the
    same buffers in both: exactly where one term is rounded, normwise within the rounding
    of a reordered sum in the products."""
    a, b = both
    assert (a._xp.size, a._eta_step.size, a._u_prev.size) == (14, 18, 3)
    y0 = a._y0
    y, r, x, u_applied = np.array(y) + y0, np.array(r) + y0, np.array(x), np.array(u_applied) + a._u0
    results = []
    for k in (a, b):
        k._xp[:] = xp
        k._u_prev[:] = k._u0
        k._arith.pre(y, r, initialized)
        results.append(k._arith.accept(x))
    assert np.array_equal(a._z, b._z) and np.array_equal(a._bounds, b._bounds)
    assert np.linalg.norm(a._w[: -3] - b._w[: -3]) <= _product_bound(a._G, a._z)
    assert results[0] == results[1]
    if results[0]:
        assert np.linalg.norm(a._du - b._du) <= 2 * _product_bound(a._L0, x)
        assert np.linalg.norm(a._u_raw - b._u_raw) <= 2 * _product_bound(a._L0, x) + 4 * EPS * np.linalg.norm(a._u_raw)
    xf_err = np.linalg.norm(a._w[: -3] - b._w[: -3])
    for k in (a, b):
        k._arith.commit(u_applied, stepped)
    assert np.array_equal(a._u_prev, b._u_prev) and np.array_equal(a._w[-3:], b._w[-3:])
    assert np.all(np.isfinite(a._u_prev)) and np.all(np.isfinite(a._w[-3:]))  # non-finite moves are held
    if stepped:
        bound = _product_bound(a._AB, a._w[a._eta_step.size:]) + np.linalg.norm(a._AB, 2) * xf_err
        assert np.linalg.norm(a._xp - b._xp) <= bound
        assert np.array_equal(a._eta_plan, b._eta_plan) and np.array_equal(a._eta_plan, a._eta_step)


@pytest.mark.parametrize("arithmetic", ARITHMETIC)
def test_the_kernel_allocates_nothing_per_cycle_after_warm_up(arithmetic, firing):
    """1000 cycles through constrained QPs: the traced memory ends where it began (within the size of
    one cycle's DAQP results, which replace the previous ones) and never grows by more than one
    cycle's transient allocations."""
    ys, us = reference_sequence(firing, 200)
    kernel = MpcKernel(firing, arithmetic=arithmetic)
    r = np.array(firing.setpoints)
    step, commit, cycles = kernel.step, kernel.commit, len(ys)
    for k in range(cycles):
        step(ys[k], r)
        commit(us[k])
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(1000):
            step(ys[k % cycles], r)
            commit(us[k % cycles])
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before <= 2048
    assert peak - before <= 16384  # far below 1000 cycles' worth of anything


@pytest.mark.skipif(COMPILED_STEP is None, reason="runtime._mpc_step is not built")
def test_the_compiled_step_refuses_wrong_vectors_naming_them(example):
    kernel = MpcKernel(example, arithmetic=COMPILED_STEP)
    arith, q = kernel._arith, example.controller.C.shape[0]
    r = np.array(example.setpoints)
    with pytest.raises(ValueError, match="y: expected a 1-D native float64 vector of 3"):
        arith.pre(np.zeros(q + 1), r, True)
    with pytest.raises(ValueError, match="r: expected"):
        arith.pre(r, r.astype(np.float32), True)
    with pytest.raises(TypeError, match="x: expected a numpy array"):
        arith.accept([0.0] * example.controller.n_eta)
    with pytest.raises(ValueError, match="u_applied: expected"):
        arith.commit(np.zeros((1, 3)), True)
    with pytest.raises(TypeError, match="takes three arguments"):
        arith.pre(r, r)
    args = [kernel._n, q, 3, example.controller.n_eta, kernel._bounds.size, 0, kernel._G, kernel._T, kernel._b0,
            kernel._AB, kernel._L0, kernel._y0, kernel._limits, kernel._P_y, kernel._z, kernel._w, kernel._bounds,
            kernel._u_prev, kernel._du, kernel._u_raw, kernel._eta]
    with pytest.raises(ValueError, match="limits: expected 18 aligned"):
        COMPILED_STEP(*args[:12], kernel._limits[:-1], *args[13:])
    with pytest.raises(ValueError, match="w: expected"):  # one band row more than the buffers hold
        COMPILED_STEP(*args[:5], 1, *args[6:13], np.zeros((1, kernel._na)), *args[14:])
    read_only = kernel._z.copy()
    read_only.setflags(write=False)
    with pytest.raises(ValueError, match="read-only"):  # where the step writes
        COMPILED_STEP(*args[:14], read_only, *args[15:])
    broken = COMPILED_STEP.__new__(COMPILED_STEP)
    with pytest.raises(RuntimeError, match="not initialized"):
        broken.pre(r, r, True)


def test_a_kernel_reports_whether_its_arithmetic_is_compiled(example):
    assert not MpcKernel(example, arithmetic=NumpyStep).compiled
    assert MpcKernel(example).compiled == (COMPILED_STEP is not None)
