"""Design a Laguerre MPC on an :class:`~design.laguerre.plant.MpcPlant`, checked before it is returned.

Weights: ``Q = C' diag(w) C`` on the augmented state (``w`` per controlled output; default
all 1, i.e. ``Q = C'C`` as the thesis intends; ``w = 0`` for a measured output that is only
predicted, e.g. for an output band, :mod:`design.laguerre.output_constraints`, and then not
tracked), ``RL = blockdiag(R_j I_{N_j})``.
Checks (every one must pass, else :class:`MpcCheckError`): each network's orthonormality
identity to 1e-12, ``Omega`` positive definite with ``cond(Omega) <= 1e12``, the
unconstrained closed loop ``A - B K`` and the estimator ``A (I - Kf C)`` inside the unit
circle, the plant loop of :mod:`design.laguerre.checks` stable with unit steady-state gain
(to 1e-6) on the tracked outputs (``w > 0``), and stable too with the plant linearized at every other operating point given.
With ``MpcTuning.noise_bound`` (the sensors' resolution and the rate limits), also the moves
the sensor noise causes (:mod:`design.laguerre.noise`), the estimator's process noise fitted
to it unless the bound says only check. Both exist because a check on the noise-free linear
model at one point passed a boiler MPC that the nonlinear plant over a quantizing bus shook
into a relay oscillation (docs/mpc.md, diagnosis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from design.closed_loop import schur_refusal, schur_stable
from design.laguerre.checks import closed_loop_spectral, operating_point_checks, plant_loop_checks
from design.laguerre.constraints import constraint_matrices
from design.laguerre.estimator import EstimatorError, NoiseModel, kalman_gain
from design.laguerre.network import LaguerreError, LaguerreNetwork
from design.laguerre.noise import NoiseBound, NoiseMoveError, fit_process_noise
from design.laguerre.plant import MpcPlant
from design.laguerre.prediction import AugmentedModel, augment, prediction_matrices, unconstrained_gain
from protocol.errors import ConfigurationError

NP_MAX = 10_000
COND_MAX = 1e12
ORTHONORMALITY_TOL = 1e-12
DC_GAIN_TOL = 1e-6


class MpcDesignError(ConfigurationError):
    """A tuning value was rejected; ``field`` names the option (``a``, ``N``, ``Np``, ``R``, ...)."""


class MpcCheckError(ValueError):
    """The design fails an independent check; nothing may be emitted. ``checks`` has the figures."""

    def __init__(self, reason: str, checks: dict):
        super().__init__(reason)
        self.checks = checks


@dataclass(frozen=True)
class MpcTuning:
    """Per-MV ``a``, ``N``, ``R``; per-CV ``q_weights`` (None: all 1); horizon ``Np`` samples;
    constraint ``instants`` (samples ahead, 0 = the move applied now); the estimator's
    ``noise``; ``noise_bound``: the sensors' noise and the rate limits, checked (and the
    process noise fitted) when given, None: not checked (recorded as such)."""

    a: tuple[float, ...]
    N: tuple[int, ...]
    Np: int
    R: tuple[float, ...]
    instants: tuple[int, ...] = tuple(range(10))
    q_weights: tuple[float, ...] | None = None
    noise: NoiseModel = field(default_factory=NoiseModel)
    noise_bound: NoiseBound | None = None


@dataclass(frozen=True, eq=False)
class MpcDesign:
    """A checked design: everything the coefficient file needs, and the check figures."""

    plant: MpcPlant
    tuning: MpcTuning
    networks: tuple[LaguerreNetwork, ...]
    model: AugmentedModel
    Q: np.ndarray
    RL: np.ndarray
    Omega: np.ndarray
    Psi: np.ndarray
    K: np.ndarray
    Kf: np.ndarray
    M_du: np.ndarray
    M_u: np.ndarray
    checks: dict


def _per(values: Sequence, count: int, name: str, what: str) -> tuple:
    values = tuple(values)
    if len(values) == 1 and count > 1:
        values = values * count  # one value for every MV / CV
    if len(values) != count:
        raise MpcDesignError(name, f"expected {count} values (one per {what}) or one for all, got {len(values)}")
    return values


def _check_tuning(plant: MpcPlant, t: MpcTuning) -> MpcTuning:
    m, q = plant.B.shape[1], plant.C.shape[0]
    a = _per(t.a, m, "a", "MV")
    N = _per(t.N, m, "N", "MV")
    R = _per(t.R, m, "R", "MV")
    for j, r in enumerate(R):
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r < 0:
            raise MpcDesignError("R", f"R[{j}] must be a finite number >= 0, got {r!r}")
    w = (1.0,) * q if t.q_weights is None else _per(t.q_weights, q, "q_weight", "CV")
    for i, v in enumerate(w):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise MpcDesignError("q_weight", f"q_weight[{i}] must be a finite number >= 0, got {v!r}")
    if not any(v > 0 for v in w):
        raise MpcDesignError("q_weight", "at least one CV must be tracked (q_weight > 0)")
    if isinstance(t.Np, bool) or not isinstance(t.Np, (int, np.integer)) or not 1 <= t.Np <= NP_MAX:
        raise MpcDesignError("Np", f"prediction horizon must be an integer in 1..{NP_MAX}, got {t.Np!r}")
    inst = tuple(t.instants)
    if not inst:
        raise MpcDesignError("instants", "at least one constraint instant is needed (0: the move applied now)")
    for k, i in enumerate(inst):
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < t.Np:
            raise MpcDesignError("instants", f"instant {i!r} must be an integer in 0..Np-1 = {t.Np - 1}")
        if k and i <= inst[k - 1]:
            raise MpcDesignError("instants", f"must be strictly increasing, got {list(inst)}")
    if inst[0] != 0:
        raise MpcDesignError("instants", "must include 0: the limits must hold for the move applied now")
    return MpcTuning(a=tuple(float(v) for v in a), N=tuple(int(v) for v in N), Np=int(t.Np),
                     R=tuple(float(v) for v in R), instants=tuple(int(i) for i in inst),
                     q_weights=tuple(float(v) for v in w), noise=t.noise, noise_bound=t.noise_bound)


def tracked_outputs(tuning: MpcTuning) -> tuple[int, ...]:
    """The CVs with a tracking weight (the others are only predicted)."""
    return tuple(i for i, w in enumerate(tuning.q_weights) if w > 0)


def design_laguerre_mpc(plant: MpcPlant, tuning: MpcTuning, operating_points: Sequence = ()) -> MpcDesign:
    """The Laguerre MPC of ``plant`` with ``tuning``; raises on bad input or a failed check.

    ``operating_points``: ``(label, MpcPlant)`` linearizations of the same plant elsewhere (same
    states, MVs, CVs, Ts), on which the plant loop must be stable too
    (:func:`design.laguerre.checks.operating_point_checks`)."""
    tuning = _check_tuning(plant, tuning)
    for label, other in operating_points:
        if (other.state_names, other.mv_names, other.cv_names) != (plant.state_names, plant.mv_names, plant.cv_names) \
                or abs(other.Ts - plant.Ts) > 1e-12 * plant.Ts:
            raise MpcDesignError("operating_points", f"{label}: not the design plant's states, MVs, CVs and Ts")
    networks = []
    for j, (a, N) in enumerate(zip(tuning.a, tuning.N)):
        try:
            networks.append(LaguerreNetwork(a, N))
        except LaguerreError as exc:
            raise MpcDesignError(exc.field, f"MV {j} ({plant.mv_names[j]}): {exc.reason}") from exc
    model = augment(plant.A, plant.B, plant.C, plant.D)
    Q = model.C.T @ np.diag(tuning.q_weights) @ model.C
    RL = np.diag(np.concatenate([np.full(net.N, r) for net, r in zip(networks, tuning.R)]))
    with np.errstate(over="ignore", invalid="ignore"):
        Omega, Psi = prediction_matrices(model, networks, tuning.Np, Q, RL)
    if not (np.all(np.isfinite(Omega)) and np.all(np.isfinite(Psi))):
        rho_plant = float(np.max(np.abs(np.linalg.eigvals(plant.A))))
        raise MpcDesignError(
            "Np", f"the prediction overflows: the discrete plant's spectral radius {rho_plant:.6g} over "
            f"Np = {tuning.Np} samples; shorten Np or Ts")

    checks: dict = {
        "laguerre": [
            {"a": net.a, "N": net.N, "orthonormality_residual": net.orthonormality_residual(),
             "truncation_residual_at_Np": net.truncation_residual(tuning.Np)}
            for net in networks
        ],
        "dropped_states": list(plant.dropped_states),
        "feedthrough_max_abs": float(np.max(np.abs(plant.D))) if plant.D.size else 0.0,  # in the model's B
    }
    worst = max(c["orthonormality_residual"] for c in checks["laguerre"])
    if worst > ORTHONORMALITY_TOL:
        raise MpcCheckError(f"Laguerre orthonormality residual {worst:.3g} > {ORTHONORMALITY_TOL:g}", checks)
    eig_omega = np.linalg.eigvalsh(Omega)
    checks["omega_min_eigenvalue"] = float(eig_omega[0])
    checks["omega_condition_number"] = float(eig_omega[-1] / eig_omega[0]) if eig_omega[0] > 0 else float("inf")
    if not eig_omega[0] > 0 or checks["omega_condition_number"] > COND_MAX:
        raise MpcCheckError(
            f"Omega is not safely positive definite (min eigenvalue {eig_omega[0]:.3g}, condition number "
            f"{checks['omega_condition_number']:.3g} > {COND_MAX:g}): raise R or lower N", checks)

    K = unconstrained_gain(Omega, Psi, networks)
    rho, eig = closed_loop_spectral(model.A, model.B, K, model.n_plant_states)
    checks["closed_loop_spectral_radius"], checks["closed_loop_eigenvalues"] = rho, eig
    if not schur_stable(rho):
        raise MpcCheckError(schur_refusal("the unconstrained closed loop A - B K", rho), checks)
    try:
        if tuning.noise_bound is None:
            Kf, rho_est = kalman_gain(model, tuning.noise)
            checks["sensor_noise"] = "not checked: no sensor resolution and rate limits given"
        else:
            Kf, rho_est, used, checks["sensor_noise"] = fit_process_noise(
                plant, K, model, tuning.noise, tuning.noise_bound)
            checks["kalman_noise_used"] = used.record()
    except NoiseMoveError as exc:
        checks["sensor_noise"] = exc.record
        raise MpcCheckError(str(exc), checks) from exc
    except EstimatorError as exc:
        raise MpcCheckError(str(exc), checks) from exc
    checks["estimator_spectral_radius"] = rho_est
    loop = plant_loop_checks(plant, K, Kf, model.C, model.A, model.B, tracked_outputs(tuning))
    checks["plant_loop_spectral_radius"] = loop["spectral_radius"]
    checks["plant_loop_dc_gain_error"] = loop["dc_gain_error"]
    checks["plant_loop_eigenvalues"] = loop["eigenvalues"]
    if loop["refused"] is not None:
        raise MpcCheckError(loop["refused"], checks)
    if not loop["dc_gain_error"] <= DC_GAIN_TOL:
        raise MpcCheckError(
            f"the plant loop does not track: steady-state gain from setpoint to output differs from I by "
            f"{loop['dc_gain_error']:.3g} (> {DC_GAIN_TOL:g})", checks)
    if operating_points:
        checks["operating_points"] = operating_point_checks(operating_points, K, Kf, model.C, model.A, model.B)
        for point in checks["operating_points"]:
            if point["refused"] is not None:
                raise MpcCheckError(point["refused"] + ": raise R on the MV that exploits a coupling the plant "
                                    "does not keep there", checks)
    else:
        checks["operating_points"] = "not checked: no other operating point given"

    M_du, M_u = constraint_matrices(networks, tuning.instants)
    return MpcDesign(plant=plant, tuning=tuning, networks=tuple(networks), model=model, Q=Q, RL=RL,
                     Omega=Omega, Psi=Psi, K=K, Kf=Kf, M_du=M_du, M_u=M_u, checks=checks)
