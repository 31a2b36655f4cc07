"""Algorithm OC (Theorem 3.1): overlapping static/dynamic output feedback, checked in numpy.

The block matrices are rebuilt here by hand (not with ``oc_matrix``) so that the checks are
independent of the module's own construction.
"""

import dataclasses

import numpy as np
import pytest

from design.lmi import overlapping
from design.lmi.overlapping import (
    SynthesisCheckError,
    augment_for_dynamic,
    fixed_modes,
    oc_matrix,
    overlapping_dynamic,
    overlapping_static,
)

# The thesis's Example 3.1: overlapping K = [[k11, k12, 0], [0, k22, k23]], state measured.
A31 = np.array([[1.0, 4.0, 0.0], [1.0, 2.0, 2.0], [0.0, -2.0, 3.0]])
B31 = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
C31 = np.eye(3)
MASK31 = np.array([[1, 1, 0], [0, 1, 1]])
K_THESIS = np.array([[-5.65, -5.99, 0.0], [0.0, -1.79, -7.34]])

# Two coupled unstable scalar subsystems, decentralized, with an interconnection bound.
A2 = np.array([[1.0, 0.5], [0.5, 1.0]])
H2 = np.array([[0.0, 1.0], [1.0, 0.0]])


def _eye(n):
    return np.eye(n)


def unrelaxed(A, B, C, K, X, M, H=None, gamma=None):
    """Theorem 3.1's matrix with Q = M'M at r = 1, G = I, built block by block."""
    n = A.shape[0]
    Acl = A + B @ K @ C
    Z = np.zeros((n, n))
    if H is None:
        F = np.block([[-M.T @ M, Acl.T + M.T, X - M.T], [Acl + M, -_eye(n), Z], [X - M, Z, -_eye(n)]])
    else:
        q = H.shape[0]
        zq = np.zeros((q, n))
        F = np.block([
            [-M.T @ M, Acl.T + M.T, X, H.T, X - M.T],
            [Acl + M, -_eye(n), Z, zq.T, Z],
            [X, Z, -_eye(n), zq.T, Z],
            [H, zq, zq, -gamma * _eye(q), zq],
            [X - M, Z, Z, zq.T, -_eye(n)],
        ])
    return np.linalg.eigvalsh((F + F.T) / 2).max()


def max_real(A, B, C, K):
    return np.linalg.eigvals(A + B @ K @ C).real.max()


@pytest.fixture(scope="module")
def ex31():
    calls = []
    res = overlapping_static(A31, B31, C31, MASK31, on_iteration=lambda *a: calls.append(a))
    return res, calls


# ----------------------------------------------------------------------------- the derivation


def test_schur_complement_is_the_completed_square_plus_the_robust_lyapunov_term():
    rng = np.random.default_rng(4)
    n, q = 3, 2
    Acl, M = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    R = rng.standard_normal((n, n))
    X = R @ R.T + 0.1 * np.eye(n)
    H, gamma = rng.standard_normal((q, n)), 0.7
    F = oc_matrix(Acl, X, M, -M.T @ M, H, gamma)
    lower = F[n:, n:]
    schur = F[:n, :n] - F[:n, n:] @ np.linalg.solve(lower, F[n:, :n])
    E = M + Acl - X
    expected = E.T @ E + Acl.T @ X + X @ Acl + X @ X + H.T @ H / gamma
    assert np.all(np.linalg.eigvalsh(lower) < 0)
    assert schur == pytest.approx(expected, abs=1e-10)  # so F < 0  <=>  expected < 0


def test_scalar_case_unrelaxed_condition_never_holds_for_an_unstable_loop():
    # n = 1: F(m^2) < 0 iff (m + a - x)^2 + 2 a x < 0 (no H): impossible for a >= 0, x > 0.
    for a in (0.0, 0.3, 2.0):
        worst = min(
            np.linalg.eigvalsh(oc_matrix(np.array([[a]]), np.array([[x]]), np.array([[m]]),
                                         np.array([[-m * m]]))).max()
            for x in np.geomspace(1e-4, 1e2, 40) for m in np.linspace(-10, 10, 81)
        )
        assert worst >= -1e-12
    a, x = -1.0, 0.5  # stable: m = x - a makes the Schur complement 2 a x < 0
    F = oc_matrix(np.array([[a]]), np.array([[x]]), np.array([[x - a]]), np.array([[-(x - a) ** 2]]))
    assert np.linalg.eigvalsh(F).max() < 0


# ----------------------------------------------------------------------------- Example 3.1


def test_example_3_1_ccl_returns_a_stabilizing_overlapping_K(ex31):
    res, calls = ex31
    assert res.status == "converged", res.message
    # Cold start Mk = 0 with X_P >= I: 19 iterations here (digest: about 16; thesis: 5).
    assert 10 <= res.iterations <= 30
    assert len(res.objective_history) == res.iterations == len(calls)
    K = res.K
    assert K[0, 2] == 0.0 and K[1, 0] == 0.0  # exactly zero outside the mask
    assert np.all(K[MASK31 == 1] != 0.0)
    assert max_real(A31, B31, C31, K) < 0  # independent eigenvalue check
    assert res.closed_loop_eigenvalues.real.max() < 0
    assert res.spectral_abscissa == pytest.approx(max_real(A31, B31, C31, K))
    # The certificate, rebuilt by hand: X_P >= I and the unrelaxed matrix negative definite.
    assert np.linalg.eigvalsh(res.X_P).min() >= 1 - 1e-6
    assert unrelaxed(A31, B31, C31, K, res.X_P, res.M) <= -1e-6
    assert res.max_eig_unrelaxed <= -1e-6 and calls[-1][2] == res.max_eig_unrelaxed
    assert res.alpha is None and res.gamma is None and res.solver in ("CLARABEL", "SCS")
    assert 0 < res.solve_time_s < 20


def test_thesis_gain_for_example_3_1_is_stabilizing():
    eig = np.linalg.eigvals(A31 + B31 @ K_THESIS @ C31)
    assert eig.real.max() < 0
    assert sorted(eig.real) == pytest.approx([-4.595, -2.014, -0.380], abs=1e-3)


def test_thesis_gain_satisfies_theorem_3_1_with_a_normalized_lyapunov_matrix():
    from scipy.linalg import solve_continuous_lyapunov

    Acl = A31 + B31 @ K_THESIS @ C31
    P = solve_continuous_lyapunov(Acl.T, -np.eye(3))  # Acl'P + P Acl = -I
    X = P / np.linalg.eigvalsh(P).min()  # X_P >= I
    assert unrelaxed(A31, B31, C31, K_THESIS, X, X - Acl) < 0
    # With the literal X_P column (H = 0) and X_P >= I every eigenvalue needs Re < -1/2,
    # and the thesis gain has one at -0.38: that form cannot certify it.
    assert np.linalg.eigvals(Acl).real.max() > -0.5


def test_convex_variant_is_infeasible_on_example_3_1():
    # It implies Acl + Acl' < 0, impossible: (Acl)_22 = A_22 = 2 whatever K (B's row 2 is 0).
    res = overlapping_static(A31, B31, C31, MASK31, variant="convex")
    assert res.status == "infeasible" and res.K is None
    assert res.iterations == 1 and "infeasible" in res.message


def test_convex_variant_solves_in_one_step_where_it_is_feasible():
    res = overlapping_static(A2, np.eye(2), np.eye(2), np.eye(2), H2, variant="convex")
    assert res.status == "converged" and res.iterations == 1
    assert res.K[0, 1] == 0.0 and res.K[1, 0] == 0.0
    assert max_real(A2, np.eye(2), np.eye(2), res.K) < 0
    assert res.alpha == pytest.approx(res.gamma ** -0.5)
    assert unrelaxed(A2, np.eye(2), np.eye(2), res.K, res.X_P, res.M, H2, res.gamma) < 0


# ----------------------------------------------------------------------------- normalization


def test_without_normalization_the_ccl_drifts_to_a_singular_X_P_and_an_unstable_K():
    seen = []
    res = overlapping_static(A31, B31, C31, MASK31, normalize=False,
                             on_iteration=lambda i, obj, me: seen.append(me))
    assert res.status == "not_converged" and res.K is None
    assert "not a proof" in res.message
    # X_P sits on its floor (10 tol), the last iterate is unstable, and the unrelaxed matrix
    # is within 1e-4 of negative semidefinite: a check "largest eigenvalue < 1e-4" (instead of
    # "<= -tol") would have accepted this unstable K.
    assert res.X_P_min_eig == pytest.approx(1e-5, rel=0.05)
    assert res.spectral_abscissa > 1.0
    assert 0 < res.max_eig_unrelaxed < 1e-4 and 0 < seen[-1] < 1e-4


def test_literal_xp_column_with_normalization_does_not_converge_on_example_3_1():
    # H = 0 keeps the X_P (G = I) column of the printed matrix; with X_P >= I the condition
    # then needs Acl'X + X Acl + X^2 < 0, which this plant meets only with very large gains.
    res = overlapping_static(A31, B31, C31, MASK31, np.zeros((1, 3)), max_iterations=30)
    assert res.status == "not_converged" and res.K is None
    assert res.max_eig_unrelaxed > 0.5


def test_reciprocal_projection_scale_r_still_certifies_but_r_below_one_is_refused():
    res = overlapping_static(A31, B31, C31, MASK31, r=2.0)
    assert res.status == "converged"
    assert max_real(A31, B31, C31, res.K) < 0
    # Measured here: r = 2 needs more iterations than r = 1 (28 vs 19), not fewer.
    assert res.iterations <= 50
    with pytest.raises(ValueError, match="r:"):
        overlapping_static(A31, B31, C31, MASK31, r=0.5)


# ----------------------------------------------------------------------------- interconnection


def test_interconnection_bound_gives_alpha_with_an_independent_robust_lyapunov_check():
    B = C = np.eye(2)
    res = overlapping_static(A2, B, C, np.eye(2), H2)
    assert res.status == "converged"
    Acl = A2 + B @ res.K @ C
    X = res.X_P
    robust = Acl.T @ X + X @ Acl + X @ X + H2.T @ H2 / res.gamma
    assert np.linalg.eigvalsh(robust).max() < 0
    assert res.alpha == pytest.approx(1 / np.sqrt(res.gamma)) and res.alpha > 0.5
    assert unrelaxed(A2, B, C, res.K, X, res.M, H2, res.gamma) < 0

    fixed = overlapping_static(A2, B, C, np.eye(2), H2, gamma=1.0)
    assert fixed.status == "converged" and fixed.gamma == 1.0 and fixed.alpha == 1.0
    assert unrelaxed(A2, B, C, fixed.K, fixed.X_P, fixed.M, H2, 1.0) < 0


def test_gamma_without_H_is_refused():
    with pytest.raises(ValueError, match="gamma"):
        overlapping_static(A2, np.eye(2), np.eye(2), np.eye(2), gamma=1.0)


# ----------------------------------------------------------------------------- failures


def test_unstabilizable_plant_is_infeasible_with_no_K():
    for variant in ("ccl", "convex"):
        res = overlapping_static(A31, np.zeros((3, 2)), C31, MASK31, variant=variant)
        assert res.status == "infeasible" and res.K is None
        assert res.closed_loop_eigenvalues is None and "fixed modes" in res.message
    assert fixed_modes(A31, np.zeros((3, 2)), C31, MASK31).size == 3
    assert fixed_modes(A31, B31, C31, MASK31).size == 0


def test_not_stabilizable_by_static_output_feedback_reports_not_converged():
    # Inverted pendulum, position only: s^2 - 1 - k is never Hurwitz, yet it has no fixed mode.
    A = np.array([[0.0, 1.0], [1.0, 0.0]])
    res = overlapping_static(A, [[0.0], [1.0]], [[1.0, 0.0]], [[1]], max_iterations=5)
    assert res.status == "not_converged" and res.K is None
    assert res.iterations == 5 and "5 iterations" in res.message


def test_a_lying_certificate_is_caught_by_the_eigenvalue_check(monkeypatch):
    # Pretend the unrelaxed matrix is negative definite at the first (unstable) iterate.
    monkeypatch.setattr(overlapping, "_max_eig", lambda F: -1.0)
    with pytest.raises(SynthesisCheckError, match="eigenvalues"):
        overlapping_static(A31, B31, C31, MASK31)
    assert issubclass(SynthesisCheckError, ValueError)


@pytest.mark.parametrize("mask", [np.ones((3, 2)), np.ones((2, 2)), np.ones(6), np.ones((2, 4))])
def test_mask_of_the_wrong_size_is_rejected(mask):
    with pytest.raises(ValueError, match="mask"):
        overlapping_static(A31, B31, C31, mask)


def test_mask_entries_must_be_zero_or_one():
    with pytest.raises(ValueError, match="mask"):
        overlapping_static(A31, B31, C31, 2 * MASK31)


@pytest.mark.parametrize(
    "args, name",
    [
        ((A31[:, :2], B31, C31), "A"),
        ((A31, B31[:2], C31), "B"),
        ((A31, B31, C31[:, :2]), "C"),
        ((A31, B31, np.full((3, 3), np.nan)), "C"),
    ],
)
def test_mismatched_shapes_are_rejected(args, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        overlapping_static(*args, MASK31)


def test_bad_options_are_rejected():
    with pytest.raises(ValueError, match="^H:"):
        overlapping_static(A31, B31, C31, MASK31, np.eye(2))
    with pytest.raises(ValueError, match="variant"):
        overlapping_static(A31, B31, C31, MASK31, variant="bmi")
    with pytest.raises(ValueError, match="solver"):
        overlapping_static(A31, B31, C31, MASK31, solver="NOPE")
    with pytest.raises(ValueError, match="max_iterations"):
        overlapping_static(A31, B31, C31, MASK31, max_iterations=0)
    with pytest.raises(TypeError):
        overlapping_static(A31, B31, C31, MASK31, iterations=5)


def test_result_is_frozen_with_read_only_arrays(ex31):
    res, _ = ex31
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.status = "infeasible"
    with pytest.raises(ValueError):
        res.K[0, 0] = 1.0


# ----------------------------------------------------------------------------- dynamic


def test_dynamic_overlapping_controller_respects_the_extended_mask():
    orders = (1, 2)
    A_aug, B_aug, C_aug, mask_aug, _, _, owner = augment_for_dynamic(A31, B31, C31, MASK31, orders)
    assert owner == (0, 1, 1) and mask_aug.shape == (2 + 3, 3 + 3)
    assert np.array_equal(mask_aug[:2, :3], MASK31)  # Dk
    assert np.array_equal(mask_aug[:2, 3:], [[1, 0, 0], [0, 1, 1]])  # Ck: own states only
    assert np.array_equal(mask_aug[2:, :3], MASK31[[0, 1, 1]])  # Bk: owner's measurements
    assert np.array_equal(mask_aug[2:, 3:], [[1, 0, 0], [0, 1, 1], [0, 1, 1]])  # Ak

    res = overlapping_dynamic(A31, B31, C31, MASK31, orders)
    assert res.static.status == "converged", res.static.message
    Ak, Bk, Ck, Dk = res.Ak, res.Bk, res.Ck, res.Dk
    assert Dk[0, 2] == 0 and Dk[1, 0] == 0 and Ck[0, 1:].tolist() == [0, 0] and Ck[1, 0] == 0
    assert np.all(Bk[0, 2] == 0) and np.all(Bk[1:, 0] == 0) and Ak[0, 1:].tolist() == [0, 0]
    closed = np.block([[A31 + B31 @ Dk @ C31, B31 @ Ck], [Bk @ C31, Ak]])
    assert np.linalg.eigvals(closed).real.max() < 0


def test_dynamic_orders_are_validated():
    with pytest.raises(ValueError, match="orders"):
        overlapping_dynamic(A31, B31, C31, MASK31, (1,))
    with pytest.raises(ValueError, match="orders"):
        overlapping_dynamic(A31, B31, C31, MASK31, (1, -1))


# ----------------------------------------------------------------------------- pole regions


def x_form(Acl, X, L, R):
    """kron(L, X) + kron(R, Acl' X) + kron(R', X Acl): the region condition for Acl', by hand."""
    return np.kron(L, X) + np.kron(R, Acl.T @ X) + np.kron(R.T, X @ Acl)


def test_region_pairs_describe_the_region_point_by_point():
    from design.lmi.regions import PoleRegion, characteristic_matrices

    region = PoleRegion(a_min=0.5, zeta=0.6, w_nmax=3.0)
    points = [complex(re, im) for re in np.linspace(-3.5, 0.5, 17) for im in np.linspace(-3.0, 3.0, 13)]
    for s in points:
        inside = all(np.linalg.eigvalsh(L + R * s + R.T * np.conj(s)).max() < 0
                     for L, R in characteristic_matrices(region))
        on_edge = abs(abs(s) - 3.0) < 1e-9 or abs(s.real + 0.5) < 1e-9
        if not on_edge:
            assert inside == bool(region.contains(np.array([s]), tol=0)[0]), s


def test_decay_region_on_example_3_1_moves_every_eigenvalue_left_of_minus_a_min():
    from design.lmi.regions import PoleRegion

    res = overlapping_static(A31, B31, C31, MASK31, region=PoleRegion(a_min=0.5))
    assert res.status == "converged", res.message
    Acl = A31 + B31 @ res.K @ C31
    assert np.linalg.eigvals(Acl).real.max() < -0.5
    X = res.X_P
    # The certificate, rebuilt by hand: the Lyapunov decay inequality with the returned X_P.
    assert np.linalg.eigvalsh(Acl.T @ X + X @ Acl + 2 * 0.5 * X).max() < 0
    assert res.region_max_eig < 0 and res.K[0, 2] == 0 and res.K[1, 0] == 0


def test_disc_and_sector_regions_are_certified_with_the_same_lyapunov_matrix():
    from design.lmi.regions import PoleRegion

    region = PoleRegion(a_min=0.3, zeta=0.5, w_nmax=10.0)
    res = overlapping_static(A31, B31, C31, MASK31, region=region)
    assert res.status == "converged", res.message
    Acl, X = A31 + B31 @ res.K @ C31, res.X_P
    th = np.arccos(0.5)
    disc = x_form(Acl, X, -10.0 * np.eye(2), np.array([[0.0, 1.0], [0.0, 0.0]]))
    sector = x_form(Acl, X, np.zeros((2, 2)), np.array([[np.sin(th), np.cos(th)], [-np.cos(th), np.sin(th)]]))
    assert np.linalg.eigvalsh(disc).max() < 0 and np.linalg.eigvalsh(sector).max() < 0
    assert np.all(region.contains(np.linalg.eigvals(Acl)))


def test_a_fixed_mode_outside_the_region_is_reported_infeasible():
    from design.lmi.regions import PoleRegion

    A = np.diag([1.0, -0.1])  # the stable mode at -0.1 is unreachable from the input
    res = overlapping_static(A, [[1.0], [0.0]], np.eye(2), [[1, 1]], region=PoleRegion(a_min=0.5))
    assert res.status == "infeasible" and res.K is None
    assert "outside the requested region" in res.message


def test_a_warm_start_from_the_thesis_gain_certifies_at_the_first_step():
    res = overlapping_static(A31, B31, C31, MASK31, K0=K_THESIS)
    assert res.status == "converged" and res.iterations == 1
    assert "warm start" in res.message
    assert max_real(A31, B31, C31, res.K) < 0


def test_a_warm_start_gain_must_respect_the_mask():
    with pytest.raises(ValueError, match="^K0:"):
        overlapping_static(A31, B31, C31, MASK31, K0=np.ones((2, 3)))
    with pytest.raises(ValueError, match="^region:"):
        overlapping_static(A31, B31, C31, MASK31, region=(0.5, None, None))
