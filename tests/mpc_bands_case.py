"""A small banded Laguerre MPC for the tests: the boiler's firing rate tracking the header
pressure, with a soft band on the steam temperature it does not track (tracking weight 0)."""

from __future__ import annotations

from design.laguerre import MpcTuning, OutputBand, design_bands, design_laguerre_mpc
from design.laguerre.emit import mpc_document
from design.plants.boiler_mpc import boiler_mpc_fields, boiler_mpc_plant
from simplant.boiler_header import BoilerHeader

TS = 6.0
BAND = OutputBand("steam_temperature", 499.0, 501.0, 1e3)  # degC; cost per degC of violation
BAND_INSTANTS = (1, 2, 5, 10, 30)


def banded_boiler_document(band: OutputBand = BAND) -> dict:
    """The (unsealed) document: MV firing rate, CVs header pressure (tracked) and steam temperature (banded)."""
    model = BoilerHeader()
    mvs, cvs = ["firing_rate"], ["header_pressure", "steam_temperature"]
    plant = boiler_mpc_plant(mvs, cvs, TS, model)
    design = design_laguerre_mpc(plant, MpcTuning(a=(0.7,), N=(4,), Np=60, R=(0.3,), q_weights=(1.0, 0.0),
                                                  instants=(0, 1, 2)))
    bands = design_bands(design.model, design.networks, plant.cv_names, [band], BAND_INSTANTS, 60)
    return mpc_document(design, TS, boiler_mpc_fields(model, mvs, cvs, TS, [0.25], [1.0], [0.016]), bands=bands)
