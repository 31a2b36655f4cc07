"""The state estimator the runtime runs: a steady-state Kalman filter on the augmented model.

Current-estimate form, with the measurement of this sample used before the move::

    xa(k|k)   = xa(k|k-1) + Kf (y(k) - C xa(k|k-1))
    xa(k+1|k) = A xa(k|k) + B du(k)

``Kf = P C' (C P C' + V)^-1`` with ``P`` the stabilizing solution of the filter Riccati
equation (``scipy.linalg.solve_discrete_are`` on ``(A', C')``). Noise model: process noise
``W = blockdiag(w_x I_n, diag(w_y))`` on the augmented state (``w_y``: steps in the outputs,
i.e. unmeasured disturbances the integral action removes; the output block is a random walk,
so the estimate of an output disturbance integrates and tracking is offset-free), measurement
noise ``V = diag(v)``. ``w_y`` and ``v`` take one value for every CV or one per CV, in the
CV's unit squared (per sample): a sensor that resolves ``q`` has ``v >= q^2 / 12``.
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
    """Variances: ``w_x`` per plant-state increment; ``w_y`` per output state and ``v`` per
    measurement, each one number for every CV or a tuple with one per CV."""

    w_x: float = 1.0
    w_y: float | tuple[float, ...] = 1.0
    v: float | tuple[float, ...] = 1.0

    def __post_init__(self):
        for name in ("w_x", "w_y", "v"):
            value = getattr(self, name)
            values = value if isinstance(value, (tuple, list)) and name != "w_x" else (value,)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
            if not values or not all(_positive(v) for v in values):
                raise EstimatorError(f"kf_{name}: must be finite numbers > 0, got {value!r}")

    def per_cv(self, name: str, q: int) -> np.ndarray:
        """``w_y`` or ``v`` as ``q`` variances (EstimatorError if a tuple has another length)."""
        value = getattr(self, name)
        values = np.atleast_1d(np.asarray(value, dtype=float))
        if values.size == 1:
            return np.full(q, float(values[0]))
        if values.size != q:
            raise EstimatorError(f"kf_{name}: expected one value or {q} (one per CV), got {values.size}")
        return values

    def record(self) -> dict:
        """JSON-ready: scalars stay numbers, per-CV values lists."""
        return {name: (list(v) if isinstance(v, tuple) else v)
                for name, v in (("w_x", self.w_x), ("w_y", self.w_y), ("v", self.v))}


def _positive(value) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float, np.floating)) and bool(np.isfinite(value))
            and value > 0)


def kalman_gain(model: AugmentedModel, noise: NoiseModel) -> tuple[np.ndarray, float]:
    """``(Kf, rho)``: the filter gain and the spectral radius of ``A (I - Kf C)``."""
    n, q = model.n_plant_states, model.n_outputs
    W = scipy.linalg.block_diag(noise.w_x * np.eye(n), np.diag(noise.per_cv("w_y", q)))
    V = np.diag(noise.per_cv("v", q))
    try:
        P = scipy.linalg.solve_discrete_are(model.A.T, model.C.T, W, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise EstimatorError(f"no steady-state Kalman filter: the augmented (C, A) is not detectable ({exc})") from exc
    Kf = P @ model.C.T @ np.linalg.inv(model.C @ P @ model.C.T + V)
    rho = float(np.max(np.abs(np.linalg.eigvals(model.A @ (np.eye(model.n_states) - Kf @ model.C)))))
    if not schur_stable(rho):
        raise EstimatorError(schur_refusal("the Kalman filter's error dynamics A (I - Kf C)", rho))
    return Kf, rho
