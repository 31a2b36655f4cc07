"""The fixed RK4 step of the plant node is accurate: halving it changes outputs < 0.1 %."""

import numpy as np

from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader
from simplant.integrate import rk4_step


def _simulate(step_s: float) -> np.ndarray:
    """One hour with the HIL run's input excursions: load +30 kpph at 10 min, input moves."""
    model = BoilerHeader()
    x, u0, d0, _ = model.operating_point().arrays()
    samples = []
    t = 0.0
    while t < 3600.0 - 1e-9:
        u = u0 + (np.array((4.0, 0.03, -0.03)) if t >= 900.0 else 0.0)
        d = d0 + (30.0 * KPPH_TO_KG_S if t >= 600.0 else 0.0)
        for _ in range(int(round(6.0 / step_s))):
            x = rk4_step(model, x, u, d, step_s)
        t += 6.0
        samples.append(model.h(x, u, d))
    return np.array(samples)


def test_halving_the_plant_step_changes_outputs_by_less_than_a_tenth_of_a_percent():
    coarse, fine = _simulate(0.5), _simulate(0.25)
    excursion = coarse.max(axis=0) - coarse.min(axis=0)
    diff = np.abs(coarse - fine).max(axis=0)
    assert np.all(excursion > 0)
    # Stricter than 0.1 % of the value: 0.1 % of each output's excursion during the run.
    assert np.all(diff < 1e-3 * excursion), (diff, excursion)
