"""The augmented model, the Laguerre prediction and the cost matrices Omega and Psi.

Augmented model (integral action, Wang's augmented form): state ``xa = [dx(k); y(k)]`` with
``dx(k) = x(k) - x(k-1)``, input ``du(k) = u(k) - u(k-1)``::

    xa(k+1) = A xa(k) + B du(k),   y(k) = C xa(k),
    A = [[An, 0], [Cn An, I]],   B = [Bn; Cn Bn + Dn],   C = [0, I].

``y(k)`` is the output as it is sampled, before the move of cycle ``k`` is applied:
``y(k) = Cn x(k) + Dn u(k-1)`` (the runtime's exchange order). Then
``y(k+1) - y(k) = Cn An dx(k) + (Cn Bn + Dn) du(k)`` exactly, so a plant feedthrough ``Dn``
enters only the output row of ``B``; with ``Dn = 0`` this is Wang's strictly proper form.

Moves ``du_j(k+m) = L_j(m)' eta_j``, one Laguerre network per input, ``eta`` the stacked
coefficients (``n_eta = sum N_j``). Prediction ``xa(k+m|k) = A^m xa(k) + Phi(m)' eta`` with
``Phi(m)' = sum_{i<m} A^(m-1-i) B_L(i)``, ``B_L(i) = [B_1 L_1(i)', ..., B_m L_m(i)']``, by the
recursion ``Phi(m+1)' = A Phi(m)' + B_L(m)``. The cost
``J = sum_{m=1}^{Np} xa(k+m|k)' Q xa(k+m|k) + eta' RL eta`` is
``eta' Omega eta + 2 eta' Psi xa(k) + const`` with::

    Omega = sum_m Phi(m) Q Phi(m)' + RL,   Psi = sum_m Phi(m) Q A^m.

For a setpoint ``r`` the state is offset, ``xa - [0; r]`` (the output block integrates, so
the offset passes through the prediction unchanged). Unconstrained optimum
``eta = -Omega^-1 Psi xa``, first move ``du(k) = -K xa`` with ``K = L0 Omega^-1 Psi`` and
``L0 = blockdiag(L_j(0)')``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg

from design.laguerre.network import LaguerreNetwork


@dataclass(frozen=True, eq=False)
class AugmentedModel:
    """``xa(k+1) = A xa + B du``, ``y = C xa``; the last ``n_outputs`` states are ``y``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    n_plant_states: int

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]


def augment(An: np.ndarray, Bn: np.ndarray, Cn: np.ndarray, Dn: np.ndarray | None = None) -> AugmentedModel:
    """The integral-action augmentation of ``(An, Bn, Cn, Dn)`` (module docstring; ``Dn``
    None: zero)."""
    n, q = An.shape[0], Cn.shape[0]
    A = np.block([[An, np.zeros((n, q))], [Cn @ An, np.eye(q)]])
    B = np.vstack([Bn, Cn @ Bn + (0.0 if Dn is None else Dn)])
    C = np.hstack([np.zeros((q, n)), np.eye(q)])
    return AugmentedModel(A=A, B=B, C=C, n_plant_states=n)


def first_move_map(networks: Sequence[LaguerreNetwork]) -> np.ndarray:
    """``L0 = blockdiag(L_j(0)')``, m x n_eta: ``du(k) = L0 eta``."""
    return scipy.linalg.block_diag(*[net.L0[None, :] for net in networks])


def prediction_matrices(
    model: AugmentedModel,
    networks: Sequence[LaguerreNetwork],
    Np: int,
    Q: np.ndarray,
    RL: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(Omega, Psi)`` over the horizon ``m = 1..Np`` (module docstring)."""
    A, B = model.A, model.B
    L = [net.functions(Np) for net in networks]  # Np x N_j each
    n_eta = sum(net.N for net in networks)
    phi_t = np.zeros((model.n_states, n_eta))  # Phi(m)'
    a_m = np.eye(model.n_states)  # A^m
    omega = np.zeros((n_eta, n_eta))
    psi = np.zeros((n_eta, model.n_states))
    for m in range(Np):
        b_l = np.hstack([np.outer(B[:, j], L[j][m]) for j in range(len(networks))])
        phi_t = A @ phi_t + b_l  # Phi(m+1)'
        a_m = A @ a_m  # A^(m+1)
        qphi = Q @ phi_t
        omega += phi_t.T @ qphi
        psi += qphi.T @ a_m
    omega = omega + RL
    return 0.5 * (omega + omega.T), psi


def unconstrained_gain(Omega: np.ndarray, Psi: np.ndarray, networks: Sequence[LaguerreNetwork]) -> np.ndarray:
    """``K = L0 Omega^-1 Psi`` (m x n_a), by Cholesky: the first move is ``du = -K xa``."""
    factor = scipy.linalg.cho_factor(Omega)
    return first_move_map(networks) @ scipy.linalg.cho_solve(factor, Psi)
