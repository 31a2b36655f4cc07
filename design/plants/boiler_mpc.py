"""The boiler-header plant's side of an MPC coefficient file, for any choice of MVs and CVs.

Bindings, limits and operating point come from :mod:`design.plants.boiler_io` (the same actuator
limits as the PI baseline), restricted to the chosen channels; the limits can be overridden
per MV. An MPC on a subset of the actuators (e.g. firing rate alone) binds only those; the
runtime's supervisor drives the frame's other commands from their own controllers.

The sensors' resolution is the DBC's (``BoilerSensors``: level 1 mm, header 0.1 kPa, steam
temperature 0.1 degC; the signal's scale is its quantization step). :func:`boiler_noise`
turns it into the estimator's measurement noise (``v = q^2 / 12`` per CV, the variance of
rounding), the output-disturbance noise (``w_y = v``) and the bound on the moves that noise
may cause (:class:`design.laguerre.NoiseBound`, RMS at most :data:`NOISE_MOVE_FRACTION`
``du_max``), against which the design fits its process noise: without it the 3x3 design passed
every linear check and oscillated in HIL on the 0.1 degC temperature quantum (docs/mpc.md).

:func:`boiler_load_points` gives the plant linearized at the equilibria after header-load
steps (all three outputs at their targets, :data:`LOAD_POINTS_KPPH`), on which the design's
plant loop must be stable too: the feedwater -> header coupling is small and changes sign
and size with the load (-4.7e-5 MPa per kg/s at the nominal point, +2.5e-4 at +100 kpph), so
a design that moves cheap feedwater to trim the header is unstable at +100 kpph.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from design.plants.boiler_io import DU_MAX_PER_MINUTE, INPUT_SIGNALS, LOOPS, OUTPUTS, U_MAX, U_MIN
from design.laguerre.estimator import NoiseModel
from design.laguerre.noise import DEFAULT_FRACTION, NoiseBound, quantization_sigma
from design.laguerre.plant import MpcPlant, select_plant
from design.linearize import linearize
from protocol.database import load_database, resolve_signal
from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader
from simplant.model import OperatingPoint

NOISE_MOVE_FRACTION = DEFAULT_FRACTION  # RMS move from sensor noise per du_max (docs/mpc.md)
W_X = 1.0  # Kalman process noise per plant-state increment before the fit scales it down
LOAD_POINTS_KPPH = (-100.0, -30.0, 30.0, 100.0)  # header-load steps of the thesis's studies, both ways

MVS = tuple(name for name, _ in OUTPUTS)  # feedwater_flow, firing_rate, spray_flow
CVS = LOOPS  # drum_level, header_pressure, steam_temperature


def boiler_mpc_fields(
    model: BoilerHeader,
    mvs: Sequence[str],
    cvs: Sequence[str],
    Ts: float,
    u_min: Sequence[float] | None = None,
    u_max: Sequence[float] | None = None,
    du_max: Sequence[float] | None = None,
) -> dict:
    """Operating point, limits (``du_max`` per sample) and bindings for the chosen channels."""
    point = model.operating_point()
    iu = [MVS.index(n) for n in mvs]
    iy = [CVS.index(n) for n in cvs]
    targets = (model.level_target_m, model.header_target_mpa, model.steam_temp_target_c)
    return {
        "operating_point": {
            "u0": [point.u[i] for i in iu], "y0": [point.y[i] for i in iy], "setpoints": [targets[i] for i in iy],
        },
        "limits": {
            "u_min": list(u_min) if u_min is not None else [U_MIN[i] for i in iu],
            "u_max": list(u_max) if u_max is not None else [U_MAX[i] for i in iu],
            "du_max": list(du_max) if du_max is not None else [DU_MAX_PER_MINUTE[i] * Ts / 60.0 for i in iu],
        },
        "bindings": {
            "inputs": [{"name": CVS[i], "signal": INPUT_SIGNALS[i]} for i in iy],
            "outputs": [{"name": OUTPUTS[i][0], "signal": OUTPUTS[i][1]} for i in iu],
        },
    }


def boiler_mpc_plant(mvs: Sequence[str], cvs: Sequence[str], Ts: float, model: BoilerHeader | None = None,
                     point: OperatingPoint | None = None) -> MpcPlant:
    """The boiler-header plant linearized at ``point`` (default its operating point), MVs and CVs by name."""
    model = model or BoilerHeader()
    lin = linearize(model, point)
    return select_plant(
        model.name, lin.A, lin.B, lin.C, lin.D,
        [s.name for s in model.states], [s.name for s in model.inputs], [s.name for s in model.outputs],
        mvs, cvs, Ts,
    )


def boiler_sensor_resolution(cvs: Sequence[str], db=None) -> tuple[float, ...]:
    """Quantization step of each CV's sensor signal in ``db`` (default: the packaged DBC), signal units."""
    db = db or load_database()
    return tuple(resolve_signal(db, INPUT_SIGNALS[CVS.index(name)]).scale for name in cvs)


def boiler_noise(
    mvs: Sequence[str],
    cvs: Sequence[str],
    Ts: float,
    du_max: Sequence[float] | None = None,
    fraction: float = NOISE_MOVE_FRACTION,
    db=None,
) -> tuple[NoiseModel, NoiseBound]:
    """The estimator's noise shape and the sensor-noise bound for the chosen channels: ``v`` and
    ``w_y`` the sensors' rounding variance ``q^2 / 12``, ``w_x`` :data:`W_X`; the bound on the
    rate limits ``du_max`` (per sample; default the PI baseline's at ``Ts``)."""
    sigma = quantization_sigma(boiler_sensor_resolution(cvs, db))
    variance = tuple(s * s for s in sigma)
    rates = list(du_max) if du_max is not None else [DU_MAX_PER_MINUTE[MVS.index(n)] * Ts / 60.0 for n in mvs]
    return NoiseModel(w_x=W_X, w_y=variance, v=variance), NoiseBound(sigma=sigma, du_max=tuple(rates), fraction=fraction)


def load_equilibrium(model: BoilerHeader, delta_kpph: float) -> OperatingPoint:
    """The steady state with the header load ``delta_kpph`` above nominal and level, header
    pressure and steam temperature at their targets (all three inputs free); ValueError if
    the root finder does not get the residual below 1e-9."""
    nominal = model.operating_point()
    d = np.array((nominal.d[0] + delta_kpph * KPPH_TO_KG_S,))
    targets = np.array((model.level_target_m, model.header_target_mpa, model.steam_temp_target_c))

    def residual(z):
        x, u = z[:11], z[11:]
        return np.concatenate((model.f(x, u, d), model.h(x, u, d) - targets))

    from scipy.optimize import root  # here: only the load points need the solver

    z0 = np.concatenate((nominal.x, nominal.u))
    best = None
    for method in ("hybr", "lm"):
        sol = root(residual, z0, method=method, options={"xtol": 1e-15} if method == "hybr" else {"xtol": 1e-15, "ftol": 1e-15})
        res = float(np.max(np.abs(residual(sol.x))))
        if best is None or res < best[1]:
            best = (sol.x, res)
        if res <= 1e-9:
            break
    z, res = best
    if res > 1e-9:
        raise ValueError(f"boiler_header: no equilibrium at {delta_kpph:+g} kpph (residual {res:g})")
    x, u = z[:11], z[11:]
    return OperatingPoint(x=tuple(x.tolist()), u=tuple(u.tolist()), d=tuple(d.tolist()),
                          y=tuple(model.h(x, u, d).tolist()), residual=float(np.max(np.abs(model.f(x, u, d)))))


def boiler_load_points(mvs: Sequence[str], cvs: Sequence[str], Ts: float, model: BoilerHeader | None = None,
                       loads_kpph: Sequence[float] = LOAD_POINTS_KPPH) -> list[tuple[str, MpcPlant]]:
    """``(label, plant)`` linearized at :func:`load_equilibrium` for each load step, for
    ``design_laguerre_mpc(..., operating_points=...)``."""
    model = model or BoilerHeader()
    return [(f"{kpph:+g} kpph", boiler_mpc_plant(mvs, cvs, Ts, model, load_equilibrium(model, kpph)))
            for kpph in loads_kpph]
