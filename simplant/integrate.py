"""Fixed-step integration of a :class:`~simplant.model.ContinuousModel`.

Classic fourth-order Runge-Kutta with inputs held constant over each step (zero-order hold,
as a DAC or a fieldbus actuator holds them). Fixed step so a run is deterministic and its
cost per simulated second is known in advance.
"""

from __future__ import annotations

import numpy as np

from simplant.model import ContinuousModel


def rk4_step(model: ContinuousModel, x: np.ndarray, u: np.ndarray, d: np.ndarray, h: float) -> np.ndarray:
    """One RK4 step of length ``h`` seconds from state ``x``."""
    k1 = model.f(x, u, d)
    k2 = model.f(x + (0.5 * h) * k1, u, d)
    k3 = model.f(x + (0.5 * h) * k2, u, d)
    k4 = model.f(x + h * k3, u, d)
    return x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
