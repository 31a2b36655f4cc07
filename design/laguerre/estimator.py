"""The state estimator the runtime runs: a steady-state Kalman filter on the augmented model.

Current-estimate form, with the measurement of this sample used before the move::

    xa(k|k)   = xa(k|k-1) + Kf (y(k) - C xa(k|k-1))
    xa(k+1|k) = A xa(k|k) + B du(k)

``Kf = P C' (C P C' + V)^-1`` with ``P`` the stabilizing solution of the filter Riccati
equation (``scipy.linalg.solve_discrete_are`` on ``(A', C')``). Noise model: process noise
``W = blockdiag(w_x I_n, w_y I_q)`` on the augmented state (``w_y``: steps in the outputs,
i.e. unmeasured disturbances the integral action removes), measurement noise ``V = v I_q``.
The prediction error evolves with ``A (I - Kf C)``, which must be Schur stable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from design.closed_loop import schur_refusal, schur_stable
from design.laguerre.prediction import AugmentedModel


class EstimatorError(ValueError):
    """No stabilizing steady-state Kalman gain exists for the given model and noise weights."""


@dataclass(frozen=True)
class NoiseModel:
    """Variances: ``w_x`` per plant-state increment, ``w_y`` per output state, ``v`` per measurement."""

    w_x: float = 1.0
    w_y: float = 1.0
    v: float = 1.0

    def __post_init__(self):
        for name in ("w_x", "w_y", "v"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise EstimatorError(f"kf_{name}: must be a finite number > 0, got {value!r}")


def kalman_gain(model: AugmentedModel, noise: NoiseModel) -> tuple[np.ndarray, float]:
    """``(Kf, rho)``: the filter gain and the spectral radius of ``A (I - Kf C)``."""
    n, q = model.n_plant_states, model.n_outputs
    W = scipy.linalg.block_diag(noise.w_x * np.eye(n), noise.w_y * np.eye(q))
    V = noise.v * np.eye(q)
    try:
        P = scipy.linalg.solve_discrete_are(model.A.T, model.C.T, W, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise EstimatorError(f"no steady-state Kalman filter: the augmented (C, A) is not detectable ({exc})") from exc
    Kf = P @ model.C.T @ np.linalg.inv(model.C @ P @ model.C.T + V)
    rho = float(np.max(np.abs(np.linalg.eigvals(model.A @ (np.eye(model.n_states) - Kf @ model.C)))))
    if not schur_stable(rho):
        raise EstimatorError(schur_refusal("the Kalman filter's error dynamics A (I - Kf C)", rho))
    return Kf, rho
