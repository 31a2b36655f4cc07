"""The diagonal approximation keeps G's unstable-pole count; the helpers it relies on."""

import numpy as np
import pytest

from design.mu.approximation import ApproximationError, diagonal_approximation, hinf_norm
from design.mu.frequency import StateSpace, minimal, split_unstable, unstable_count
from design.mu.interaction import paired_system
from design.plant_model import load_plant_file
from tests.conftest import REPO


def _plant(name):
    return paired_system(load_plant_file(REPO / "examples" / "plants" / f"{name}.json"))


def test_the_unstable_example_has_one_rhp_pole_but_its_plain_diagonal_has_two():
    G = _plant("unstable_2x2")
    assert unstable_count(G) == 1
    assert sum(unstable_count(minimal(G.sub([i], [i]))) for i in range(2)) == 2


def test_the_approximation_keeps_the_rhp_pole_count_and_reports_the_antistable_fit_error():
    G = _plant("unstable_2x2")
    approx = diagonal_approximation(G)
    assert approx.unstable_plant == approx.unstable_approximation == 1
    assert sum(unstable_count(e) for e in approx.elements) == 1
    assert approx.assignment == (0,)  # the pole dominates G_11 (residue 1 against 0.09)
    # Loop 2 loses the pole: its error is the whole unstable part 0.09 / (s - 0.05), norm 1.8.
    assert approx.antistable_error[1] == pytest.approx(1.8, rel=1e-4)
    assert approx.antistable_error[0] < 1e-3


def test_a_stable_plant_keeps_its_plain_diagonal():
    approx = diagonal_approximation(_plant("stable_3x3"))
    assert approx.method.startswith("diagonal part")
    assert approx.antistable_error == (0.0, 0.0, 0.0)


def test_a_pole_cancelled_by_a_zero_is_not_counted():
    # (s - 1) / ((s - 1)(s + 2)): the unstable mode is unobservable.
    A = np.array([[1.0, 0.0], [0.0, -2.0]])
    sys = StateSpace(A, np.array([[1.0], [1.0]]), np.array([[0.0, 1.0]]), np.zeros((1, 1)))
    assert unstable_count(sys) == 0
    assert minimal(sys).n == 1


def test_the_stable_and_unstable_parts_add_up_to_the_plant():
    G = _plant("unstable_2x2")
    stable, unstable = split_unstable(G)
    w = np.array([0.01, 0.3, 3.0])
    assert stable.response(w) + unstable.response(w) == pytest.approx(G.response(w))
    assert stable.is_stable() and np.all(np.linalg.eigvals(unstable.A).real > 0)


def test_hinf_norm_of_a_first_order_lag_is_its_dc_gain():
    assert hinf_norm(StateSpace([[-2.0]], [[1.0]], [[3.0]], [[0.0]])) == pytest.approx(1.5, rel=1e-5)


def test_hinf_norm_of_a_resonance_is_its_peak():
    # 1 / (s^2 + 0.2 s + 1): peak 1 / (2 zeta sqrt(1 - zeta^2)) with zeta = 0.1.
    sys = StateSpace([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    assert hinf_norm(sys) == pytest.approx(1 / (0.2 * np.sqrt(0.99)), rel=1e-5)


def test_a_discrete_plant_is_refused_by_the_approximation():
    G = StateSpace([[0.5]], [[1.0]], [[1.0]], [[0.0]], Ts=1.0)
    with pytest.raises(ApproximationError, match="continuous"):
        diagonal_approximation(G)
