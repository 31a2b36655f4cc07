"""Utility boiler feeding the 900# steam header (seed digest section 3a, thesis chapter 3).

The eleven state equations and three output equations are the thesis's, coefficient for
coefficient. Units (SI unless the thesis's identified model leaves them open):

===== ============================================ ===========
state meaning                                       unit
===== ============================================ ===========
x1    drum pressure (without the spray term x4)     MPa
x2    steam flow from drum to header                kg/s
x3    steam-flow dynamics internal state            kg/s^2
x4    drum-pressure contribution of the spray       MPa
x5    fuel flow (about 6.95 u2 at steady state)     model unit
x6    fuel-flow dynamics internal state             model unit/s
x7    drum fluid density (integrates u1 - x2)       kg/m^3
x8    superheated steam temperature                 degC
x9-11 steam-temperature dynamics internal states    degC/s^k
===== ============================================ ===========

Inputs: u1 feedwater flow (kg/s), u2 firing-rate demand (normalized, fans out to fuel and
air), u3 attemperator spray flow (kg/s). Outputs: drum level (m), header pressure (MPa),
steam temperature (degC).

Two additions where the thesis is silent (both documented in docs/boiler_header.md):

1. **Header load.** The printed model has no load input (its steam flow follows feedwater and
   fuel), and as printed its header cannot reach the 6.306 MPa setpoint at any firing rate
   (it stays at or above 6.336 MPa at level 1 m and 500 degC). We add two terms to the
   steam-flow equation, ``dx2/dt = (printed) + c + b_L (L - L0)``:

   - ``L`` is the 900# header's steam demand (kg/s, a measured disturbance), ``L0`` its
     nominal value, equal to the nominal steam flow (the header consumes what it is sent);
   - ``c`` is a constant bias, solved by root finding together with the operating point so that
     level 1 m, header 6.306 MPa and steam 500 degC hold at the nominal firing rate; it is the
     identification offset of the printed steam-flow model (equal to about 10 kg/s of steady
     steam flow at fixed inputs);
   - ``b_L`` is calibrated by mass balance: when all three outputs are held at their targets,
     a step in demand changes the steady steam flow (and feedwater) one for one.

   Everything downstream of the steam flow (drum pressure through ``r``, drum inventory
   through x7, swell in the level equation, the line drop in the Bernoulli header equation) is
   the printed model.
2. **Spray sign.** The identified steam-temperature model has a *positive* steady-state gain
   from spray flow to temperature (about +203 degC per kg/s), while a real attemperator
   cools. We keep the model as printed: more spray raises the temperature here, and the
   temperature controller's gain is positive accordingly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from simplant.model import ContinuousModel, OperatingPoint, Signal

KPPH_TO_KG_S = 0.45359237 / 3.6  # 1000 lb/h in kg/s (0.126)

STATES = (
    Signal("x1", "MPa", "drum pressure without spray term"),
    Signal("x2", "kg/s", "steam flow"),
    Signal("x3", "kg/s^2", "steam-flow internal state"),
    Signal("x4", "MPa", "spray contribution to drum pressure"),
    Signal("x5", "1", "fuel flow"),
    Signal("x6", "1/s", "fuel-flow internal state"),
    Signal("x7", "kg/m^3", "drum fluid density"),
    Signal("x8", "degC", "superheated steam temperature"),
    Signal("x9", "degC/s", "steam-temperature internal state"),
    Signal("x10", "degC/s^2", "steam-temperature internal state"),
    Signal("x11", "degC/s^3", "steam-temperature internal state"),
)
INPUTS = (
    Signal("feedwater_flow", "kg/s", "u1"),
    Signal("firing_rate", "1", "u2, normalized firing demand"),
    Signal("spray_flow", "kg/s", "u3, attemperator spray"),
)
DISTURBANCES = (Signal("header_load", "kg/s", "steam draw of the 900# header"),)
OUTPUTS = (
    Signal("drum_level", "m", "drum level, deviation model about its mean"),
    Signal("header_pressure", "MPa", "900# header pressure"),
    Signal("steam_temperature", "degC", "superheated steam temperature"),
)


@dataclass(frozen=True)
class LoadCalibration:
    """The two constants of the added load channel (see the module docstring)."""

    steam_flow_bias: float  # c, kg/s^2
    load_gain: float  # b_L, 1/s
    nominal_load: float  # L0, kg/s


@dataclass(frozen=True)
class BoilerHeader(ContinuousModel):
    """The chapter-3 utility boiler and 900# header, with the load channel described above.

    ``firing_rate_nominal`` fixes the one degree of freedom the three output targets leave
    open. Construction solves the operating point and calibrates the load channel (a few ms).
    """

    level_target_m: float = 1.0
    header_target_mpa: float = 6.306
    steam_temp_target_c: float = 500.0
    firing_rate_nominal: float = 0.4

    name = "boiler_header"
    states = STATES
    inputs = INPUTS
    disturbances = DISTURBANCES
    outputs = OUTPUTS

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        cal = self.calibration
        return _derivative(x, u, float(d[0]), cal.steam_flow_bias, cal.load_gain, cal.nominal_load)

    def h(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return _outputs(x, u)

    def operating_point(self) -> OperatingPoint:
        return self._solved[0]

    @property
    def calibration(self) -> LoadCalibration:
        return self._solved[1]

    @cached_property
    def _solved(self) -> tuple[OperatingPoint, LoadCalibration]:
        return _solve_operating_point(self)


def _derivative(
    x: np.ndarray, u: np.ndarray, load: float, bias: float, load_gain: float, load0: float
) -> np.ndarray:
    x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11 = x.tolist()
    u1, u2, u3 = u.tolist()
    r = 1e-4 * x2 / (x1 + x4)
    return np.array(
        (
            -0.0157 * x1 + (1.866 * r + 0.00157) * x5 - 0.0000395 * u1 - 3.545 * r + 0.099333,
            x3 + 0.009151 * u1 + 0.02988 * x5 + 0.2239 * u3 + bias + load_gain * (load - load0),
            -0.001864 * x2 - 0.1533 * x3 - 0.001987 * u1 + 0.03634 * x5 - 0.03288 * u3,
            -0.08 * x4 + 0.0006 * u3,
            x6 + 0.1758 * u2,
            -0.001833 * x5 - 0.1731 * x6 - 0.0177 * u2,
            (u1 - x2) / 155.1411,
            x9 - 0.002324 * u1 + 0.5772 * x5 + 2.194 * u3,
            x10 + 0.002323 * u1 - 0.08838 * x5 - 1.859 * u3,
            x11 - 0.001799 * u1 + 0.06898 * x5 + 1.436 * u3,
            -2.35e-6 * x8 - 0.000531 * x9 - 0.0346 * x10 - 0.8159 * x11
            + 0.001391 * u1 - 0.05352 * x5 - 1.108 * u3,
        )
    )


def _outputs(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    x1, x2, _, x4, x5, _, x7, x8 = x[:8].tolist()
    u1 = float(u[0])
    p_drum = x1 + x4
    level = 0.01028 * x7 + 0.0044963 * x2 + 0.035154 * x5 - 5.71107e-5 * u1 - 7.2741
    # Bernoulli across the steam line: x2 = 30 sqrt(p_drum^2 - p_header^2). A flow larger
    # than the drum pressure can push is outside the model; it reads 0 MPa, which the
    # header-pressure sensor range (4 MPa minimum) saturates and the node counts.
    header = math.sqrt(max(p_drum * p_drum - x2 * x2 / 900.0, 0.0))
    return np.array((level, header, x8))


# The root of the default operating point (firing 0.4; 1 m, 6.306 MPa, 500 degC) as the solver
# finds it, so that a plant starts without importing scipy.optimize (half a second): it is used
# only when it solves the equations to the solver's own tolerance here, else the solver runs.
_DEFAULT_ROOT = ((0.4, 1.0, 6.306, 500.0), np.array((
    6.553536844087485, 55.269146533377956, -1.1893668347677913, 0.016069178137389516, 2.778173486088381,
    -0.07032000000000001, 771.5064090816095, 500.0, -6.175886484084323, 4.100158366291069, -3.168921186495676,
    55.269146533377956, 2.142557084985269, 0.12086851974832714)))
ROOT_TOLERANCE = 1e-9  # max |residual| of an accepted operating point (model units)


def _root(residual, guess: np.ndarray, key: tuple[float, ...]) -> np.ndarray:
    """A root of ``residual``: the stored default one if it is this problem's and still solves
    it, else scipy's hybrid Powell method from ``guess``; RuntimeError if neither converges."""
    stored_key, stored = _DEFAULT_ROOT
    if key == stored_key and float(np.max(np.abs(residual(stored)))) <= ROOT_TOLERANCE:
        return stored.copy()
    from scipy.optimize import root  # here: only a non-default operating point needs the solver

    sol = root(residual, guess, method="hybr", options={"xtol": 1e-14})
    res = float(np.max(np.abs(residual(sol.x))))
    if not sol.success or res > ROOT_TOLERANCE:
        raise RuntimeError(f"boiler_header operating point not found: {sol.message} (residual {res:g})")
    return sol.x


def _solve_operating_point(model: BoilerHeader) -> tuple[OperatingPoint, LoadCalibration]:
    """Root-find x (11), u1, u3 and the bias c with f = 0, y = targets, u2 fixed, L = L0.

    Then calibrate b_L: with unit gain, solve the linearized steady state with the three
    outputs held at target for the steam-flow change per unit demand change, and invert it.
    """
    u2 = model.firing_rate_nominal
    targets = np.array((model.level_target_m, model.header_target_mpa, model.steam_temp_target_c))

    def residual(z: np.ndarray) -> np.ndarray:
        x, u = z[:11], np.array((z[11], u2, z[12]))
        return np.concatenate((_derivative(x, u, 0.0, z[13], 0.0, 0.0), _outputs(x, u) - targets))

    # Initial guess from the linear part of the steady state (fuel 6.95 u2, steam = feed).
    x5 = 6.945 * u2
    guess = np.array(
        (6.55, 50.0, -1.0, 0.015, x5, -0.1758 * u2, 775.0, 500.0, 0.0, 0.0, 0.0, 50.0, 2.0, 0.1)
    )
    z = _root(residual, guess, (u2, *targets.tolist()))
    x, u, bias = z[:11], np.array((z[11], u2, z[12])), float(z[13])
    load0 = float(x[1])  # the header consumes the nominal steam flow

    # Steady-state sensitivity with unit load gain: unknowns dx (11), du (3); equations
    # A dx + B du + e_2 dL = 0 and C dx + D du = 0 (outputs held). Exact linear algebra on the
    # Jacobian by central differences of the smooth model.
    def steady(v: np.ndarray) -> np.ndarray:
        xx, uu, ll = v[:11], v[11:14], v[14]
        return np.concatenate((_derivative(xx, uu, ll, bias, 1.0, load0), _outputs(xx, uu)))

    v0 = np.concatenate((x, u, [load0]))
    jac = np.empty((14, 15))
    for i in range(15):
        step = 1e-6 * max(1.0, abs(v0[i]))
        vp, vm = v0.copy(), v0.copy()
        vp[i] += step
        vm[i] -= step
        jac[:, i] = (steady(vp) - steady(vm)) / (2.0 * step)
    # The level state x7 is a pure integrator: its column is only in the level equation, so
    # the system is square and regular once the level is held.
    dz = np.linalg.solve(jac[:, :14], -jac[:, 14])
    load_gain = 1.0 / float(dz[1])
    calibration = LoadCalibration(steam_flow_bias=bias, load_gain=load_gain, nominal_load=load0)
    d = (load0,)
    point = OperatingPoint(
        x=tuple(x.tolist()),
        u=tuple(u.tolist()),
        d=d,
        y=tuple(_outputs(x, u).tolist()),
        residual=float(np.max(np.abs(_derivative(x, u, load0, bias, load_gain, load0)))),
    )
    return point, calibration
