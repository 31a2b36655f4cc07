"""The boiler-header model: operating point, linear structure, and the added load channel."""

import numpy as np
import pytest

from design.linearize import linearize
from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader


@pytest.fixture(scope="module")
def model():
    return BoilerHeader()


def test_operating_point_meets_the_three_targets(model):
    op = model.operating_point()
    assert op.y == pytest.approx((1.0, 6.306, 500.0), abs=1e-9)
    assert op.residual < 1e-10


def test_operating_point_is_a_steady_state_with_steam_flow_equal_to_feedwater(model):
    x, u, d, _ = model.operating_point().arrays()
    assert np.abs(model.f(x, u, d)).max() < 1e-10
    assert x[1] == pytest.approx(u[0], rel=1e-12)  # steam flow x2 = feedwater u1
    assert d[0] == pytest.approx(x[1])  # the header consumes the nominal steam flow
    assert x[4] == pytest.approx(6.945 * u[1], rel=1e-3)  # fuel about 6.95 u2 (digest)


def test_nominal_inputs_are_inside_the_documented_ranges(model):
    u1, u2, u3 = model.operating_point().u
    assert 35.0 < u1 < 60.0  # steam flow 35-60 kg/s for firing 0.3-0.5 (digest)
    assert u2 == 0.4
    assert 0.0 < u3 < 3.0


def test_linearization_has_the_water_integrator_and_a_right_half_plane_zero(model):
    lin = linearize(model)
    poles = np.linalg.eigvals(lin.A)
    assert np.min(np.abs(poles)) < 1e-9  # one pole at the origin (drum water)
    assert np.all(poles.real < 1e-9)
    n = lin.A.shape[0]
    from scipy.linalg import eigvals

    pencil_a = np.block([[lin.A, lin.B], [lin.C, lin.D]])
    pencil_b = np.block([[np.eye(n), np.zeros((n, 3))], [np.zeros((3, n + 3))]])
    zeros = eigvals(pencil_a, pencil_b)
    zeros = zeros[np.isfinite(zeros)]
    rhp = zeros[zeros.real > 0]
    assert rhp.size > 0
    assert np.min(np.abs(rhp)) == pytest.approx(0.0619, rel=0.1)  # digest: near 0.0619


@pytest.mark.parametrize("step_kpph, rel", [(1.0, 1e-3), (30.0, 0.02)])
def test_load_step_changes_steady_steam_flow_one_for_one_when_outputs_are_held(model, step_kpph, rel):
    # The mass-balance calibration of the added load channel (module docstring) is exact for
    # small steps; the model's curvature costs about 1.3 % at 30 kpph.
    from scipy.optimize import root

    x0, u0, d0, y0 = model.operating_point().arrays()
    step = step_kpph * KPPH_TO_KG_S
    d = d0 + step

    def residual(z):
        x, u = z[:11], z[11:]
        return np.concatenate((model.f(x, u, d), model.h(x, u, d) - y0))

    sol = root(residual, np.concatenate((x0, u0)), method="hybr", options={"xtol": 1e-13})
    assert sol.success
    assert sol.x[1] - x0[1] == pytest.approx(step, rel=rel)
    assert sol.x[11] - u0[0] == pytest.approx(step, rel=rel)


def test_header_pressure_falls_when_the_load_rises_at_fixed_inputs(model):
    from simplant.integrate import rk4_step

    x, u, d, y = model.operating_point().arrays()
    d = d + 30.0 * KPPH_TO_KG_S
    for _ in range(240):
        x = rk4_step(model, x, u, d, 0.5)
    assert model.h(x, u, d)[1] < y[1] - 1e-3


def test_spray_raises_steam_temperature_as_printed(model):
    lin = linearize(model)
    dc = -lin.C @ np.linalg.pinv(lin.A) @ lin.B
    assert dc[2, 2] == pytest.approx(203.0, rel=0.05)
