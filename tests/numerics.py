"""Comparing computed matrices across machines: normwise, with bounds from conditioning.

On another CPU OpenBLAS picks other kernels, so the last bits of every product and
factorization differ. What a test can assert is a bound:

- a matrix formed by sums of products (discretizations, prediction matrices summed over a
  horizon, constraint maps) agrees normwise to a few ulps per term: :func:`sum_rel` with the
  number of terms;
- the solution of a linear system with condition number ``kappa`` moves by up to
  ``c n kappa eps`` under a backward-stable solve of the *same* system (Higham, Accuracy and
  Stability of Numerical Algorithms, 2nd ed., sec. 7.1 and 10.1 for Cholesky), so a solution
  is checked against a solve of the stored system (:func:`solve_rel`), never elementwise
  against another machine's solve of its own, slightly different, system.

Exact comparisons are for integers and structure only.
"""

from __future__ import annotations

import numpy as np

from design.laguerre.network import LaguerreNetwork
from design.laguerre.prediction import unconstrained_gain

EPS = float(np.finfo(float).eps)
ULPS_PER_TERM = 100.0  # rounding of one term's products, with room for reordered sums


def sum_rel(terms: int) -> float:
    """Normwise relative bound for a matrix formed by ``terms`` sums of products."""
    return ULPS_PER_TERM * max(terms, 1) * EPS


def solve_rel(kappa: float, n: int) -> float:
    """Normwise relative bound ``c n kappa eps`` (c = 10) for a backward-stable solve."""
    return 10.0 * n * max(kappa, 1.0) * EPS


def normwise_error(actual, expected) -> float:
    """``||actual - expected||_F / ||expected||_F`` (0 when both are zero)."""
    a, e = np.asarray(actual, float), np.asarray(expected, float)
    assert a.shape == e.shape, f"shape {a.shape} != {e.shape}"
    scale = np.linalg.norm(e)
    diff = np.linalg.norm(a - e)
    return float(diff / scale) if scale > 0 else float(diff)


def assert_normwise_close(actual, expected, rel: float, what: str = "") -> None:
    err = normwise_error(actual, expected)
    assert err <= rel, f"{what}: normwise relative error {err:.3g} > bound {rel:.3g}"


def assert_mpc_controller_reproduced(made: dict, shipped: dict, checks: dict) -> None:
    """A ``laguerre_mpc`` controller section rebuilt by the emitter (``made``) against the
    shipped one, with the shipped file's design ``checks`` (estimator spectral radius).

    Integers and the Laguerre structure exactly; the augmented model (``n`` terms per entry)
    and the horizon sums (``Omega``, ``Psi``, constraint maps: ``Np n`` terms) by
    :func:`sum_rel`; ``Kf`` by that bound times the discrete Riccati equation's relative
    condition, of order ``1 / (1 - rho^2)`` for error dynamics of spectral radius ``rho``; ``K``
    as what it is, the first move of ``Omega X = Psi``: the shipped ``K`` is a backward-stable
    solve of the shipped system (:func:`solve_rel`), and the rebuilt one moves from it by at
    most the first-order perturbation bound ``2 kappa delta`` of the two systems' difference."""
    for key in ("Np", "instants", "laguerre"):
        assert made[key] == shipped[key], key
    n, Np = np.asarray(shipped["A"]).shape[0], int(shipped["Np"])
    model_rel, horizon_rel = sum_rel(n), sum_rel(Np * n)
    for key in ("A", "B", "C"):
        assert_normwise_close(made[key], shipped[key], model_rel, key)
    for key in ("Omega", "Psi", "M_du", "M_u"):
        assert_normwise_close(made[key], shipped[key], horizon_rel, key)
    rho = float(checks["estimator_spectral_radius"])
    assert_normwise_close(made["Kf"], shipped["Kf"], horizon_rel / (1.0 - rho**2), "Kf")
    networks = [LaguerreNetwork(a, N) for a, N in zip(shipped["laguerre"]["a"], shipped["laguerre"]["N"])]
    Omega, Psi = np.array(shipped["Omega"], float), np.array(shipped["Psi"], float)
    kappa = float(np.linalg.cond(Omega))
    solve = solve_rel(kappa, Omega.shape[0])
    assert_normwise_close(shipped["K"], unconstrained_gain(Omega, Psi, networks), solve, "K (the shipped system)")
    assert_normwise_close(made["K"], shipped["K"], solve + 2.0 * kappa * horizon_rel, "K")
