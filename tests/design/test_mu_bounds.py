"""Structured singular value bounds on matrices whose mu is known."""

import numpy as np
import pytest

from design.mu.bounds import check_upper, lower_from_q, mu_bounds, scaling_residual, upper_from_scaling
from design.mu.structure import Block, Structure, StructureError

RNG = np.random.default_rng(7)


def _complex(n):
    return RNG.normal(size=(n, n)) + 1j * RNG.normal(size=(n, n))


def test_diagonal_matrix_has_mu_equal_to_its_largest_entry():
    M = np.diag([0.5, -2.0 + 1j, 1.5])
    b = mu_bounds(M, Structure.diagonal(3))
    assert b.upper == pytest.approx(abs(-2 + 1j), rel=1e-6)
    assert b.lower == pytest.approx(abs(-2 + 1j), rel=1e-6)


def test_rank_one_matrix_has_mu_equal_to_the_sum_of_entry_products():
    u, v = RNG.normal(size=4) + 1j * RNG.normal(size=4), RNG.normal(size=4) + 1j * RNG.normal(size=4)
    b = mu_bounds(np.outer(u, v.conj()), Structure.diagonal(4))
    expected = float(np.sum(np.abs(u) * np.abs(v)))
    assert b.lower == pytest.approx(expected, rel=1e-6)
    assert b.upper == pytest.approx(expected, rel=1e-4)


def test_one_repeated_scalar_block_gives_the_spectral_radius():
    M = _complex(4)
    b = mu_bounds(M, Structure((Block(4, "scalar"),)), method="lmi")
    rho = max(abs(np.linalg.eigvals(M)))
    assert b.lower == pytest.approx(rho, rel=1e-9)
    assert b.upper == pytest.approx(rho, rel=1e-3)


def test_one_full_block_gives_the_largest_singular_value():
    M = _complex(4)
    b = mu_bounds(M, Structure((Block(4, "full"),)))
    assert b.upper == pytest.approx(np.linalg.norm(M, 2), rel=1e-12)
    assert b.lower == pytest.approx(np.linalg.norm(M, 2), rel=1e-9)


def test_two_by_two_with_zero_diagonal_has_mu_sqrt_of_the_cycle_product():
    M = np.array([[0, 5000.0 + 1j], [2e-4, 0]])
    b = mu_bounds(M, Structure.diagonal(2))
    assert b.upper == pytest.approx(np.sqrt(abs(M[0, 1] * M[1, 0])), rel=1e-6)


@pytest.mark.parametrize("seed", range(6))
def test_three_scalar_blocks_bounds_meet_and_the_lmi_agrees(seed):
    M = np.random.default_rng(seed).normal(size=(3, 3)) + 1j * np.random.default_rng(seed + 100).normal(size=(3, 3))
    fast = mu_bounds(M, Structure.diagonal(3))
    lmi = mu_bounds(M, Structure.diagonal(3), method="lmi")
    assert fast.gap < 1e-3  # 2S + F <= 3: the upper bound is mu
    assert lmi.upper == pytest.approx(fast.upper, rel=1e-3)
    assert lmi.lower <= lmi.upper


def test_mixed_structure_bounds_are_ordered_and_certified():
    M = _complex(4)
    s = Structure((Block(2, "full"), Block(1), Block(1)))
    b = mu_bounds(M, s)
    assert b.lower <= b.upper <= np.linalg.norm(M, 2) + 1e-12
    assert upper_from_scaling(M, s, b.S) == pytest.approx(b.upper)
    assert lower_from_q(M, s, b.Q) == pytest.approx(b.lower)


def test_the_lower_bound_perturbation_makes_i_minus_m_delta_singular():
    M = _complex(3)
    b = mu_bounds(M, Structure.diagonal(3))
    ev = np.linalg.eigvals(b.Q @ M)
    lam = ev[np.argmax(np.abs(ev))]
    delta = b.Q / lam
    assert np.linalg.norm(delta, 2) == pytest.approx(1 / b.lower)
    assert abs(np.linalg.det(np.eye(3) - M @ delta)) < 1e-9


def test_nilpotent_coupling_has_mu_zero():
    M = np.array([[0, 3.0, 1.0], [0, 0, 2.0], [0, 0, 0]])
    assert mu_bounds(M, Structure.diagonal(3)).upper < 1e-9


def test_a_matrix_of_the_wrong_size_is_rejected():
    with pytest.raises(StructureError, match="must be 3 x 3"):
        mu_bounds(np.eye(2), Structure.diagonal(3))


def test_non_finite_entries_are_rejected():
    with pytest.raises(StructureError, match="non-finite"):
        mu_bounds(np.array([[np.inf, 0], [0, 1]]), Structure.diagonal(2))


def test_a_block_of_unknown_kind_is_rejected():
    with pytest.raises(StructureError, match="kind"):
        Block(2, "real")


def test_the_perron_bound_lies_above_both_bounds_on_a_full_block_structure():
    # Irreducible block norms: the Perron scaling attains rho(N), so the D-scaling bound is below it.
    M = _complex(4)
    s = Structure((Block(2, "full"), Block(1), Block(1)))
    b = mu_bounds(M, s)
    check = check_upper(M, s, b)
    assert b.lower <= b.upper <= check.perron * (1 + 1e-4)


def test_the_scaling_inequality_certifies_the_upper_bound_and_refutes_a_smaller_one():
    M = _complex(3)
    s = Structure((Block(2, "full"), Block(1)))
    b = mu_bounds(M, s)
    assert check_upper(M, s, b).holds
    assert scaling_residual(M, s, b.S, b.upper) >= -1e-9
    assert scaling_residual(M, s, b.S, 0.99 * b.upper) < 0


def test_a_full_block_bound_agrees_with_the_lmi():
    M = _complex(3)
    s = Structure((Block(2, "full"), Block(1)))
    fast, lmi = mu_bounds(M, s), mu_bounds(M, s, method="lmi")
    assert lmi.upper == pytest.approx(fast.upper, rel=1e-3)
    assert fast.gap < 1e-3  # 2S + F <= 3: the upper bound is mu
