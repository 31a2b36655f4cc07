"""A nonlinear 2x2 plant for the own-plant tests, given as callables: two coupled tanks whose
linearization at the operating point is the linear plant the tests write as a file
(``tests/own_plant/test_own_plant.py``), plus a quadratic term in each level deviation that
the linearization does not see.

States (absolute, m): the two levels; inputs (L/s): the two pumps; outputs: the levels.
"""

import numpy as np

A = np.array([[-0.05, 0.02], [0.03, -0.08]])  # 1/s
B = np.array([[0.5, 0.1], [0.05, 0.4]])  # m per L
X0 = np.array([20.0, 25.0])  # m
U0 = -np.linalg.solve(B, A @ X0)  # L/s: the pumps that hold X0
CURVATURE = 2e-4  # 1/(m s): the quadratic term's weight


def dynamics(t, x, u):
    dx = np.asarray(x, float) - X0
    return A @ np.asarray(x, float) + B @ np.asarray(u, float) - CURVATURE * dx * np.abs(dx)


def output(x, u):
    return np.array(x, dtype=float)
