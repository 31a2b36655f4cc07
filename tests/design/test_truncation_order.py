"""The order of a minimal realization is decided at a wide gap of the Hankel singular values,
so the factors by which tiny values differ between machines (other BLAS kernels, other CPUs,
amplified by the fits upstream) do not give one machine an extra state."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from design.mu.frequency import GAP_WINDOW, StateSpace, minimal, truncation_order

RTOL = 1e-9
# The spectrum of one of the boiler's diagonal elements: 4.9e-10 sits a factor 2 under the
# plain threshold 1e-9, where a plain cut keeps 6 states on one machine and 7 on another.
# In the window (1e-11 .. 1e-7) the widest gap is the one below it, down to 1.2e-11: 7 kept.
BOILER = np.array([1.0, 2.9e-2, 1.5e-2, 1.1e-2, 2.1e-6, 7.7e-9, 4.9e-10, 1.2e-11, 0.0, 0.0])


@given(st.floats(0.45e-9, 3e-9))
def test_a_value_near_the_threshold_does_not_move_the_cut(near):
    hsv = BOILER.copy()
    hsv[6] = near  # on either side of rtol: 4.9e-10 here, above 1e-9 where the shipped file was made
    assert truncation_order(hsv, RTOL) == 7  # the widest gap in the window: down to 1.2e-11


def test_values_far_from_the_threshold_are_cut_as_the_threshold_says():
    assert truncation_order(np.array([1.0, 0.3, 1e-3, 1e-16, 1e-18]), RTOL) == 3
    assert truncation_order(np.array([1.0, 0.5]), RTOL) == 2
    assert truncation_order(np.array([0.0, 0.0]), RTOL) == 0


def test_rounding_level_values_below_the_window_are_always_dropped():
    hsv = np.array([1.0, 9.7e-2, 8.2e-11, 3.7e-14, 5.5e-17])
    assert truncation_order(hsv, RTOL) == 2
    assert hsv[2] > RTOL / GAP_WINDOW  # in the window, and still cut: the widest gap is above it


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


@given(st.floats(0.5e-7, 2e-7))
def test_a_value_moving_across_the_windows_upper_end_does_not_move_the_cut(v):
    # Just above rtol * GAP_WINDOW = 1e-7 it is kept by the threshold; just below, the gap
    # above it counts only from the window's end, so the widest gap is still below it.
    assert truncation_order(np.array([1.0, 1e-3, v, 1e-20]), RTOL) == 3


@given(st.floats(0.5e-11, 2e-11))
def test_a_value_moving_across_the_windows_lower_end_does_not_move_the_cut(v):
    # v (at rtol / GAP_WINDOW = 1e-11) makes no gap of its own: the widest is above 2e-10.
    assert truncation_order(np.array([1.0, 1e-3, 2e-10, v, 0.0]), RTOL) == 2


def test_a_weak_unstable_mode_is_kept_by_the_minimal_realization():
    # An unstable mode 1e-8 as strong as the stable one: the gap rule would be free to cut it,
    # the plain cut of the unstable part keeps it (the unstable-pole count depends on it).
    A = np.diag([-1.0, 0.5])
    B = np.array([[1.0], [1e-4]])
    C = np.array([[1.0, 1e-4]])
    m = minimal(StateSpace(A, B, C, np.zeros((1, 1))))
    assert m.n == 2 and np.sum(np.linalg.eigvals(m.A).real > 0) == 1
