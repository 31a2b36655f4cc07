"""SIMC tuning of paired PI loops (design/simc.py) and whole-sample delays as states
(protocol.plant_file.realize_delays)."""

import numpy as np
import pytest
import scipy.linalg

from design.closed_loop import SCHUR_MARGIN
from design.pid import PidTuning
from design.simc import DETUNING, Fopdt, SimcError, simc_rule, element_model, step_response, tune
from protocol.plant_file import realize_delays

TS = 1.0


def first_order(k, tau, Ts=TS):
    """Discrete (ZOH) k / (tau s + 1) at Ts."""
    a = np.exp(-Ts / tau)
    return np.array([[a]]), np.array([[k * (1 - a)]]), np.array([[1.0]]), np.zeros((1, 1))


def wood_berry():
    """The Wood-Berry column at Ts = 1 min (time in min here), every dead time as states."""
    elements = {(0, 0): (12.8, 16.7, 1), (0, 1): (-18.9, 21.0, 3), (1, 0): (6.6, 10.9, 7), (1, 1): (-19.4, 14.4, 3)}
    As, Bs, Cs = [], [], []
    for (i, j), (k, tau, delay) in elements.items():
        A, B, C, D = realize_delays(*first_order(k, tau), [delay], [0])
        b, c = np.zeros((A.shape[0], 2)), np.zeros((2, A.shape[0]))
        b[:, j], c[i] = B[:, 0], C[0]
        As.append(A), Bs.append(b), Cs.append(c)
    return scipy.linalg.block_diag(*As), np.vstack(Bs), np.hstack(Cs), np.zeros((2, 2))


def test_input_and_output_delays_shift_the_step_response_by_whole_samples():
    A, B, C, D = first_order(2.0, 5.0)
    _, plain = step_response(A, B, C, D, "discrete", TS, 0, 0)
    _, delayed = step_response(A, B, C, D, "discrete", TS, 0, 0, input_delays=[2], output_delays=[1])
    assert np.all(delayed[:3] == 0.0)
    np.testing.assert_allclose(delayed[3:], plain[: len(delayed) - 3], rtol=1e-14, atol=0)


def test_delays_add_exactly_their_states():
    A, B, C, D = realize_delays(np.eye(2) * 0.5, np.eye(2), np.eye(2), np.zeros((2, 2)), [1, 3], [2, 0])
    assert A.shape == (2 + 4 + 2, 2 + 4 + 2) and B.shape == (8, 2) and C.shape == (2, 8)


def test_negative_or_misshaped_delays_are_refused():
    with pytest.raises(ValueError, match="delays"):
        realize_delays(*first_order(1.0, 2.0), [-1], [0])
    with pytest.raises(ValueError, match="delays"):
        realize_delays(*first_order(1.0, 2.0), [1, 1], [0])


def test_the_two_point_fit_recovers_a_first_order_plus_dead_time_element():
    A, B, C, D = realize_delays(*first_order(3.0, 20.0), [4], [0])
    m = element_model(A, B, C, D, "discrete", TS, 0, 0)
    assert m.k == pytest.approx(3.0, rel=1e-9)
    assert m.tau == pytest.approx(20.0, rel=0.05)
    assert m.theta == pytest.approx(4.0 + 0.5 * TS, abs=0.5)  # dead time plus half a period (the hold)


def test_a_continuous_element_gets_half_a_period_of_delay():
    m = element_model(np.array([[-0.1]]), np.array([[0.1]]), np.array([[1.0]]), np.zeros((1, 1)), "continuous", 2.0, 0, 0)
    assert m.k == pytest.approx(1.0, rel=1e-9) and m.tau == pytest.approx(10.0, rel=0.05)
    assert m.theta == pytest.approx(1.0, abs=0.3)


def test_the_simc_rules_on_skogestads_first_order_example():
    # g = e^-s / (10 s + 1) with tau_c = theta = 1 (Skogestad 2003, the tight setting):
    # Kc = 10 / (1 (1 + 1)) = 5, Ti = min(10, 4 (1 + 1)) = 8.
    loop = simc_rule(0, 0, Fopdt(k=1.0, tau=10.0, theta=1.0), 1.0, 0.1)
    assert loop.tau_c == 1.0 and loop.tuning.Kp == pytest.approx(5.0) and loop.tuning.Ti == pytest.approx(8.0)


def test_a_lag_dominant_element_takes_its_time_constant_as_integral_time():
    loop = simc_rule(0, 0, Fopdt(k=2.0, tau=100.0, theta=1.0), 1.0, 0.1)
    assert loop.tuning.Ti == pytest.approx(8.0) and loop.tuning.Kp == pytest.approx(100.0 / (2.0 * 2.0))
    loop = simc_rule(0, 0, Fopdt(k=2.0, tau=3.0, theta=1.0), 1.0, 0.1)
    assert loop.tuning.Ti == pytest.approx(3.0)  # tau < 4 (tau_c + theta)


def test_the_closed_loop_time_constant_is_never_below_the_period():
    assert simc_rule(0, 0, Fopdt(k=1.0, tau=10.0, theta=0.2), 1.0, 1.0).tau_c == 1.0


def test_a_long_dead_time_is_simulated_long_enough_to_be_seen():
    # 60 samples of input delay on a fast lag: the response must still reach its final value
    # within the simulated horizon, and the fit must see the dead time.
    A, B, C, D = realize_delays(*first_order(1.0, 1.0), [60], [0])
    m = element_model(A, B, C, D, "discrete", TS, 0, 0)
    assert m.theta == pytest.approx(60.0 + 0.5 * TS, abs=1.5)


def test_a_user_tuned_loop_needs_no_model():
    A = np.zeros((1, 1))  # an integrator: SIMC's first-order rules would refuse it
    d = tune(A, np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), "continuous", 1.0, [(0, 0)],
             fixed={0: PidTuning(Kp=0.2, Ti=50.0)})
    assert d.loops[0].model is None and d.loops[0].tuning.Kp == 0.2


def test_a_negative_gain_element_gets_a_negative_controller_gain():
    A, B, C, D = first_order(-2.0, 10.0)
    assert tune(A, B, C, D, "discrete", TS, [(0, 0)]).loops[0].tuning.Kp < 0


def test_wood_berry_loops_are_stable_together_with_the_margin():
    d = tune(*wood_berry(), "discrete", TS, [(0, 0), (1, 1)])
    assert d.closed_loop_spectral_radius < 1.0 - SCHUR_MARGIN
    assert d.detuning in DETUNING
    assert [l.tuning.Kp > 0 for l in d.loops] == [True, False]  # reflux raises xD; steam lowers xB


def test_interacting_loops_are_detuned_until_the_whole_loop_is_stable():
    # Each input pushes the other output the other way, twice as hard as its own (RGA 0.2):
    # tight SIMC on each element alone destabilizes the pair, so tau_c grows until the whole
    # loop is stable.
    B = np.array([[1.0, 2.0], [-2.0, 1.0]]) * 0.1
    d = tune(np.diag([0.9, 0.9]), B, np.eye(2), np.zeros((2, 2)), "discrete", TS, [(0, 0), (1, 1)])
    assert d.detuning > DETUNING[0] and d.closed_loop_spectral_radius < 1.0 - SCHUR_MARGIN
    assert all(l.tau_c == pytest.approx(d.detuning * l.model.theta) for l in d.loops)


def test_an_integrating_element_is_refused_naming_its_pair():
    with pytest.raises(SimcError, match=r"pair\[0\].*does not settle"):
        tune(np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), "continuous", 1.0, [(0, 0)])


def test_an_element_without_steady_state_gain_is_refused():
    B = np.array([[1.0, 0.0], [0.0, 1.0]])
    C = np.array([[1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(SimcError, match=r"pair\[0\].*does not respond"):
        tune(np.diag([-1.0, -1.0]), B, C, np.zeros((2, 2)), "continuous", 0.5, [(0, 1)])


def test_a_bad_period_is_refused():
    with pytest.raises(SimcError, match="Ts"):
        tune(*first_order(1.0, 2.0), "discrete", 0.0, [(0, 0)])
