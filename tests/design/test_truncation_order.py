"""The order of a minimal realization is decided at a gap of the Hankel singular values, so
rounding (other BLAS kernels, other CPUs) cannot give one machine an extra state."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from design.mu.frequency import GAP_WINDOW, StateSpace, minimal, truncation_order

RTOL = 1e-9
# The spectrum of one of the boiler's diagonal elements: 4.9e-10 sits a factor 2 under the
# plain threshold 1e-9, where a plain cut keeps 6 states on one machine and 7 on another.
BOILER = np.array([1.0, 2.9e-2, 1.5e-2, 1.1e-2, 2.1e-6, 7.7e-9, 4.9e-10, 1.2e-11, 0.0, 0.0])


@given(st.floats(0.5e-9, 2e-9))
def test_a_value_near_the_threshold_does_not_move_the_cut(near):
    hsv = BOILER.copy()
    hsv[6] = near  # on either side of rtol
    assert truncation_order(hsv, RTOL) == 5  # the gap after 2.1e-6 (a factor 270)


def test_values_far_from_the_threshold_are_cut_as_the_threshold_says():
    assert truncation_order(np.array([1.0, 0.3, 1e-3, 1e-16, 1e-18]), RTOL) == 3
    assert truncation_order(np.array([1.0, 0.5]), RTOL) == 2
    assert truncation_order(np.array([0.0, 0.0]), RTOL) == 0


def test_rounding_level_values_below_the_window_are_always_dropped():
    hsv = np.array([1.0, 9.7e-2, 8.2e-11, 3.7e-14, 5.5e-17])
    assert truncation_order(hsv, RTOL) == 2
    assert hsv[2] > RTOL / GAP_WINDOW  # in the window, and still cut: the gap before it is 1e9


def test_an_exactly_unobservable_mode_is_removed_and_the_transfer_function_kept():
    A = np.diag([-1.0, -2.0, -5.0])
    B = np.array([[1.0], [1.0], [1.0]])
    C = np.array([[1.0, 1.0, 0.0]])  # the third mode is not seen
    sys = StateSpace(A, B, C, np.zeros((1, 1)))
    m = minimal(sys)
    assert m.n == 2
    s = 0.7j
    g = lambda q: (q.C @ np.linalg.solve(s * np.eye(q.n) - q.A, q.B) + q.D)[0, 0]  # noqa: E731
    assert g(m) == pytest.approx(g(sys), rel=1e-9)
