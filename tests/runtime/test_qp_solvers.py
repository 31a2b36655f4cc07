"""runtime.qp: DAQP and Hildreth against OSQP (polished, tight tolerances) on the boiler MPC's QPs.

The QPs are the MPC's own: H = Omega, A = [M_du; M_u] of Laguerre MPC designs for the
linearized boiler, with random feasible states (a random augmented state and a random
applied input inside its limits, so eta = 0 is always feasible). DAQP must agree with OSQP
to 1e-7 on every one and satisfy the KKT conditions recomputed here. Hildreth's error is a
distribution against its sweep cap: printed (run with -s to see the table; docs/mpc.md
quotes it), and bounded where it claims convergence.
"""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from design.laguerre import MpcTuning, design_laguerre_mpc
from design.plants.boiler_mpc import boiler_mpc_plant
from runtime.qp import DaqpSolver, HildrethSolver, QpConfig, QpSetupError, QpSolver, QpStatus, make_solver

TS = 6.0
CV_SCALE = {"drum_level": 0.05, "header_pressure": 0.003}  # m, MPa: about a load step's excursion
CASES = {
    # name: (MVs, CVs, tuning, u_min, u_max, du_max, state scale, number of states)
    "firing 1x1": (["firing_rate"], ["header_pressure"],
                   MpcTuning(a=(0.7,), N=(6,), Np=100, R=(0.3,), q_weights=(1e4,)), [0.25], [1.0], [0.016], 0.2, 2000),
    "feed+firing 2x2": (["feedwater_flow", "firing_rate"], ["drum_level", "header_pressure"],
                        MpcTuning(a=(0.7,), N=(4,), Np=100, R=(1e-3, 0.3), q_weights=(100.0, 1e4)),
                        [0.0, 0.05], [120.0, 1.0], [5.0, 0.02], 0.1, 1000),
}


def _qps(name: str, seed: int = 0):
    """The QP data and a list of (f, lo, hi) for random feasible states."""
    mvs, cvs, tuning, u_min, u_max, du_max, scale, count = CASES[name]
    d = design_laguerre_mpc(boiler_mpc_plant(mvs, cvs, TS), tuning)
    u_min, u_max, du_max = (np.array(v, float) for v in (u_min, u_max, du_max))
    s, m = len(tuning.instants), len(mvs)
    rng = np.random.default_rng(seed)
    # States that move the outputs by about their load-step excursions: the unconstrained
    # first move then exceeds the rate limit in a good share of the cases.
    n = d.plant.n_states
    out = []
    for _ in range(count):
        xa = np.concatenate([rng.normal(size=n) * 1e-3, rng.normal(size=len(cvs)) * [CV_SCALE[c] for c in cvs]]) * scale
        u_prev = u_min + rng.uniform(size=m) * (u_max - u_min)
        lo = np.concatenate([np.tile(-du_max, s), np.tile(u_min - u_prev, s)])
        hi = np.concatenate([np.tile(du_max, s), np.tile(u_max - u_prev, s)])
        out.append((d.Psi @ xa, lo, hi))
    return d, np.vstack([d.M_du, d.M_u]), out


def _osqp_reference(H, A, qps):
    """OSQP's solution, refined on the active set OSQP found and certified by the KKT conditions.

    OSQP (ADMM) alone is accurate to about 1e-6 on these degenerate QPs (nearly parallel
    constraint rows at neighbouring instants; its own polish step sometimes fails). Its
    multipliers name the active set; the equality-constrained QP on that set is solved here
    by one KKT linear solve, and the result is kept only if it is primal feasible with
    multipliers of the right signs (then it is the unique optimum, to round-off). Returns
    the references, None where the certificate failed.
    """
    solver = osqp.OSQP()
    solver.setup(P=sp.csc_matrix(np.triu(H)), q=qps[0][0], A=sp.csc_matrix(A), l=qps[0][1], u=qps[0][2],
                 eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=200_000, verbose=False)
    refs = []
    for f, lo, hi in qps:
        solver.update(q=f, l=lo, u=hi)
        result = solver.solve(raise_error=False)  # an inaccurate solve is caught by the certificate
        refs.append(_refine(H, A, f, lo, hi, result.y) if np.all(np.isfinite(result.y)) else None)
    return refs


def _refine(H, A, f, lo, hi, y, tol=1e-9):
    upper, lower = np.flatnonzero(y > 1e-7), np.flatnonzero(y < -1e-7)
    act = np.concatenate([upper, lower])
    n, k = H.shape[0], act.size
    kkt = np.block([[H, A[act].T], [A[act], np.zeros((k, k))]])
    rhs = np.concatenate([-f, hi[upper], lo[lower]])
    sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    x, nu = sol[:n], sol[n:]
    Ax = A @ x
    scale = max(1.0, float(np.max(np.abs(hi - lo))))
    feasible = np.all(Ax <= hi + tol * scale) and np.all(Ax >= lo - tol * scale)
    signs = np.all(nu[: upper.size] >= -tol) and np.all(nu[upper.size:] <= tol)
    stationary = np.max(np.abs(H @ x + f + A[act].T @ nu)) <= tol * max(1.0, float(np.max(np.abs(f))))
    return x if (feasible and signs and stationary) else None


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    d, A, qps = _qps(request.param)
    return request.param, d, A, qps, _osqp_reference(d.Omega, A, qps)


def _kkt_residual(H, A, f, lo, hi, x, lam) -> float:
    """DAQP multipliers: lam > 0 on an active upper bound, < 0 on an active lower bound."""
    stationarity = np.max(np.abs(H @ x + f + A.T @ lam))
    Ax = A @ x
    primal = max(0.0, float(np.max(Ax - hi)), float(np.max(lo - Ax)))
    slack_hi, slack_lo = hi - Ax, Ax - lo
    complementarity = np.max(np.abs(np.where(lam > 0, lam * slack_hi, -lam * slack_lo)))
    return max(stationarity, primal, complementarity)


def test_daqp_agrees_with_osqp_to_1e_7_on_every_random_feasible_state(case):
    name, d, A, qps, refs = case
    solver = DaqpSolver(d.Omega, A)
    active, worst, worst_kkt, certified = 0, 0.0, 0.0, 0
    for (f, lo, hi), ref in zip(qps, refs):
        assert solver.solve(f, lo, hi) == QpStatus.OPTIMAL
        worst_kkt = max(worst_kkt, _kkt_residual(d.Omega, A, f, lo, hi, solver.x, solver.multipliers))
        active += bool(np.any(solver.multipliers != 0))
        if ref is not None:
            certified += 1
            worst = max(worst, float(np.max(np.abs(solver.x - ref))) / max(1.0, float(np.max(np.abs(ref)))))
    print(f"\n{name}: {len(qps)} QPs, {active} with active constraints, {certified} OSQP references certified; "
          f"DAQP vs OSQP max error {worst:.2e}, DAQP max KKT residual {worst_kkt:.2e}")
    assert certified >= 0.98 * len(qps)
    assert worst <= 1e-7 and worst_kkt <= 1e-8
    assert 0.2 * len(qps) <= active <= 0.9 * len(qps)  # the comparison covers both regimes


def test_hildreth_error_distribution_against_its_sweep_cap(case):
    """Errors over the QPs where the unconstrained optimum is infeasible (Hildreth sweeps there)."""
    name, d, A, qps, refs = case
    L0 = d.M_du[: d.model.n_inputs]
    du_max = np.array(CASES[name][5], float)
    print(f"\n{name}: Hildreth vs the certified OSQP optimum, over the QPs that need sweeps; "
          "first-move error in units of du_max, eta error relative to max(1, |eta|)")
    print("| sweep cap | QPs swept | capped | first-move err p50 | p90 | p99 | max | eta err p50 | max |")
    p99 = []
    for cap, count in ((38, len(qps)), (150, 200), (600, 200), (2400, 50)):
        h = HildrethSolver(d.Omega, A, max_sweeps=cap)
        move_err, eta_err, capped, converged_err = [], [], 0, []
        pairs = [(qp, ref) for qp, ref in zip(qps, refs) if ref is not None][:count]
        for (f, lo, hi), ref in pairs:
            status = h.solve(f, lo, hi)
            if h.iterations == 0:
                assert np.max(np.abs(h.x - ref)) <= 1e-9 * max(1.0, float(np.max(np.abs(ref))))
                continue
            e_move = float(np.max(np.abs(L0 @ (h.x - ref)) / du_max))
            move_err.append(e_move)
            eta_err.append(float(np.max(np.abs(h.x - ref))) / max(1.0, float(np.max(np.abs(ref)))))
            if status == QpStatus.ITERATION_LIMIT:
                capped += 1
            else:
                assert status == QpStatus.OPTIMAL
                converged_err.append(e_move)
        swept = len(move_err)
        p = np.percentile(move_err, [50, 90, 99, 100])
        p99.append(p[2])
        print(f"| {cap} | {swept} of {len(pairs)} | {capped / swept:.1%} | {p[0]:.1e} | {p[1]:.1e} | {p[2]:.1e} | "
              f"{p[3]:.1e} | {np.median(eta_err):.1e} | {max(eta_err):.1e} |")
        # Converged (the thesis's tolerance on the squared multiplier change) means close:
        assert not converged_err or max(converged_err) < 0.05
    assert p99[-1] <= p99[0]  # more sweeps, no worse


def test_hildreth_returns_the_unconstrained_optimum_without_a_sweep_when_it_is_feasible():
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    h = HildrethSolver(H, np.eye(2))
    f = np.array([0.1, -0.2])
    assert h.solve(f, np.full(2, -10.0), np.full(2, 10.0)) == QpStatus.OPTIMAL
    assert h.iterations == 0 and np.allclose(h.x, -np.linalg.solve(H, f))


def test_hildreth_solves_a_small_active_qp_exactly_given_sweeps():
    H = np.eye(2)
    h = HildrethSolver(H, np.array([[1.0, 1.0]]), max_sweeps=200, tolerance=1e-20)
    assert h.solve(np.array([-1.0, -1.0]), np.array([-1.0]), np.array([1.0])) == QpStatus.OPTIMAL
    assert np.allclose(h.x, [0.5, 0.5], atol=1e-9)


def test_hildreth_at_its_sweep_cap_reports_iteration_limit():
    _, A, qps = _qps("feed+firing 2x2", seed=3)
    d = design_laguerre_mpc(boiler_mpc_plant(["feedwater_flow", "firing_rate"], ["drum_level", "header_pressure"], TS),
                            CASES["feed+firing 2x2"][2])
    h = HildrethSolver(d.Omega, A, max_sweeps=1)
    statuses = {h.solve(*qp) for qp in qps[:50]}
    assert QpStatus.ITERATION_LIMIT in statuses and h.iterations <= 1


def test_daqp_at_its_iteration_limit_reports_iteration_limit():
    H = np.eye(3)
    solver = DaqpSolver(H, np.eye(3), iteration_limit=1)
    assert solver.solve(np.array([-5.0, -5.0, -5.0]), np.full(3, -1.0), np.full(3, 1.0)) == QpStatus.ITERATION_LIMIT


def test_an_infeasible_qp_is_reported_not_raised():
    solver = DaqpSolver(np.eye(2), np.array([[1.0, 0.0], [1.0, 0.0]]))
    status = solver.solve(np.zeros(2), np.array([1.0, -np.inf]), np.array([np.inf, 0.0]))
    assert status == QpStatus.INFEASIBLE
    assert solver.status_counts[QpStatus.INFEASIBLE] == 1 and solver.calls == 1


def test_a_backend_that_raises_is_a_numerical_status():
    class Broken(QpSolver):
        def _solve(self, f, lo, hi):
            raise FloatingPointError("boom")

    solver = Broken(np.eye(2), np.eye(2))
    assert solver.solve(np.zeros(2), -np.ones(2), np.ones(2)) == QpStatus.NUMERICAL
    assert solver.solve_time_s >= 0


def test_a_non_finite_solution_is_a_numerical_status():
    solver = DaqpSolver(np.eye(2), np.eye(2))
    assert solver.solve(np.array([np.nan, 0.0]), -np.ones(2), np.ones(2)) != QpStatus.OPTIMAL


@pytest.mark.parametrize("H, A", [
    (np.array([[1.0, 0.0], [0.0, -1.0]]), np.eye(2)),
    (np.array([[1.0, 2.0], [0.0, 1.0]]), np.eye(2)),
    (np.eye(2), np.ones((2, 3))),
    (np.zeros((0, 0)), np.zeros((0, 0))),
])
def test_bad_qp_data_are_rejected_at_construction(H, A):
    with pytest.raises(QpSetupError):
        HildrethSolver(H, A)


def test_the_config_picks_the_solver_and_rejects_unknown_names():
    assert isinstance(make_solver(QpConfig("hildreth", max_sweeps=5), np.eye(2), np.eye(2)), HildrethSolver)
    daqp_solver = make_solver(QpConfig("daqp", budget_s=50e-6), np.eye(2), np.eye(2))
    assert isinstance(daqp_solver, DaqpSolver) and daqp_solver.iteration_limit == 50
    with pytest.raises(QpSetupError):
        QpConfig("cplex")
    with pytest.raises(QpSetupError):
        QpConfig(fallback="pray")
