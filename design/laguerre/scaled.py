"""A Laguerre MPC designed on scaled controlled outputs, returned in the signals' own units.

When the CVs have different units (a gas flow in pu next to a steam flow in kpph), one number
per weight cannot mean the same on both: ``Q = C' diag(w) C`` can be rescaled per CV, but the
estimator's noise model (:class:`~design.laguerre.estimator.NoiseModel`: one ``w_y`` and one
``v`` for every output) cannot. Here the design runs on the plant with outputs
``y_s = S y`` (``S = diag(output_scale)``: one unit of ``y_s`` is a deviation of ``1 / s_i``
signal units that should count alike), so weights and noise variances are per scaled unit,
and the result is mapped back exactly:

with ``T = blockdiag(I_n, S)`` (``xa_s = T xa``), ``A = T^-1 A_s T`` and ``B = T^-1 B_s`` (the
augmented model of the unscaled plant, recomputed and compared), ``Kf = T^-1 Kf_s S``,
``K = K_s T``, ``Psi = Psi_s T``, ``Q = T' Q_s T``; ``Omega`` and the constraint rows do not
change. The eigenvalues of ``A - B K`` and ``A (I - Kf C)`` are those of the scaled design;
the plant loop is rebuilt from the unscaled plant and checked again (independently of the
scaled design's own check), and a mismatch is an error.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from design.closed_loop import schur_stable
from design.laguerre.checks import closed_loop_spectral, plant_loop_checks, spectral
from design.laguerre.plant import MpcPlant
from design.laguerre.prediction import augment
from design.laguerre.synthesis import (
    DC_GAIN_TOL, MpcCheckError, MpcDesign, MpcDesignError, MpcTuning, design_laguerre_mpc, tracked_outputs,
)

_AGREE = 1e-9  # spectral radii of the scaled and the mapped-back loops


def scaled_plant(plant: MpcPlant, output_scale: Sequence[float]) -> MpcPlant:
    """``plant`` with outputs ``S y``; MpcDesignError unless one finite scale > 0 per CV."""
    s = np.asarray(output_scale, dtype=float)
    if s.shape != (plant.C.shape[0],) or not np.all(np.isfinite(s)) or not np.all(s > 0):
        raise MpcDesignError("output_scale", f"expected {plant.C.shape[0]} finite numbers > 0 (one per CV), got {list(output_scale)}")
    return dataclasses.replace(plant, C=s[:, None] * plant.C, D=s[:, None] * plant.D)


def design_scaled_mpc(plant: MpcPlant, tuning: MpcTuning, output_scale: Sequence[float],
                      operating_points: Sequence = ()) -> MpcDesign:
    """The design of :func:`~design.laguerre.synthesis.design_laguerre_mpc` on the scaled
    outputs (``tuning``'s weights and noise per scaled unit; a ``noise_bound``'s ``sigma`` in
    signal units, scaled here), in ``plant``'s units."""
    s = np.asarray(output_scale, dtype=float)
    scaled_plant_ = scaled_plant(plant, output_scale)
    if tuning.noise_bound is not None and len(tuning.noise_bound.sigma) == s.size:
        tuning = dataclasses.replace(tuning, noise_bound=dataclasses.replace(
            tuning.noise_bound, sigma=tuple(s * np.asarray(tuning.noise_bound.sigma))))
    points = [(label, scaled_plant(other, output_scale)) for label, other in operating_points]
    scaled = design_laguerre_mpc(scaled_plant_, tuning, points)
    n = plant.n_states
    T = np.diag(np.concatenate([np.ones(n), s]))
    T_inv = np.diag(1.0 / np.diag(T))
    model = augment(plant.A, plant.B, plant.C, plant.D)
    A_back, B_back = T_inv @ scaled.model.A @ T, T_inv @ scaled.model.B
    model_error = max(float(np.max(np.abs(A_back - model.A))), float(np.max(np.abs(B_back - model.B))))
    K = scaled.K @ T
    Kf = T_inv @ scaled.Kf @ np.diag(s)
    checks = dict(scaled.checks)
    checks["output_scale"] = s.tolist()
    checks["unscaled_model_error"] = model_error
    rho_cl, eig_cl = closed_loop_spectral(model.A, model.B, K, n)
    rho_est, _ = spectral(model.A @ (np.eye(model.n_states) - Kf @ model.C))
    loop = plant_loop_checks(plant, K, Kf, model.C, model.A, model.B, tracked_outputs(scaled.tuning))
    checks["unscaled_closed_loop_spectral_radius"] = rho_cl
    checks["unscaled_estimator_spectral_radius"] = rho_est
    checks["unscaled_plant_loop_spectral_radius"] = loop["spectral_radius"]
    checks["unscaled_plant_loop_dc_gain_error"] = loop["dc_gain_error"]
    scale_of_entries = max(1.0, float(np.max(np.abs(model.A))), float(np.max(np.abs(model.B))))
    if model_error > 1e-12 * scale_of_entries:
        raise MpcCheckError(f"mapping the scaled augmented model back differs from the plant's by {model_error:.3g}", checks)
    for name, back, own in (("closed loop", rho_cl, scaled.checks["closed_loop_spectral_radius"]),
                            ("estimator", rho_est, scaled.checks["estimator_spectral_radius"]),
                            ("plant loop", loop["spectral_radius"], scaled.checks["plant_loop_spectral_radius"])):
        if not (schur_stable(back) and abs(back - own) <= _AGREE):
            raise MpcCheckError(f"{name} in signal units: spectral radius {back:.9g}, scaled design {own:.9g}", checks)
    if not loop["dc_gain_error"] <= DC_GAIN_TOL:
        raise MpcCheckError(f"the unscaled plant loop does not track (dc gain error {loop['dc_gain_error']:.3g})", checks)
    return dataclasses.replace(
        scaled, plant=plant, model=model, Q=T.T @ scaled.Q @ T, Psi=scaled.Psi @ T, K=K, Kf=Kf, checks=checks,
    )
