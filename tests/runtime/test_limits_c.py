"""The compiled output limits (runtime/_limits.c) against the same rules written with numpy.

Hold a non-finite value, limit the rate, then the range, then round to what the actuator
frame carries: the applied outputs must equal the numpy formulation's bit for bit (the same
IEEE operations), for any desired values, including NaN and infinities, and any limits.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from runtime._limits import limit

M = 6
ANY = st.floats(allow_nan=True, allow_infinity=True, width=64)
FINITE = st.floats(-1e6, 1e6, allow_nan=False)


def numpy_limit(desired, u, du, u_min, u_max, offset, quantum) -> tuple[np.ndarray, int]:
    held = ~np.isfinite(desired)
    d = np.where(held, u, desired)
    d = np.minimum(np.maximum(d, u - du), u + du)
    d = np.minimum(np.maximum(d, u_min), u_max)
    return np.rint((d - offset) / quantum) * quantum + offset, int(held.sum())


@settings(max_examples=300, deadline=None)
@given(desired=arrays(float, M, elements=ANY), u=arrays(float, M, elements=FINITE),
       du=arrays(float, M, elements=st.one_of(st.floats(0, 1e3), st.just(np.inf))),
       lo=arrays(float, M, elements=FINITE), width=arrays(float, M, elements=st.floats(0, 1e6)),
       offset=arrays(float, M, elements=st.floats(-1e3, 1e3)),
       quantum=arrays(float, M, elements=st.floats(1e-6, 10.0)))
def test_the_applied_outputs_equal_the_numpy_rules_bit_for_bit(desired, u, du, lo, width, offset, quantum):
    hi = lo + width
    expected, held = numpy_limit(desired, u, du, lo, hi, offset, quantum)
    out_u, out_d = u.copy(), desired.copy()
    assert limit(out_d, out_u, du, lo, hi, offset, quantum) == held
    assert out_u.tobytes() == expected.tobytes()


def test_a_value_stays_within_du_of_the_last_output_and_on_the_grid():
    u = np.array([10.0, 10.0, 10.0])
    desired = np.array([50.0, -50.0, np.nan])
    limit(desired, u, np.full(3, 2.0), np.zeros(3), np.full(3, 100.0), np.zeros(3), np.full(3, 0.5))
    assert u.tolist() == [12.0, 8.0, 10.0]  # up by du, down by du, a NaN holds


def test_vectors_of_the_wrong_length_or_type_are_refused_by_name():
    ok = np.zeros(3)
    with pytest.raises(ValueError, match="quantum"):
        limit(ok.copy(), ok.copy(), ok, ok, ok, ok, np.zeros(2))
    with pytest.raises(ValueError, match="u_min"):
        limit(ok.copy(), ok.copy(), ok, ok.astype(np.float32), ok, ok, ok)
