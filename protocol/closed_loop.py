"""The closed loop of a discrete plant with a discrete controller: the loader's independent check.

A coefficient file may carry the plant its controller was designed for (``design_plant``,
:mod:`protocol.coefficients`); the loader then rebuilds the closed loop from the file alone and
refuses a controller whose loop is not stable with the file's declared margin, or whose gain
exceeds the file's declared bound. Design tools compute the same figures with these functions,
so the bound they declare and the figure the loader checks come from one definition.

Plant ``xp(k+1) = A xp + B u``, ``y = C xp + D u``; controller ``xk(k+1) = Ak xk + Bk y``,
``u = Ck xk + Dk y`` (negative feedback is in the controller's signs; states ``(xp, xk)``).
A plant feedthrough ``D`` closes an algebraic loop, solved exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAIN_GRID_POINTS = 32  # frequencies of the gain check, log-spaced up to the Nyquist frequency
GAIN_GRID_LOW = 1e-3  # lowest grid frequency as a fraction of the Nyquist frequency (above DC:
# an integrator's gain is unbounded there)


def closed_loop_matrix(A, B, C, ctrl: dict, D=None) -> np.ndarray:
    """The closed-loop state matrix; ``ctrl`` holds ``Ak, Bk, Ck, Dk``. Raises
    ``numpy.linalg.LinAlgError`` when the algebraic loop ``I - Dk D`` is singular."""
    m, p = B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D)
    F = np.linalg.inv(np.eye(m) - ctrl["Dk"] @ D)  # u = F (Dk C x + Ck xk)
    Ux, Uk = F @ ctrl["Dk"] @ C, F @ ctrl["Ck"]
    Yx, Yk = C + D @ Ux, D @ Uk
    return np.block([[A + B @ Ux, B @ Uk], [ctrl["Bk"] @ Yx, ctrl["Ak"] + ctrl["Bk"] @ Yk]])


def error_form_loop(plant: tuple, A, B, C, D) -> np.ndarray:
    """The closed-loop state matrix of a plant ``(Ap, Bp, Cp, Dp)`` (deviation variables: the
    controller's outputs in, its measurements out) with a coefficient-file controller, whose
    input is the error ``e = setpoint - y`` (so ``-dy`` about the operating point)."""
    Ap, Bp, Cp, Dp = plant
    return closed_loop_matrix(Ap, Bp, Cp, {"Ak": A, "Bk": -B, "Ck": C, "Dk": -D}, Dp)


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue modulus; 0 for an empty matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.shape[0] else 0.0


def peak_gain(A, B, C, D) -> float:
    """The largest singular value of ``C (zI - A)^-1 B + D`` over the gain grid, ``z = exp(j w)``
    with ``w`` log-spaced from ``GAIN_GRID_LOW * pi`` to ``pi`` rad per sample (inf where
    ``zI - A`` is singular). Bounded work: ``GAIN_GRID_POINTS`` complex solves."""
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    n = A.shape[0]
    if n == 0:
        return float(np.linalg.norm(D, 2)) if D.size else 0.0
    peak = 0.0
    eye = np.eye(n)
    for w in np.geomspace(GAIN_GRID_LOW * np.pi, np.pi, GAIN_GRID_POINTS):
        try:
            G = C @ np.linalg.solve(np.exp(1j * w) * eye - A, B) + D
        except np.linalg.LinAlgError:
            return float("inf")
        peak = max(peak, float(np.linalg.norm(G, 2)) if G.size else 0.0)
    return peak


@dataclass(frozen=True)
class DesignPlant:
    """The discrete plant a controller was designed for (deviation variables about the file's
    operating point, sampled at the file's ``Ts``): ``u`` the controller's outputs in their
    signals' units, ``y`` its measurements in theirs; with the bounds the file declares."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    max_spectral_radius: float  # the closed loop's spectral radius must lie below it (< 1)
    max_gain: float  # the controller's peak gain on the grid must not exceed it

    def plant(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.A, self.B, self.C, self.D
