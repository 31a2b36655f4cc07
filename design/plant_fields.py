"""The coefficient-file fields that bind a controller to a described plant's signals.

A controller's input ``k`` is a plant output (its sensor signal on the bus), its output ``k`` a
plant input (its actuator signal); ``e = setpoint - y`` per input, deviation variables about
the plant's operating point. Limits are the actuators' declared ranges; the plant file declares
no rate limit, so ``du_max`` is the whole range per sample (the supervisor still clamps).
"""

from __future__ import annotations

from collections.abc import Sequence

from protocol.bus_contract import BusContract
from protocol.plant_file import PlantDescription


def plant_fields(desc: PlantDescription, contract: BusContract, outputs: Sequence[int] | None = None,
                 inputs: Sequence[int] | None = None) -> dict:
    """``operating_point``, ``limits`` and ``bindings`` for a controller reading plant outputs
    ``outputs`` and driving plant inputs ``inputs`` (0-based, in the controller's order;
    default: all, in model order)."""
    rows = list(range(len(desc.outputs))) if outputs is None else list(outputs)
    cols = list(range(len(desc.inputs))) if inputs is None else list(inputs)
    measured = [desc.outputs[i] for i in rows]
    driven = [desc.inputs[j] for j in cols]
    return {
        "operating_point": {
            "u0": [s.nominal for s in driven],
            "y0": [s.nominal for s in measured],
            "setpoints": [s.nominal for s in measured],
        },
        "limits": {
            "u_min": [s.minimum for s in driven],
            "u_max": [s.maximum for s in driven],
            "du_max": [s.maximum - s.minimum for s in driven],
        },
        "bindings": {
            "inputs": [{"name": s.name, "signal": contract.sensors[i]} for s, i in zip(measured, rows)],
            "outputs": [{"name": s.name, "signal": contract.actuators[j]} for s, j in zip(driven, cols)],
        },
    }
