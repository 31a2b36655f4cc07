"""The boiler-header plant's side of an MPC coefficient file, for any choice of MVs and CVs.

Bindings, limits and operating point come from :mod:`design.plants.boiler_io` (the same actuator
limits as the PI baseline), restricted to the chosen channels; the limits can be overridden
per MV. An MPC on a subset of the actuators (e.g. firing rate alone) binds only those; the
runtime's supervisor drives the frame's other commands from their own controllers.
"""

from __future__ import annotations

from typing import Sequence

from design.plants.boiler_io import DU_MAX_PER_MINUTE, INPUT_SIGNALS, LOOPS, OUTPUTS, U_MAX, U_MIN
from design.laguerre.plant import MpcPlant, select_plant
from design.linearize import linearize
from simplant.boiler_header import BoilerHeader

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


def boiler_mpc_plant(mvs: Sequence[str], cvs: Sequence[str], Ts: float, model: BoilerHeader | None = None) -> MpcPlant:
    """The boiler-header plant linearized at its operating point, MVs and CVs by name."""
    model = model or BoilerHeader()
    lin = linearize(model)
    return select_plant(
        model.name, lin.A, lin.B, lin.C, lin.D,
        [s.name for s in model.states], [s.name for s in model.inputs], [s.name for s in model.outputs],
        mvs, cvs, Ts,
    )
