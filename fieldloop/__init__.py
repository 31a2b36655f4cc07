"""fieldloop's front door: your plant from its file, a controller for it, and the main job over
CAN, in a few calls (docs/api.md); the ``fieldloop`` command line is built on the same calls.

- :func:`load_plant`: a ``fieldloop.plant/2`` file with its linear model and wire contract;
- :func:`design_pi`, :func:`design_lmi`: coefficient documents for it;
- :func:`save_coefficients`, :func:`coefficients`: the document as the runtime runs it;
- :func:`run_hil`: the plant as a bus node against the controller, setpoint steps by default;
- :class:`Runtime`: the runtime itself on any python-can bus, for your own benches.

The names are loaded on first use (PEP 562): importing one of the package's modules, as the
runtime process and the operator commands do, must not load the design tools with it.
"""

import importlib

_NAMES = {
    "coefficients": "fieldloop.designs", "design_lmi": "fieldloop.designs", "design_pi": "fieldloop.designs",
    "save_coefficients": "fieldloop.designs", "BusConfig": "fieldloop.hil", "RunConfig": "fieldloop.hil",
    "Plant": "fieldloop.plant", "load_plant": "fieldloop.plant", "PlantHilResult": "fieldloop.plant_hil",
    "SetpointStep": "fieldloop.plant_hil", "run_hil": "fieldloop.plant_hil", "Runtime": "runtime.runtime",
    "InputStep": "simplant.plant_scenario",
}
__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name not in _NAMES:
        raise AttributeError(f"module 'fieldloop' has no attribute {name!r}")
    return getattr(importlib.import_module(_NAMES[name]), name)


def __dir__() -> list[str]:
    return __all__
