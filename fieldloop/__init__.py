"""fieldloop's front door: your plant from its file, a controller for it, and the main job over
CAN, in a few calls (docs/api.md); the ``fieldloop`` command line is built on the same calls.

- :func:`load_plant`: a ``fieldloop.plant/2`` file with its linear model and wire contract;
- :func:`design_pi`, :func:`design_lmi`: coefficient documents for it;
- :func:`save_coefficients`, :func:`coefficients`: the document as the runtime runs it;
- :func:`run_hil`: the plant as a bus node against the controller, setpoint steps by default;
- :class:`Runtime`: the runtime itself on any python-can bus, for your own benches.
"""

from fieldloop.designs import coefficients, design_lmi, design_pi, save_coefficients
from fieldloop.hil import BusConfig, RunConfig
from fieldloop.plant import Plant, load_plant
from fieldloop.plant_hil import PlantHilResult, SetpointStep, run_hil
from runtime.runtime import Runtime
from simplant.plant_scenario import InputStep

__all__ = [
    "BusConfig", "InputStep", "Plant", "PlantHilResult", "RunConfig", "Runtime", "SetpointStep", "coefficients",
    "design_lmi", "design_pi", "load_plant", "run_hil", "save_coefficients",
]
