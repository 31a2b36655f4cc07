"""Numerical linearization of a simplant model about an operating point.

Central differences with a relative step; the Jacobian is computed at two step sizes and the
result is refused when they disagree, so a bad step (round-off or curvature dominated) is
caught instead of silently shipped into a design.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simplant.model import ContinuousModel, OperatingPoint


@dataclass(frozen=True)
class LinearModel:
    """Continuous deviation model: dx' = A dx + B du + E dd, dy = C dx + D du + F dd."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray
    F: np.ndarray
    point: OperatingPoint
    jacobian_step_error: float  # max relative disagreement between the two step sizes


class LinearizationError(ValueError):
    """The Jacobian could not be computed reliably."""


def _jacobian(fun, z0: np.ndarray, rel_step: float) -> np.ndarray:
    cols = []
    for i in range(z0.size):
        h = rel_step * max(1.0, abs(z0[i]))
        zp, zm = z0.copy(), z0.copy()
        zp[i] += h
        zm[i] -= h
        cols.append((fun(zp) - fun(zm)) / (2.0 * h))
    return np.column_stack(cols) if cols else np.zeros((fun(z0).size, 0))


def linearize(
    model: ContinuousModel,
    point: OperatingPoint | None = None,
    rel_step: float = 1e-5,
    tolerance: float = 1e-4,
) -> LinearModel:
    """Linearize ``model`` about ``point`` (default: the model's nominal operating point).

    The Jacobian at ``rel_step`` is compared with the one at ``rel_step / 4``; entries that
    differ by more than ``tolerance`` relative to the matrix's largest entry raise
    :class:`LinearizationError`.
    """
    point = point or model.operating_point()
    x0, u0, d0, _ = point.arrays()
    nx, nu = x0.size, u0.size
    z0 = np.concatenate((x0, u0, d0))

    def split(z):
        return z[:nx], z[nx : nx + nu], z[nx + nu :]

    def fz(z):
        return model.f(*split(z))

    def hz(z):
        return model.h(*split(z))

    jf, jh = _jacobian(fz, z0, rel_step), _jacobian(hz, z0, rel_step)
    jf2, jh2 = _jacobian(fz, z0, rel_step / 4), _jacobian(hz, z0, rel_step / 4)
    err = max(
        float(np.max(np.abs(jf - jf2))) / max(float(np.max(np.abs(jf))), 1e-300),
        float(np.max(np.abs(jh - jh2))) / max(float(np.max(np.abs(jh))), 1e-300),
    )
    if err > tolerance:
        raise LinearizationError(
            f"{model.name}: Jacobian changes by {err:.2e} (relative) between steps "
            f"{rel_step:g} and {rel_step / 4:g}; the model is not smooth enough here"
        )
    return LinearModel(
        A=jf2[:, :nx], B=jf2[:, nx : nx + nu], E=jf2[:, nx + nu :],
        C=jh2[:, :nx], D=jh2[:, nx : nx + nu], F=jh2[:, nx + nu :],
        point=point, jacobian_step_error=err,
    )
