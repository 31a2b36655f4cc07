"""Laguerre-function MPC designed offline (Wang's formulation as the thesis uses it; docs/mpc.md).

``plant`` (the discrete plant, MVs and CVs, structural reduction), ``network`` (Laguerre
networks), ``prediction`` (augmented model, Omega, Psi, the unconstrained gain),
``constraints`` (u and du rows at future instants), ``output_constraints`` (soft bands on
measured outputs at future instants), ``estimator`` (steady-state Kalman
gain), ``noise`` (the moves the sensors' noise causes, and the estimator fitted to a bound on
them), ``checks`` (the plant loop, recomputed from scratch), ``synthesis`` (the design and
its checks), ``emit`` (the ``laguerre_mpc`` coefficient document); the boiler-header plant's bindings and
limits are a recipe, design/plants/boiler_mpc.py.
"""

from design.laguerre.estimator import EstimatorError, NoiseModel
from design.laguerre.network import LaguerreError, LaguerreNetwork
from design.laguerre.noise import NoiseBound, NoiseBoundError, quantization_sigma
from design.laguerre.output_constraints import BandRows, OutputBand, OutputBandError, design_bands
from design.laguerre.plant import MpcPlant, MpcPlantError, from_linear_plant
from design.laguerre.synthesis import MpcCheckError, MpcDesign, MpcDesignError, MpcTuning, design_laguerre_mpc

__all__ = [
    "BandRows", "OutputBand", "OutputBandError", "design_bands",
    "EstimatorError", "LaguerreError", "LaguerreNetwork", "MpcCheckError", "MpcDesign", "MpcDesignError",
    "MpcPlant", "MpcPlantError", "MpcTuning", "NoiseBound", "NoiseBoundError", "NoiseModel", "design_laguerre_mpc",
    "from_linear_plant", "quantization_sigma",
]
