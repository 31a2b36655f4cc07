"""design.laguerre.network: the Laguerre network identities (Wang 2004)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import lfilter

from design.laguerre.network import N_MAX, LaguerreError, LaguerreNetwork

poles = st.floats(min_value=0.0, max_value=0.95, allow_nan=False)
terms = st.integers(min_value=1, max_value=12)


@settings(max_examples=60, deadline=None)
@given(a=poles, N=terms)
def test_the_orthonormality_identity_al_al_t_plus_l0_l0_t_is_the_identity(a, N):
    assert LaguerreNetwork(a, N).orthonormality_residual() < 1e-13


@settings(max_examples=40, deadline=None)
@given(a=poles, N=terms, K=st.integers(min_value=1, max_value=60))
def test_the_truncated_gram_matrix_misses_exactly_al_to_the_k_squared(a, N, K):
    net = LaguerreNetwork(a, N)
    L = net.functions(K)
    AK = np.linalg.matrix_power(net.Al, K)
    assert np.allclose(np.eye(N) - L.T @ L, AK @ AK.T, atol=1e-12)


def test_the_functions_are_orthonormal_over_a_long_horizon():
    L = LaguerreNetwork(0.7, 6).functions(400)
    assert np.max(np.abs(L.T @ L - np.eye(6))) < 1e-12


@pytest.mark.parametrize("a", [0.0, 0.3, 0.7, 0.9])
def test_the_recursion_gives_the_z_domain_impulse_responses(a):
    """l_i(z) = sqrt(beta)/(1 - a z^-1) ((z^-1 - a)/(1 - a z^-1))^(i-1), by filtering an impulse."""
    N, K = 5, 40
    impulse = np.zeros(K)
    impulse[0] = 1.0
    signal = lfilter([np.sqrt(1 - a * a)], [1.0, -a], impulse)
    L = LaguerreNetwork(a, N).functions(K)
    for i in range(N):
        assert np.allclose(L[:, i], signal, atol=1e-13), i
        signal = lfilter([-a, 1.0], [1.0, -a], signal)


def test_a_zero_gives_unit_pulses_the_classic_free_moves():
    assert np.array_equal(LaguerreNetwork(0.0, 4).functions(6), np.vstack([np.eye(4), np.zeros((2, 4))]))


def test_l0_and_al_are_as_printed():
    net = LaguerreNetwork(0.5, 3)
    beta = 0.75
    assert np.allclose(net.L0, np.sqrt(beta) * np.array([1.0, -0.5, 0.25]))
    assert np.allclose(net.Al, [[0.5, 0, 0], [beta, 0.5, 0], [-0.5 * beta, beta, 0.5]])


def test_cumulative_rows_are_running_sums():
    net = LaguerreNetwork(0.7, 3)
    assert np.allclose(net.cumulative(10)[-1], net.functions(10).sum(axis=0))


@pytest.mark.parametrize("a", [-0.1, 1.0, 1.5, float("nan"), True])
def test_a_pole_outside_0_1_is_rejected_naming_a(a):
    with pytest.raises(LaguerreError) as info:
        LaguerreNetwork(a, 3)
    assert info.value.field == "a"


@pytest.mark.parametrize("N", [0, N_MAX + 1, 2.5, True])
def test_a_bad_number_of_terms_is_rejected_naming_n(N):
    with pytest.raises(LaguerreError) as info:
        LaguerreNetwork(0.5, N)
    assert info.value.field == "N"
