"""A continuous described plant as a ContinuousModel, linearized by design/linearize.py."""

import numpy as np
import pytest

from design.linearize import linearize
from simplant.described import continuous_model
from tests.simplant import two_tanks
from tests.simplant.described_plants import delayed_discrete, linear_2x2, two_tanks as two_tanks_plant


def test_a_callable_plant_linearizes_to_its_jacobians_at_the_operating_point():
    model = continuous_model(two_tanks_plant())
    lin = linearize(model)
    # d(K sqrt h)/dh = K / (2 sqrt h): 0.1 at h1 = 0.25 m; K2 v0 / (2 sqrt h2) = 0.025 at h2 = 1 m.
    assert lin.A == pytest.approx(np.array(((-0.1, 0.0), (0.1, -0.025))), abs=1e-8)
    assert lin.B == pytest.approx(np.array(((1.0, 0.0), (0.0, -two_tanks.K2 * 1.0))), abs=1e-8)
    assert lin.C == pytest.approx(np.eye(2)) and lin.D == pytest.approx(np.zeros((2, 2)))
    assert lin.E.shape == (2, 0) and lin.F.shape == (2, 0)  # no disturbances


def test_the_operating_point_is_x0_u0_with_its_outputs_and_residual():
    op = continuous_model(two_tanks_plant()).operating_point()
    assert op.x == pytest.approx(two_tanks.X0) and op.u == pytest.approx((0.05, 0.5)) and op.d == ()
    assert op.y == pytest.approx(two_tanks.X0)
    assert op.residual < 1e-15


def test_a_linear_continuous_plant_linearizes_to_its_own_matrices():
    desc = linear_2x2()
    lin = linearize(continuous_model(desc))
    for got, want in ((lin.A, desc.dynamics.A), (lin.B, desc.dynamics.B), (lin.C, desc.dynamics.C), (lin.D, desc.dynamics.D)):
        assert got == pytest.approx(want, abs=1e-9)
    assert lin.point.y == pytest.approx(tuple(desc.y0)) and lin.point.residual == 0.0


def test_a_discrete_plant_has_no_continuous_model():
    with pytest.raises(ValueError, match="not continuous"):
        continuous_model(delayed_discrete())
