"""Callables for the described-plant tests: two gravity-drained tanks in cascade.

States and outputs: levels h1, h2 (m). Inputs: inflow q (m^3/s) to tank 1 and the opening v
(0..1) of tank 2's outlet valve. Tank 1 drains into tank 2 through a fixed orifice::

    A1 dh1/dt = q - K1 sqrt(h1)
    A2 dh2/dt = K1 sqrt(h1) - K2 v sqrt(h2)

An empty tank has no outflow (the square roots see max(h, 0)).
"""

import numpy as np

AREA = 1.0  # m^2, both tanks
K1 = K2 = 0.1  # m^2.5/s
Q0, V0 = 0.05, 0.5  # operating point: h1 = (Q0/K1)^2 = 0.25 m, h2 = (Q0/(K2 V0))^2 = 1 m
X0 = (0.25, 1.0)


def levels_at_rest(q: float, v: float) -> tuple[float, float]:
    """The steady levels for inflow ``q`` and valve opening ``v``, m."""
    return (q / K1) ** 2, (q / (K2 * v)) ** 2


def dynamics(t, x, u):
    h1, h2 = np.maximum(x, 0.0)
    q, v = u
    between = K1 * np.sqrt(h1)
    return np.array(((q - between) / AREA, (between - K2 * v * np.sqrt(h2)) / AREA))


def output(x, u):
    return np.array(x, dtype=float)


def broken_after_5_s(t, x, u):
    """A model with a bug that shows only after t = 5 s: its derivative turns NaN."""
    return np.array((float("nan"), 0.0)) if t > 5.0 else np.zeros(2)


NOT_A_FUNCTION = 42
