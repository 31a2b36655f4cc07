"""The boiler-header plant's side of every coefficient file: bindings, limits, operating point.

Pairing (thesis chapters 3-4): feedwater -> drum level, firing rate -> header pressure,
spray -> steam temperature. Actuator limits: feedwater pump 0-120 kg/s at 50 kg/s per minute;
firing 5-100 % at 0.2 per minute (0.02 per 6 s sample); spray valve 0-6 kg/s at 2 kg/s per
minute. Rates are given per minute and converted to the file's per-sample ``du_max``.
"""

from __future__ import annotations

from simplant.boiler_header import BoilerHeader

LOOPS = ("drum_level", "header_pressure", "steam_temperature")
INPUT_SIGNALS = ("BoilerSensors.DrumLevel", "BoilerSensors.HeaderPressure", "BoilerSensors.SteamTemp")
OUTPUTS = (
    ("feedwater_flow", "BoilerActuators.FeedwaterFlow"),
    ("firing_rate", "BoilerActuators.FiringRate"),
    ("spray_flow", "BoilerActuators.SprayFlow"),
)
U_MIN = (0.0, 0.05, 0.0)
U_MAX = (120.0, 1.0, 6.0)
DU_MAX_PER_MINUTE = (50.0, 0.2, 2.0)


def boiler_fields(model: BoilerHeader, Ts: float) -> dict:
    """The coefficient-file fields that depend only on the plant and Ts."""
    point = model.operating_point()
    return {
        "operating_point": {
            "u0": list(point.u), "y0": list(point.y),
            "setpoints": [model.level_target_m, model.header_target_mpa, model.steam_temp_target_c],
        },
        "limits": {
            "u_min": list(U_MIN), "u_max": list(U_MAX),
            "du_max": [v * Ts / 60.0 for v in DU_MAX_PER_MINUTE],
        },
        "bindings": {
            "inputs": [{"name": n, "signal": s} for n, s in zip(LOOPS, INPUT_SIGNALS)],
            "outputs": [{"name": n, "signal": s} for n, s in OUTPUTS],
        },
    }
