"""Independent checks of a Laguerre MPC design, recomputed from the plant, not the design's algebra.

The plant loop: the discrete plant ``x+ = An x + Bn u``, sampled output
``y(k) = Cn x(k) + Dn u(k-1)`` (measured before the new move is applied, so a feedthrough
closes no algebraic loop), and the unconstrained MPC exactly as the runtime runs it:
estimator, ``du = -K (xa(k|k) - [0; r])``, ``u = u(k-1) + du``. States
``[x; xa(k|k-1); u(k-1)]``. Its eigenvalues must lie inside the unit circle, and its
steady-state gain from ``r`` to ``y`` must be the identity (offset-free tracking) on the
tracked outputs (an output with tracking weight 0 is only predicted), both computed here from
scratch.
"""

from __future__ import annotations

import numpy as np

from design.closed_loop import schur_refusal, schur_stable
from design.laguerre.plant import MpcPlant


def plant_loop(plant: MpcPlant, K: np.ndarray, Kf: np.ndarray, Ca: np.ndarray, Aa: np.ndarray, Ba: np.ndarray):
    """``(Acl, Bcl, Ccl)`` of the plant loop with setpoint input ``r`` and output ``y``."""
    n, m, q = plant.n_states, plant.B.shape[1], plant.C.shape[0]
    na = Aa.shape[0]
    # Row blocks as maps from z = [x; xp; u_prev] and r.
    y_z = np.hstack([plant.C, np.zeros((q, na)), plant.D])
    xf_z = np.hstack([np.zeros((na, n)), np.eye(na), np.zeros((na, m))]) + Kf @ (y_z - np.hstack(
        [np.zeros((q, n)), Ca, np.zeros((q, m))]))
    offset_r = np.vstack([np.zeros((na - q, q)), np.eye(q)])  # xa - [0; r]
    du_z, du_r = -K @ xf_z, K @ offset_r
    u_z = np.hstack([np.zeros((m, n + na)), np.eye(m)]) + du_z
    Acl = np.vstack([
        np.hstack([plant.A, np.zeros((n, na + m))]) + plant.B @ u_z,
        Aa @ xf_z + Ba @ du_z,
        u_z,
    ])
    Bcl = np.vstack([plant.B @ du_r, Ba @ du_r, du_r])
    return Acl, Bcl, y_z


def plant_loop_checks(plant: MpcPlant, K, Kf, Ca, Aa, Ba, tracked=None) -> dict:
    """Spectral radius and steady-state tracking error of the plant loop (on the ``tracked``
    output indices; None: all); ``refused`` is None
    or why the loop is not asymptotically stable (with the margin of
    :data:`design.closed_loop.SCHUR_MARGIN`; such a loop has no steady-state gain, and its
    ``dc_gain_error`` is inf)."""
    Acl, Bcl, Ccl = plant_loop(plant, K, Kf, Ca, Aa, Ba)
    eig = np.linalg.eigvals(Acl)
    rho = float(np.max(np.abs(eig)))
    checks = {"spectral_radius": rho, "dc_gain_error": float("inf"), "eigenvalues": _pairs(eig), "refused": None}
    if not schur_stable(rho):
        checks["refused"] = schur_refusal("the plant loop (plant with estimator and unconstrained MPC)", rho)
        return checks
    gain = Ccl @ np.linalg.solve(np.eye(Acl.shape[0]) - Acl, Bcl)
    if tracked is not None:
        gain = gain[np.ix_(list(tracked), list(tracked))]
    checks["dc_gain_error"] = float(np.max(np.abs(gain - np.eye(gain.shape[0]))))
    return checks


def operating_point_checks(points, K, Kf, Ca, Aa, Ba) -> list[dict]:
    """The plant loop of the design's controller with the plant linearized elsewhere:
    ``points`` are ``(label, MpcPlant)`` with the design plant's states, MVs and CVs (e.g. the
    equilibria after load steps). Unconstrained and in velocity form, the MPC is LTI near an
    equilibrium of the nonlinear closed loop, so a stable loop here is local stability of the
    nonlinear loop at that point. Per point: ``label``, ``spectral_radius``, ``refused``."""
    out = []
    for label, plant in points:
        Acl, _, _ = plant_loop(plant, K, Kf, Ca, Aa, Ba)
        rho = float(np.max(np.abs(np.linalg.eigvals(Acl))))
        refused = None if schur_stable(rho) else schur_refusal(
            f"the plant loop linearized at operating point {label}", rho)
        out.append({"label": str(label), "spectral_radius": rho, "refused": refused})
    return out


def predicted_only_states(A: np.ndarray, K: np.ndarray, n: int) -> np.ndarray:
    """Augmented output states that feed back nowhere: an output with tracking weight 0 has a
    zero column of ``K`` (its ``Psi`` column is exactly 0) and the unit column of ``A``'s
    integrating output block. Each adds an eigenvalue 1 to ``A - B K`` that is the output's own
    level, not a mode of the loop (the plant loop, where the estimator corrects it, is stable)."""
    na = A.shape[0]
    cols = [j for j in range(n, na) if not np.any(K[:, j]) and np.array_equal(A[:, j], np.eye(na)[:, j])]
    return np.array(cols, dtype=int)


def closed_loop_spectral(A: np.ndarray, B: np.ndarray, K: np.ndarray, n: int) -> tuple[float, list[list[float]]]:
    """:func:`spectral` of the unconstrained loop ``A - B K`` without the predicted-only
    output states (:func:`predicted_only_states`): deleting a row and column ``j`` whose column
    is ``e_j`` removes exactly one eigenvalue 1."""
    keep = np.setdiff1d(np.arange(A.shape[0]), predicted_only_states(A, K, n))
    return spectral((A - B @ K)[np.ix_(keep, keep)])


def _pairs(eig: np.ndarray) -> list[list[float]]:
    eig = eig[np.argsort(-np.abs(eig))]
    return [[float(z.real), float(z.imag)] for z in eig]


def spectral(matrix: np.ndarray) -> tuple[float, list[list[float]]]:
    eig = np.linalg.eigvals(matrix)
    return float(np.max(np.abs(eig))), _pairs(eig)
