"""The boiler's default operating point starts without the solver, and is the solver's answer:
the stored root solves the equations, and scipy from the usual guess finds the same point."""

import subprocess
import sys

import numpy as np

import simplant.boiler_header as bh


def _residual(key):
    u2, *targets = key
    targets = np.array(targets)

    def residual(z):
        x, u = z[:11], np.array((z[11], u2, z[12]))
        return np.concatenate((bh._derivative(x, u, 0.0, z[13], 0.0, 0.0), bh._outputs(x, u) - targets))

    return residual


def test_the_stored_root_is_the_one_the_solver_finds():
    from scipy.optimize import root

    key, stored = bh._DEFAULT_ROOT
    residual = _residual(key)
    guess = np.array((6.55, 50.0, -1.0, 0.015, 6.945 * key[0], -0.1758 * key[0], 775.0, 500.0, 0.0, 0.0, 0.0,
                      50.0, 2.0, 0.1))
    sol = root(residual, guess, method="hybr", options={"xtol": 1e-14})
    assert sol.success and np.max(np.abs(residual(stored))) <= bh.ROOT_TOLERANCE
    assert np.linalg.norm(sol.x - stored) <= 1e-9 * np.linalg.norm(stored)


def test_another_operating_point_is_solved():
    model = bh.BoilerHeader(firing_rate_nominal=0.45)
    point = model.operating_point()
    assert abs(point.u[1] - 0.45) < 1e-12 and point.residual < 1e-6


def test_the_default_plant_starts_without_scipy_optimize():
    code = "import sys, simplant.boiler_header as b; b.BoilerHeader().operating_point(); print('scipy.optimize' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.stdout.strip() == "False", result.stderr
