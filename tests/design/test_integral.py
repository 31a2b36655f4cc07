"""Integral action by augmentation (design/integral.py)."""

import numpy as np

from design.integral import integral_controller, with_integrators
from design.plant_model import Subsystem, make_plant


def plant():
    return make_plant("p", [[-1.0, 0.2], [0.1, -2.0]], [[1.0, 0.0], [0.0, 1.0]], np.eye(2), [[0.0, 0.1], [0.0, 0.0]],
                      subsystems=[Subsystem((0,), (0,), (0,)), Subsystem((1,), (1,), (1,))],
                      input_names=["u1", "u2"], output_names=["y1", "y2"])


def test_each_output_gets_a_measured_integrator_in_its_own_subsystem():
    aug = with_integrators(plant())
    assert aug.A.shape == (4, 4) and aug.C.shape == (4, 4) and aug.B.shape == (4, 2)
    assert [s.states for s in aug.subsystems] == [(0, 2), (1, 3)]
    assert [s.outputs for s in aug.subsystems] == [(0, 2), (1, 3)]
    np.testing.assert_array_equal(aug.structure, [[True, False, True, False], [False, True, False, True]])


def test_the_integrators_integrate_the_outputs_feedthrough_included():
    aug = with_integrators(plant())
    p = plant()
    np.testing.assert_array_equal(aug.A_nominal[2:, :2], p.C)  # z' = C x + D u
    np.testing.assert_array_equal(aug.B[2:], p.D)
    np.testing.assert_array_equal(aug.C[2:, 2:], np.eye(2))


def test_the_combined_controller_is_the_synthesized_one_fed_with_its_integrals():
    # Any Ak..Dk on measurements (dy, z): at every frequency, u/dy of the combined controller
    # equals K_y(s) + K_z(s) / s.
    rng = np.random.default_rng(0)
    ctrl = {"Ak": -np.eye(3) + 0.1 * rng.standard_normal((3, 3)), "Bk": rng.standard_normal((3, 4)),
            "Ck": rng.standard_normal((2, 3)), "Dk": rng.standard_normal((2, 4))}
    combined = integral_controller(ctrl, 2)
    for s in (0.3j, 1.0 + 2.0j):
        def tf(c, n):
            return c["Ck"] @ np.linalg.solve(s * np.eye(n) - c["Ak"], c["Bk"]) + c["Dk"]
        K = tf(ctrl, 3)
        expected = K[:, :2] + K[:, 2:] / s
        np.testing.assert_allclose(tf(combined, 5), expected, rtol=1e-10, atol=1e-12)
