"""A centralized (full MIMO) LQG controller with integral action, for comparison runs.

The standard textbook design the thesis compares its independent loops with:
LQR on the plant states and one integral of the error per output, ``xi' = e = -y``, plus a
Kalman filter on all outputs. Signals are normalized first (``y / y_scale``,
``u / u_scale``), so the weights are dimensionless:
``Q = diag(C'C, w_I^2 I)``, ``R = rho I``; process noise ``B B' + 1e-9 I`` at the inputs and
unit sensor noise. The controller is ``du = K dy`` (``Ak, Bk, Ck, Dk``), every entry of K
generally non-zero: each actuator uses every measurement and every integral state.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from design.mu.frequency import StateSpace, minimal


def centralized_lqg(G: StateSpace, y_scale, u_scale, rho: float = 1.0, w_I: float = 0.005) -> dict:
    """``Ak, Bk, Ck, Dk`` of the centralized controller for the continuous plant ``G``."""
    Ny, Nu = np.diag(1.0 / np.asarray(y_scale, float)), np.diag(np.asarray(u_scale, float))
    g = minimal(StateSpace(G.A, G.B @ Nu, Ny @ G.C, Ny @ G.D @ Nu))
    A, B, C, D = g.A, g.B, g.C, g.D
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Aa = np.block([[A, np.zeros((n, p))], [-C, np.zeros((p, p))]])
    Ba = np.vstack([B, -D])
    Q = scipy.linalg.block_diag(C.T @ C, w_I**2 * np.eye(p)) + 1e-12 * np.eye(n + p)
    P = scipy.linalg.solve_continuous_are(Aa, Ba, Q, rho * np.eye(m))
    K = Ba.T @ P / rho
    Kx, Ki = K[:, :n], K[:, n:]
    S = scipy.linalg.solve_continuous_are(A.T, C.T, B @ B.T + 1e-9 * np.eye(n), np.eye(p))
    L = S @ C.T
    Bd = B - L @ D
    Ak = np.block([[A - L @ C - Bd @ Kx, -Bd @ Ki], [np.zeros((p, n)), np.zeros((p, p))]])
    Bk = np.vstack([L, -np.eye(p)])
    Ck = np.hstack([-Kx, -Ki])
    # Undo the normalization: dy_n = Ny dy, du = Nu du_n.
    return {"Ak": Ak, "Bk": Bk @ Ny, "Ck": Nu @ Ck, "Dk": np.zeros((m, p))}
