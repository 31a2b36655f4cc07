"""Bounds on the structured singular value mu_Delta(M) of a complex matrix.

``mu_Delta(M) = 1 / min{ sigma_max(Delta) : Delta in the structure, det(I - M Delta) = 0 }``
(0 when no structured Delta makes ``I - M Delta`` singular). Two bounds, each carried with
the object that proves it, so every reported number is recomputed in numpy:

- **Upper**: ``mu <= sigma_max(S M S^-1)`` for every invertible ``S`` that commutes with the
  structure (``S = D^(1/2)`` of a D-scaling). ``method="scaling"`` minimizes over diagonal
  ``S = diag(exp(x))`` (one entry per scalar-block row, one per full block), which is convex
  in ``x`` (Sezginer and Overton 1990); it is solved as a continuation on the Schatten
  p-norm (p = 4, 32, 256, 2048), smooth, whose minimizer is within a factor ``n^(1/p)`` of
  the best diagonal scaling, then polished by BFGS on ``log sigma_max`` itself. ``method="lmi"`` solves ``M^H D M <= beta^2 D``, ``D >= I`` with
  cvxpy (complex Hermitian ``D``, full blocks for repeated scalars) by bisection on beta.
  Both return ``S``; the bound is ``sigma_max(S M S^-1)`` recomputed from it.
- **Lower**: ``mu >= rho(Q M)`` for every ``Q`` in the structure with ``sigma_max(Q) <= 1``
  (Packard and Doyle 1993). ``Q`` is found by a power iteration that aligns each block of
  ``Q`` with the current left and right vectors, from several starts; the bound is the
  spectral radius of ``Q M`` recomputed from it, and ``Delta = Q / lambda`` (``lambda`` the
  eigenvalue of largest modulus) makes ``I - M Delta`` singular.

**Independent checks** of a returned bound (:func:`check_upper`): the D-scaling inequality
``beta^2 D - M^H D M >= 0`` with ``D = S^H S`` by a Hermitian eigenvalue decomposition (not the
SVD that produced ``beta``), and the Perron bound ``rho(N)``, ``N_ij = ||M_ij||_2`` over the
blocks (Safonov 1982): ``mu <= rho(QM) <= rho(N(QM)) <= rho(N(M))`` for every structured
``Q``, a closed-form upper bound that no iteration produces; when ``N`` is irreducible the
Perron scaling ``d_i = sqrt(y_i / x_i)`` attains it, so the D-scaling bound should not exceed it.

Both bounds are exact for one full block (``sigma_max``) and for one repeated scalar
(``rho``); the upper bound equals mu when ``2 S + F <= 3`` (S scalar, F full blocks).

Hand-written because no maintained Python library computes mu (python-control has none).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import cvxpy as cp
import numpy as np
from scipy.optimize import minimize

from design.mu.structure import Structure, StructureError
from design.progress import Progress, report
from design.sdp import solve

METHODS = ("scaling", "lmi")
_P_SCHEDULE = (4.0, 32.0, 256.0, 2048.0, math.inf)  # inf: sigma_max itself, a nonsmooth polish
_LOG_BOUND = 60.0  # |log scaling| cap: a structurally nilpotent M has mu = 0 at infinite scaling
_POWER_ITERATIONS = 40
_RETRY_GAP = 1e-3  # a relative gap above this gets a second power iteration from the final scaling


@dataclass(frozen=True, eq=False)
class MuBounds:
    """``lower <= mu <= upper``; ``S`` proves the upper bound, ``Q`` the lower one."""

    upper: float
    lower: float
    S: np.ndarray
    Q: np.ndarray
    method: str

    @property
    def gap(self) -> float:
        """Relative gap ``(upper - lower) / upper`` (0 when both are 0)."""
        return 0.0 if self.upper == 0 else (self.upper - self.lower) / self.upper


def check_matrix(M, structure: Structure) -> np.ndarray:
    """``M`` as a complex array of the structure's size with finite entries."""
    M = np.asarray(M, dtype=complex)
    structure.check_matrix(M.shape)
    if not np.all(np.isfinite(M)):
        raise StructureError("M has non-finite entries (a frequency at a pole or at a zero of Gtilde?)")
    return M


def mu_bounds(M, structure: Structure, method: str = "scaling", rtol: float = 1e-4, tol: float = 1e-4,
              start: MuBounds | None = None) -> MuBounds:
    """Upper and lower bounds of mu; see the module docstring.

    ``tol``: the scaling iteration stops once the relative gap is below it. ``rtol``: the LMI
    bisection's relative tolerance. ``start``: the bounds of a nearby matrix (the previous
    frequency of a sweep), whose scaling and Q seed this one.
    """
    M = check_matrix(M, structure)
    if method not in METHODS:
        raise StructureError(f"method must be one of {METHODS}, got {method!r}")
    if not np.any(M):
        n = structure.size
        return MuBounds(0.0, 0.0, np.eye(n), np.zeros((n, n), complex), method)
    x0 = _osborne(np.abs(M) ** 2, _scaling_groups(structure))
    lower, Q = power_lower(M, structure, np.diag(np.exp(x0 @ _membership(structure))).astype(complex))
    if start is not None:
        x_prev = _log_scalings(start.S, structure)
        if _sigma_max(_scaled(M, x_prev @ _membership(structure))) < _sigma_max(_scaled(M, x0 @ _membership(structure))):
            x0 = x_prev
        try:
            seeded = lower_from_q(M, structure, start.Q)
        except ArithmeticError:
            seeded = -1.0
        if seeded > lower:
            lower, Q = seeded, start.Q
    S = scaling_upper(M, structure, known_lower=lower, tol=tol, start=x0)
    if _sigma_max(S @ M @ np.linalg.inv(S)) > lower * (1 + _RETRY_GAP):
        lower2, Q2 = power_lower(M, structure, S, extra_starts=3)
        if lower2 > lower:
            lower, Q = lower2, Q2
    if method == "lmi":
        S = lmi_upper(M, structure, lower, _sigma_max(S @ M @ np.linalg.inv(S)), rtol)
    upper = upper_from_scaling(M, structure, S)
    lower = lower_from_q(M, structure, Q)
    if lower > upper * (1 + 1e-9) + 1e-300:
        raise ArithmeticError(f"mu bounds inconsistent: lower {lower!r} > upper {upper!r}")
    return MuBounds(upper, min(lower, upper), S, Q, method)


# --- the certificates, recomputed ----------------------------------------------------------


def upper_from_scaling(M: np.ndarray, structure: Structure, S: np.ndarray) -> float:
    """``sigma_max(S M S^-1)`` after checking that ``S`` commutes with the structure."""
    _check_commutes(S, structure)
    return _sigma_max(S @ M @ np.linalg.inv(S))


def lower_from_q(M: np.ndarray, structure: Structure, Q: np.ndarray) -> float:
    """``rho(Q M)`` after checking that ``Q`` is in the structure with ``sigma_max(Q) <= 1``."""
    Q = np.asarray(Q, complex)
    for sl, b in zip(structure.slices(), structure.blocks):
        block = Q[sl, sl]
        if b.kind == "scalar" and b.size > 1:
            if not np.allclose(block, block[0, 0] * np.eye(b.size), atol=1e-12):
                raise ArithmeticError("Q is not a repeated scalar on a scalar block")
    off = Q.copy()
    for sl in structure.slices():
        off[sl, sl] = 0
    if np.any(np.abs(off) > 1e-12) or _sigma_max(Q) > 1 + 1e-9:
        raise ArithmeticError("Q is not block diagonal with sigma_max <= 1")
    return float(np.max(np.abs(np.linalg.eigvals(Q @ M))))


def perron_upper(M: np.ndarray, structure: Structure) -> float:
    """``rho(N)`` with ``N_ij = sigma_max(M_ij)`` over the structure's blocks (module docstring)."""
    sl = structure.slices()
    N = np.array([[_sigma_max(M[a, b]) for b in sl] for a in sl])
    return float(np.max(np.abs(np.linalg.eigvals(N))))


def scaling_residual(M: np.ndarray, structure: Structure, S: np.ndarray, beta: float) -> float:
    """Smallest eigenvalue of ``I - A^H A / beta^2``, ``A = S M S^-1``: ``>= 0`` (up to rounding)
    is ``beta^2 D - M^H D M >= 0`` with ``D = S^H S`` congruent to it, and proves ``mu <= beta``.
    A Hermitian eigenvalue decomposition, not the SVD that produced the bound."""
    _check_commutes(S, structure)
    A = S @ M @ np.linalg.inv(S) / beta
    X = np.eye(M.shape[0]) - A.conj().T @ A
    return float(np.linalg.eigvalsh((X + X.conj().T) / 2).min())


SCALING_RESIDUAL_TOL = 1e-9  # rounding of I - A^H A / beta^2 (entries of order 1): a few 1e-16


@dataclass(frozen=True)
class UpperCheck:
    """The independent checks of one upper bound (module docstring)."""

    residual: float  # scaling_residual at the reported bound, relative
    perron: float  # rho(N), an upper bound of mu by itself

    @property
    def holds(self) -> bool:
        return self.residual >= -SCALING_RESIDUAL_TOL


def check_upper(M: np.ndarray, structure: Structure, bounds: "MuBounds") -> UpperCheck:
    """The checks of ``bounds.upper`` for ``M``; raises when the lower bound exceeds the Perron bound."""
    M = check_matrix(M, structure)
    perron = perron_upper(M, structure)
    if bounds.lower > perron * (1 + 1e-9) + 1e-300:
        raise ArithmeticError(f"mu lower bound {bounds.lower!r} exceeds the Perron upper bound {perron!r}")
    residual = scaling_residual(M, structure, bounds.S, bounds.upper) if bounds.upper > 0 else 0.0
    return UpperCheck(residual, perron)


def _check_commutes(S: np.ndarray, structure: Structure) -> None:
    off = S.copy()
    for sl, b in zip(structure.slices(), structure.blocks):
        block = S[sl, sl]
        if b.kind == "full" and not np.allclose(block, block[0, 0] * np.eye(b.size), rtol=1e-12, atol=0):
            raise ArithmeticError("S is not a multiple of the identity on a full block")
        off[sl, sl] = 0
    if np.any(off):
        raise ArithmeticError("S is not block diagonal on the structure")


def _sigma_max(A: np.ndarray) -> float:
    return float(np.linalg.norm(A, 2))


# --- upper bound by diagonal scaling ---------------------------------------------------------


def _scaling_groups(structure: Structure) -> list[np.ndarray]:
    """Row index sets that share one scaling variable."""
    groups = []
    for sl, b in zip(structure.slices(), structure.blocks):
        rows = np.arange(sl.start, sl.stop)
        if b.kind == "full":
            groups.append(rows)
        else:  # any diagonal D_i commutes with delta I: one variable per row
            groups.extend(rows[k:k + 1] for k in range(b.size))
    return groups


def _membership(structure: Structure) -> np.ndarray:
    """``member[g, k] = 1`` when row k belongs to scaling variable g."""
    groups = _scaling_groups(structure)
    member = np.zeros((len(groups), structure.size))
    for g, rows in enumerate(groups):
        member[g, rows] = 1.0
    return member


def scaling_upper(M: np.ndarray, structure: Structure, known_lower: float = 0.0, tol: float = 1e-7,
                  start: np.ndarray | None = None) -> np.ndarray:
    """The diagonal ``S`` that (nearly) minimizes ``sigma_max(S M S^-1)`` (module docstring).

    Stops early once ``sigma_max`` is within ``tol`` (relative) of ``known_lower``. ``start``:
    log scalings per variable to start from (default: the Osborne balance).
    """
    groups = _scaling_groups(structure)
    member = _membership(structure)
    n = M.shape[0]
    if len(groups) == 1:
        return np.eye(n, dtype=complex)
    x = _osborne(np.abs(M) ** 2, groups) if start is None else np.array(start, float)
    x = x - x[-1]
    free = len(groups) - 1

    def objective(z, p):
        inside = (z > lo) & (z < hi)
        logd = np.append(np.clip(z, lo, hi), 0.0) @ member
        A = (np.exp(logd)[:, None] * M) * np.exp(-logd)[None, :]
        U, s, Vh = np.linalg.svd(A)
        if s[0] == 0:
            return 0.0, np.zeros(free)
        if math.isinf(p):
            w = np.zeros_like(s)
            w[0] = 1.0
            value = math.log(s[0])
        else:
            w = (s / s[0]) ** p
            w /= w.sum()
            value = math.log(s[0]) + math.log(np.sum((s / s[0]) ** p)) / p
        grad_rows = (np.abs(U) ** 2 - np.abs(Vh.conj().T) ** 2) @ w
        return value, np.where(inside, (member @ grad_rows)[:free], 0.0)

    z = x[:free]
    lo, hi = z - _LOG_BOUND, z + _LOG_BOUND  # clipped, not bounded: BFGS is much cheaper here
    best = (_sigma_max(_scaled(M, np.append(z, 0.0) @ member)), z)
    for p in _P_SCHEDULE:
        if best[0] <= known_lower * (1 + tol):
            break
        result = minimize(objective, z, args=(p,), jac=True, method="BFGS",
                          options={"maxiter": 200, "gtol": 1e-9})
        z = np.clip(result.x, lo, hi)
        value = _sigma_max(_scaled(M, np.append(z, 0.0) @ member))
        if value < best[0]:
            best = (value, z)
    return np.diag(np.exp(np.append(best[1], 0.0) @ member)).astype(complex)


def _log_scalings(S: np.ndarray, structure: Structure) -> np.ndarray:
    """Per-variable log scalings of a diagonal ``S`` (the inverse of ``exp(x @ member)``)."""
    logd = np.log(np.abs(np.diag(S)))
    return np.array([logd[rows[0]] for rows in _scaling_groups(structure)])


def _scaled(M: np.ndarray, logd: np.ndarray) -> np.ndarray:
    return (np.exp(logd)[:, None] * M) * np.exp(-logd)[None, :]


def _osborne(W: np.ndarray, groups: Sequence[np.ndarray], sweeps: int = 40) -> np.ndarray:
    """Log scalings that balance off-block row and column norms of ``M`` (``W = |M|^2``).

    All groups are updated at once with half the Osborne step (a damped Jacobi sweep).
    """
    n = W.shape[0]
    member = np.zeros((len(groups), n))
    for g, rows in enumerate(groups):
        member[g, rows] = 1.0
    W = np.where(member.T @ member > 0, 0.0, W)  # only couplings between different groups
    x = np.zeros(len(groups))
    for _ in range(sweeps):
        logd = x @ member
        Ws = W * np.exp(2 * (logd[:, None] - logd[None, :]))
        r, c = member @ Ws.sum(axis=1), member @ Ws.sum(axis=0)
        live = (r > 0) & (c > 0)
        if not np.any(live):
            break
        step = np.zeros_like(x)
        step[live] = np.clip(0.125 * np.log(c[live] / r[live]), -_LOG_BOUND / 8, _LOG_BOUND / 8)
        x = np.clip(x + step, -_LOG_BOUND, _LOG_BOUND)
        if np.max(np.abs(step)) < 1e-3:
            break
    return x


# --- upper bound by the LMI -----------------------------------------------------------------


class LmiUpperBound:
    """The D-scaling LMI of one structure, compiled once (cvxpy DPP) and solved per matrix.

    Feasibility of ``[[beta^2 D, M^H D], [D M, D]] >= 0`` (Schur complement of
    ``beta^2 D - M^H D M >= 0``), ``D >= I`` on the commuting set: Hermitian per scalar
    block, ``d I`` per full block.
    """

    def __init__(self, structure: Structure, solver: str = "CLARABEL", fallback: str | None = "SCS"):
        self.structure = structure
        self.solver, self.fallback = solver, fallback
        n = structure.size
        parts = []
        for sl, b in zip(structure.slices(), structure.blocks):
            if b.kind == "scalar":
                parts.append(cp.Variable((b.size, b.size), hermitian=True))
            else:
                parts.append(cp.Variable() * np.eye(b.size))
        self._parts = parts
        D = cp.bmat([[parts[i] if i == j else np.zeros((structure.blocks[i].size, structure.blocks[j].size))
                      for j in range(len(parts))] for i in range(len(parts))])
        self._M = cp.Parameter((n, n), complex=True)
        self._MH = cp.Parameter((n, n), complex=True)
        self._beta2 = cp.Parameter(nonneg=True)
        X = cp.bmat([[self._beta2 * D, self._MH @ D], [D @ self._M, D]])
        self._D = D
        self._problem = cp.Problem(cp.Minimize(0), [(X + X.H) / 2 >> 0, (D + D.H) / 2 >> np.eye(n)])

    def feasible_scaling(self, M: np.ndarray, beta: float) -> np.ndarray | None:
        """A D-scaling proving ``mu <= beta`` (up to solver accuracy), or None."""
        self._M.value, self._MH.value, self._beta2.value = M, M.conj().T, beta**2
        with warnings.catch_warnings():
            # cvxpy's own complex-to-real reduction builds a Constant from a nested list (cvxpy 1.9).
            warnings.filterwarnings("ignore", message="Initializing a Constant with a nested list")
            info = solve(self._problem, self.solver, self.fallback)
        if info.status not in ("optimal", "optimal_inaccurate") or self._D.value is None:
            return None
        D = np.asarray(self._D.value, complex)
        return (D + D.conj().T) / 2


def lmi_upper(M: np.ndarray, structure: Structure, lower: float, upper: float, rtol: float = 1e-4,
              lmi: LmiUpperBound | None = None) -> np.ndarray:
    """Bisection on beta between known bounds; returns ``S = D^(1/2)`` of the best scaling."""
    lmi = lmi or LmiUpperBound(structure)
    best_S, best = None, math.inf
    lo, hi = lower, upper * (1 + 1e-3)
    for _ in range(60):
        if hi - lo <= rtol * hi:
            break
        beta = 0.5 * (lo + hi) if best < math.inf else hi
        D = lmi.feasible_scaling(M, beta)
        S = _sqrt_pd(D) if D is not None else None
        value = upper_from_scaling(M, structure, S) if S is not None else math.inf
        if value < best:
            best_S, best = S, value
        if S is not None and value <= beta * (1 + 10 * rtol):
            hi = min(beta, value)
        else:
            lo = beta
    if best_S is None:
        raise ArithmeticError(f"the mu LMI is infeasible at beta = {upper:.6g}, above a proven upper bound")
    return best_S


def _sqrt_pd(D: np.ndarray) -> np.ndarray | None:
    w, V = np.linalg.eigh(D)
    if w.min() <= 0:
        return None
    return (V * np.sqrt(w)) @ V.conj().T


# --- lower bound by power iteration ---------------------------------------------------------


def power_lower(M: np.ndarray, structure: Structure, S: np.ndarray | None = None,
                extra_starts: int = 0) -> tuple[float, np.ndarray]:
    """``(rho(Q M), Q)`` for the best ``Q`` found (module docstring).

    Runs on the scaled ``S M S^-1`` (same mu, better conditioned); ``Q`` commutes with ``S``,
    so it serves the unscaled matrix unchanged. Starts: the top right singular vector of the
    scaled matrix, its top eigenvector, the all-ones vector, and ``extra_starts`` pseudo-random
    vectors (a fixed seed: results are reproducible).
    """
    A = M if S is None else S @ M @ np.linalg.inv(S)
    n = A.shape[0]
    _, _, Vh = np.linalg.svd(A)
    ev, EV = np.linalg.eig(A)
    starts = [Vh[0].conj(), EV[:, np.argmax(np.abs(ev))], np.ones(n) / math.sqrt(n)]
    rng = np.random.default_rng(0)
    starts += [rng.normal(size=n) + 1j * rng.normal(size=n) for _ in range(extra_starts)]
    best = (-1.0, np.zeros((n, n), complex))
    for b in starts:
        Q = _power_iteration(A, structure, b.astype(complex))
        value = float(np.max(np.abs(np.linalg.eigvals(Q @ A))))
        if value > best[0]:
            best = (value, Q)
    return best


def _power_iteration(A: np.ndarray, structure: Structure, b: np.ndarray) -> np.ndarray:
    """Alternate right (``a = A b``) and left (``w = A^H z``) steps, aligning Q block by block."""
    n = A.shape[0]
    w = A.conj().T @ (A @ b)
    Q = np.eye(n, dtype=complex)
    previous = -1.0
    for k in range(_POWER_ITERATIONS):
        a = A @ b
        norm = np.linalg.norm(a)
        if norm == 0:
            break
        a /= norm
        Q = _aligned_q(a, w, structure)
        z = Q.conj().T @ w
        w = A.conj().T @ z
        wn = np.linalg.norm(w)
        if wn == 0:
            break
        w /= wn
        b = Q @ a
        if k % 5 == 4:
            rho = float(np.max(np.abs(np.linalg.eigvals(Q @ A))))
            if abs(rho - previous) <= 1e-10 * max(rho, 1e-300):
                break
            previous = rho
    return Q


def _aligned_q(a: np.ndarray, w: np.ndarray, structure: Structure) -> np.ndarray:
    """The structured Q (sigma_max 1) that maximizes ``Re w^H Q a`` block by block."""
    n = a.size
    if all(b.size == 1 for b in structure.blocks):  # n independent scalars: one vector operation
        inner = np.conj(a) * w
        mag = np.abs(inner)
        return np.diag(np.where(mag > 0, inner / np.where(mag > 0, mag, 1.0), 1.0))
    Q = np.zeros((n, n), dtype=complex)
    for sl, blk in zip(structure.slices(), structure.blocks):
        ai, wi = a[sl], w[sl]
        if blk.kind == "scalar":
            inner = np.vdot(ai, wi)  # a_i^H w_i: q = its phase aligns q a_i with w_i
            q = inner / abs(inner) if abs(inner) > 0 else 1.0
            Q[sl, sl] = q * np.eye(blk.size)
        else:
            na, nw = np.linalg.norm(ai), np.linalg.norm(wi)
            if na > 0 and nw > 0:
                Q[sl, sl] = np.outer(wi, ai.conj()) / (na * nw)
            else:
                Q[sl, sl] = np.eye(blk.size)
    return Q


def mu_bounds_grid(Ms: np.ndarray, structure: Structure, method: str = "scaling", *,
                   progress: Progress | None = None) -> list[MuBounds]:
    """:func:`mu_bounds` at each ``Ms[k]`` (a stack of matrices, one per frequency), each
    seeded by the previous one. ``progress(done, total)``: frequencies done of ``len(Ms)``."""
    out: list[MuBounds] = []
    for M in Ms:
        out.append(mu_bounds(M, structure, method, start=out[-1] if out else None))
        report(progress, len(out), len(Ms))
    return out
