"""What the sensors' own noise makes the MPC do, and the estimator fitted so that it stays small.

A design check on the linear model sees no measurement noise, but a transmitter that resolves
``q`` signal units adds quantization noise of standard deviation ``q / sqrt(12)`` (white, for a
signal that moves by more than ``q`` per sample). Through the estimator and the unconstrained
gain that noise becomes moves. The measure here is the stationary RMS of the first move
``du(k)`` of each MV in the plant loop of :mod:`design.laguerre.checks` (plant, estimator,
``u(k-1)``; the noise added to the sampled output), driven by white noise of std ``sigma_i``
on CV ``i``, relative to that MV's rate limit ``du_max`` (per sample). With it near or above 1
the rate limits are active on noise alone and the loop runs as a relay: the shipped 3x3 boiler
design of the first release moved its firing rate by an RMS 8.4 ``du_max`` on the boiler DBC's
sensor resolution and oscillated for the whole HIL hour (docs/mpc.md, diagnosis).

:func:`fit_process_noise` scales the estimator's process noise ``W`` by ``lambda = 10^(-j/8)``
and keeps the largest ``lambda`` it finds whose RMS moves are at most ``fraction * du_max``
for every MV: the fastest estimator, of the given noise shape, that the sensors' resolution
allows. It steps down by decades from ``lambda = 1`` to the first that passes, then by eighths
of a decade from the last that failed (the moves fall as ``lambda`` falls, so this is the
largest on the grid; the record says which was taken). Scaling ``W`` by ``lambda`` is the same
filter as scaling ``V`` by ``1 / lambda``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from design.laguerre.checks import plant_loop
from design.laguerre.estimator import EstimatorError, NoiseModel, kalman_gain
from design.laguerre.plant import MpcPlant
from design.laguerre.prediction import AugmentedModel
from protocol.errors import ConfigurationError

DEFAULT_FRACTION = 0.25  # RMS move from sensor noise per du_max (docs/mpc.md: the HIL figures at 0.1-1)
FIT_STEPS_PER_DECADE = 8
FIT_DECADES = 16  # lambda down to 1e-16


class NoiseBoundError(ConfigurationError):
    """A sensor-noise bound was rejected; ``field`` names the option."""


class NoiseMoveError(EstimatorError):
    """No estimator of the given noise shape keeps the sensor-noise moves within the bound;
    ``record`` has the figures."""

    def __init__(self, reason: str, record: dict):
        super().__init__(reason)
        self.record = record


@dataclass(frozen=True)
class NoiseBound:
    """White measurement noise of std ``sigma`` per CV (signal units; a transmitter resolving
    ``q``: ``q / sqrt(12)``) may move each MV by at most ``fraction * du_max`` RMS (``du_max``
    per sample, one per MV). ``fit``: scale the process noise down until it holds
    (:func:`fit_process_noise`); False: only check."""

    sigma: tuple[float, ...]
    du_max: tuple[float, ...]
    fraction: float = DEFAULT_FRACTION
    fit: bool = True

    def __post_init__(self):
        for name in ("sigma", "du_max"):
            values = tuple(getattr(self, name))
            if not values or not all(_positive(v) for v in values):
                raise NoiseBoundError(name, f"must be finite numbers > 0, got {list(values)}")
            object.__setattr__(self, name, tuple(float(v) for v in values))
        if not _positive(self.fraction):
            raise NoiseBoundError("fraction", f"must be a finite number > 0, got {self.fraction!r}")


def quantization_sigma(resolution) -> tuple[float, ...]:
    """``q / sqrt(12)`` per resolution ``q``: the std of uniform rounding noise."""
    return tuple(float(q) / math.sqrt(12.0) for q in resolution)


def noise_moves(plant: MpcPlant, K: np.ndarray, Kf: np.ndarray, model: AugmentedModel, sigma) -> np.ndarray:
    """Stationary RMS ``du`` per MV (signal units per sample) from white noise of std ``sigma``
    on the sampled CVs, in the unconstrained plant loop; inf if that loop is not stable."""
    Acl, _, Ccl = plant_loop(plant, K, Kf, model.C, model.A, model.B)
    if not np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0:
        return np.full(K.shape[0], np.inf)
    n, na, m = plant.n_states, model.n_states, K.shape[0]
    S = np.diag(np.asarray(sigma, dtype=float))
    # xf = xp + Kf (y + noise - C xp), du = -K xf: the noise enters as -K Kf per sample.
    xf_z = np.hstack([np.zeros((na, n)), np.eye(na), np.zeros((na, m))]) + Kf @ (
        Ccl - np.hstack([np.zeros((Ccl.shape[0], n)), model.C, np.zeros((Ccl.shape[0], m))]))
    du_z, du_n = -K @ xf_z, -K @ Kf @ S
    B_noise = np.vstack([plant.B @ du_n, model.A @ Kf @ S + model.B @ du_n, du_n])
    P = scipy.linalg.solve_discrete_lyapunov(Acl, B_noise @ B_noise.T)
    cov = du_z @ P @ du_z.T + du_n @ du_n.T
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def fit_process_noise(plant: MpcPlant, K: np.ndarray, model: AugmentedModel, noise: NoiseModel,
                      bound: NoiseBound) -> tuple[np.ndarray, float, NoiseModel, dict]:
    """``(Kf, rho_est, noise used, record)``: the estimator of ``noise`` with ``W`` scaled by
    the largest ``lambda`` on the grid (module docstring) meeting ``bound`` (``lambda = 1``
    only, when ``bound.fit`` is False). EstimatorError when none does; the record has the
    figures either way (NoiseMoveError carries it)."""
    m, q = K.shape[0], model.n_outputs
    if len(bound.du_max) != m or len(bound.sigma) != q:
        raise NoiseBoundError("sigma" if len(bound.sigma) != q else "du_max",
                              f"expected {q} sigma (one per CV) and {m} du_max (one per MV), "
                              f"got {len(bound.sigma)} and {len(bound.du_max)}")
    du_max = np.array(bound.du_max)
    record: dict = {"sigma": list(bound.sigma), "du_max": list(bound.du_max), "fraction": bound.fraction,
                    "fit": bound.fit}
    tried: dict[int, tuple] = {}  # j -> (Kf, rho, noise, ratio) or None (no stable estimator)

    def trial(j: int):
        if j not in tried:
            scale = 10.0 ** (-j / FIT_STEPS_PER_DECADE)
            used = replace(noise, w_x=noise.w_x * scale, w_y=_scaled(noise.w_y, scale))
            try:
                Kf, rho = kalman_gain(model, used)
            except EstimatorError as exc:
                record["estimator_refused_at_scale"] = {"scale": scale, "reason": str(exc)}
                tried[j] = None
            else:
                tried[j] = (Kf, rho, used, noise_moves(plant, K, Kf, model, bound.sigma) / du_max)
        return tried[j]

    def passes(j: int) -> bool:
        t = trial(j)
        return t is not None and bool(np.all(t[3] <= bound.fraction))

    found = 0 if passes(0) else None
    if found is None and bound.fit:
        for decade in range(1, FIT_DECADES + 1):
            j = decade * FIT_STEPS_PER_DECADE
            if trial(j) is None:
                break
            if passes(j):
                found = next(i for i in range(j - FIT_STEPS_PER_DECADE + 1, j + 1) if passes(i))
                break
    record["grid_points_tried"] = len(tried)
    if found is not None:
        Kf, rho, used, ratio = tried[found]
        record.update(process_noise_scale=10.0 ** (-found / FIT_STEPS_PER_DECADE),
                      rms_move_over_du_max=ratio.tolist(), estimator_spectral_radius=rho)
        return Kf, rho, used, record
    worst = next((t[3] for _, t in sorted(tried.items(), reverse=True) if t is not None), None)
    if worst is not None:
        record["rms_move_over_du_max"] = worst.tolist()
    raise NoiseMoveError(
        f"sensor noise (std {_fmt(bound.sigma)}) moves the MVs by {_fmt(worst)} du_max RMS (> {bound.fraction:g})"
        + (" for every process-noise scale down to the estimator's limit" if bound.fit else "")
        + ": raise R on the MVs that move, lower q_weight, or lower the Kalman process noise", record)


def _scaled(value, scale: float):
    return tuple(v * scale for v in value) if isinstance(value, tuple) else value * scale


def _fmt(ratio) -> str:
    return "?" if ratio is None else "[" + ", ".join(f"{r:.3g}" for r in ratio) + "]"


def _positive(value) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float, np.floating)) and math.isfinite(value)
            and value > 0)
