"""Overlapping static output feedback by Algorithm OC (thesis Theorem 3.1).

Plant ``dx/dt = A x + B u + G h(x)``, ``y = C x``, interconnection bounded by
``h' h <= alpha^2 x' H' H x`` (``G = I`` unless given; ``H = None``: no interconnection,
``h = 0``). Control ``u = K y``; ``K`` (inputs x measurements) may be non-zero only where
``mask`` is 1: decentralized, overlapping Type I/II, bordered block diagonal, any pattern.
``Acl = A + B K C`` (the thesis's ``A0 + Bbar Kd Cbar``).

Theorem 3.1: ``Acl`` is Hurwitz, robustly for every ``h`` within the bound with
``alpha = gamma^-1/2``, if there are ``X_P > 0``, ``M`` and ``gamma`` with ``F(M'M) < 0``:

    F(Q) = [[-Q,        Acl' + M', X_P G, H',       X_P - M'],
            [Acl + M,   -I,        0,     0,        0       ],
            [G' X_P,    0,         -I,    0,        0       ],
            [H,         0,         0,     -gamma I, 0       ],
            [X_P - M,   0,         0,     0,        -I      ]]

Why it certifies stability: completing the square in ``M``, the Schur complement of ``F(M'M)``
is ``(M + Acl - X_P)'(M + Acl - X_P) + Acl' X_P + X_P Acl + X_P G G' X_P + H'H/gamma``, so
``F < 0`` implies ``Acl' X_P + X_P Acl + X_P G G' X_P + H'H/gamma < 0``: ``V = x' X_P x``
decreases along ``Acl x + G h`` for every admissible ``h`` (``2 x'X_P G h <= x'X_P G G'X_P x +
h'h``). ``M = X_P - Acl`` makes the two equivalent, so the slack loses nothing.

Without an interconnection (``H = None``) the ``X_P G`` and ``H`` rows and columns are both
dropped (they are the S-procedure terms of ``G h`` with ``h = 0``). The condition is then
``Acl' X_P + X_P Acl < 0``, homogeneous in ``X_P``, and the normalization ``X_P >= I`` is
lossless. Passing ``H = zeros((1, n))`` keeps the ``X_P`` column literally (the thesis's matrix
with ``G = I``); then ``X_P >= I`` implies every eigenvalue has ``Re < -1/2``.

One CCL step is convex: ``F(Q) < 0`` and the relaxation ``[[Q, M'], [M, r I]] >= 0`` (i.e.
``Q >= M'M/r``) are LMIs in the decision variables ``K`` (masked entries only), ``X_P``, ``M``,
``Q`` and ``gamma`` (when free), because ``Acl`` is affine in ``K``; ``Mk`` is data. Each step
minimizes ``trace(Q) - (2/r) trace(Mk' M)`` (``trace(Q - Mk'M - M'Mk)`` at ``r = 1``), then
``Mk := M``, until the *unrelaxed* matrix ``F(M'M/r)`` (built in numpy from the step's values)
has largest eigenvalue ``<= -tol``, for the step's ``M`` or for ``M* = X_P - Acl/r``, the
slack that minimizes the Schur complement for the step's ``(K, X_P, gamma)`` (so the check is
exactly "some M works"). Cold start: ``Mk = 0``.

Reciprocal-projection slack ``X = r I`` (``r >= 1``): the ``(2,2)`` block is ``-r I`` and the
target is ``Q = M' X^-1 M = M'M/r``; ``r = 1`` is the theorem as printed. For ``r > 1`` the
condition is stricter but still implies ``Acl`` Hurwitz (it implies ``(1 - 1/r) Acl'Acl +
Acl'X_P + X_P Acl + r (X_P G G' X_P + H'H/gamma) < 0``); ``r < 1`` would not, and is refused.

``variant="convex"`` replaces ``-Q`` by ``r I - (M + M')`` (``>= -M'M/r``, so conservative): one
SDP, no iteration; with ``H`` and ``gamma=None`` it minimizes gamma jointly with ``K``. By the
reciprocal projection lemma it implies ``Acl + Acl' < 0`` (identity Lyapunov matrix).

**Pole regions** (Chilali-Gahinet LMI regions, with Algorithm OC). A region ``D(a_min, zeta, w_nmax)`` is a list of
characteristic pairs ``(L, R)`` (:func:`design.lmi.regions.characteristic_matrices`), and
``eig(Acl)`` lies in it if, with the same ``X_P``, for every pair

    kron(L, X_P) + He(U V) < 0,    U = kron(R', X_P),   V = kron(I_k, Acl)

(the Chilali-Gahinet condition for ``Acl'``, which has the same eigenvalues). ``U V`` is
bilinear in ``(X_P, K)``; the same completion of squares as Theorem 3.1's gives, for any slack
``W``, ``He(U V) = (V + W)'(V + W) + (U' - W)'(U' - W) - W'W - (V + W - U')'(V + W - U')``, so

    [[kron(L, X_P) - Q_j, (V + W)', U - W'], [V + W, -I, 0], [U' - W, 0, -I]] < 0,  Q_j = W'W

implies the region condition, with equality of the two for ``W = U' - V``. The disc and the
sector each get their own ``W`` and ``Q_j`` (relaxed to ``[[Q_j, W'], [W, I]] >= 0``) and
their CCL term ``trace(Q_j) - 2 trace(W_k' W)`` in the objective. The decay needs no slack of
its own: it is Theorem 3.1 on ``Acl + a_min I`` (its decay pair ``2 a_min X_P + He(X_P Acl)``
is exactly that), so ``F`` is built on the shifted matrix; with ``H`` the certificate is then a
robust decay rate. The stopping test evaluates the region condition itself in numpy
(``region_residual(Acl', X_P, region)``, i.e. the slacks at their optimum), together with
Theorem 3.1's unrelaxed matrix. The normalization ``X_P >= I`` stays lossless without ``H``,
the region conditions being homogeneous in ``X_P``.

**Warm start** (``K0``): a gain, e.g. an existing decentralized design, from which the first
linearization points are taken: ``X_P0`` is the best-conditioned Lyapunov certificate of
``Acl0 = A + B K0 C`` (``I <= X_P0 <= t I``, ``t`` minimal, with the region's conditions when
``Acl0`` meets them; the identity if ``Acl0`` is not Hurwitz: the solution of ``Acl0' X + X Acl0
= -I`` can be so badly conditioned that the first step fails), ``Mk = X_P0 - Acl0/r``
and ``W_k = kron(R, X_P0) - kron(I, Acl0)``, the slacks at which the relaxed and the exact
conditions agree for ``K0``. Cold start (no ``K0``): all zero.

Strict inequalities carry a margin ``10 tol``. A ``K`` is returned only if the unrelaxed
condition holds *and* ``A + B K C`` has all eigenvalues in the open left half plane (checked
independently); a certified ``K`` failing the eigenvalue check raises SynthesisCheckError.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from design.lmi.common import SynthesisCheckError, SynthesisError
from design.lmi.regions import PoleRegion, characteristic_matrices, region_residual
from design.progress import Progress, counting, report

__all__ = [
    "DynamicOverlappingResult",
    "OverlappingResult",
    "SynthesisCheckError",
    "SynthesisError",
    "augment_for_dynamic",
    "fixed_modes",
    "oc_matrix",
    "overlapping_dynamic",
    "overlapping_static",
]

VARIANTS = ("ccl", "convex")
GAMMA_MAX = 1e6  # bound on a free gamma inside the CCL steps (keeps each step bounded)
_SOLVED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
_INFEASIBLE = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
_SOLVER_OPTIONS = {"SCS": {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 20_000}}


@dataclass(frozen=True)
class OverlappingResult:
    """Outcome of :func:`overlapping_static` (arrays are read-only copies).

    ``status``: "converged" (``K`` certified by the unrelaxed Theorem 3.1 LMI and by the
    eigenvalue check), "not_converged" (iteration limit or a solver failure: ``K`` is None,
    ``message`` says why) or "infeasible" (``K`` None). ``objective_history``: the CCL
    objective ``trace(Q) - (2/r) trace(Mk'M)`` of every step (convex: its one objective).
    ``max_eig_unrelaxed``: largest eigenvalue of the unrelaxed matrix at the returned
    certificate ``(X_P, M, gamma)``, or at the last iterate when not converged (Theorem 3.1
    only; the region's is ``region_max_eig``).
    ``alpha = gamma^-1/2`` and ``gamma`` only when ``H`` is given. ``solve_time_s``: wall time of
    the whole call. ``closed_loop_eigenvalues``: of ``A + B K C``, sorted by real part.
    ``spectral_abscissa``, ``X_P_min_eig``: of the last iterate, certified or not (diagnosis).
    ``region_max_eig``: the largest eigenvalue of the region LMIs at ``(K, X_P)`` (negative:
    certified), of the returned certificate or of the last iterate.
    """

    K: np.ndarray | None
    status: str
    iterations: int
    objective_history: tuple[float, ...]
    max_eig_unrelaxed: float | None
    alpha: float | None
    gamma: float | None
    solver: str
    solve_time_s: float
    closed_loop_eigenvalues: np.ndarray | None
    message: str = ""
    X_P: np.ndarray | None = None
    M: np.ndarray | None = None
    spectral_abscissa: float | None = None
    X_P_min_eig: float | None = None
    region_max_eig: float | None = None  # the region LMIs at (K, X_P), numpy; None: no region


@dataclass(frozen=True)
class DynamicOverlappingResult:
    """Dynamic overlapping controller ``xk' = Ak xk + Bk y``, ``u = Ck xk + Dk y`` (continuous).

    ``static`` is the synthesis on the augmented plant: its ``K`` is ``[[Dk, Ck], [Bk, Ak]]``
    and its eigenvalues are those of the closed loop ``[[A + B Dk C, B Ck], [Bk C, Ak]]``. The
    four matrices are None unless ``static.status == "converged"``. ``state_owner[j]`` is the
    input whose controller owns controller state ``j``.
    """

    Ak: np.ndarray | None
    Bk: np.ndarray | None
    Ck: np.ndarray | None
    Dk: np.ndarray | None
    state_owner: tuple[int, ...]
    static: OverlappingResult


# ----------------------------------------------------------------------------- validation


def _matrix(name: str, value, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    try:
        x = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SynthesisError(f"{name}: not a real numeric matrix ({exc})") from None
    if x.ndim != 2:
        raise SynthesisError(f"{name}: must be a 2-D matrix, got shape {x.shape}")
    if rows is not None and x.shape[0] != rows:
        raise SynthesisError(f"{name}: must have {rows} rows, got shape {x.shape}")
    if cols is not None and x.shape[1] != cols:
        raise SynthesisError(f"{name}: must have {cols} columns, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise SynthesisError(f"{name}: non-finite entries")
    return x


def _plant(A, B, C, mask, H=None, G=None):
    """Validated float copies; raises SynthesisError naming the offending argument."""
    A = _matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise SynthesisError(f"A: must be square and non-empty, got shape {A.shape}")
    B = _matrix("B", B, rows=n)
    C = _matrix("C", C, cols=n)
    m, p = B.shape[1], C.shape[0]
    if m == 0 or p == 0:
        raise SynthesisError(f"B, C: need at least one input and one measurement, got m={m}, p={p}")
    mask = _matrix("mask", mask)
    if mask.shape != (m, p):
        raise SynthesisError(
            f"mask: must be inputs x measurements = ({m}, {p}) (rows follow B's columns, "
            f"columns follow C's rows), got shape {mask.shape}"
        )
    if not np.all((mask == 0) | (mask == 1)):
        raise SynthesisError("mask: entries must be 0 or 1 (or booleans)")
    if H is not None:
        H = _matrix("H", H, cols=n)
        if H.shape[0] == 0:
            raise SynthesisError("H: has no rows (pass H=None for a plant without interconnection)")
        G = np.eye(n) if G is None else _matrix("G", G, rows=n)
        if G.shape[1] == 0:
            raise SynthesisError("G: has no columns")
    elif G is not None:
        raise SynthesisError("G: given but H is None (no interconnection, so G h = 0)")
    return A, B, C, mask, H, G


def _check_options(H, gamma, variant, r, max_iterations, tol, solver, fallback_solver, on_iteration,
                   progress, normalize) -> None:
    if variant not in VARIANTS:
        raise SynthesisError(f"variant: must be one of {VARIANTS}, got {variant!r}")
    if gamma is not None:
        if H is None:
            raise SynthesisError("gamma: given but H is None (gamma weighs the H bound only)")
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not (np.isfinite(gamma) and gamma > 0):
            raise SynthesisError(f"gamma: must be a finite number > 0, got {gamma!r}")
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not (np.isfinite(r) and r >= 1.0):
        raise SynthesisError(f"r: the reciprocal-projection scale must be finite and >= 1, got {r!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise SynthesisError(f"max_iterations: must be an int >= 1, got {max_iterations!r}")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (0 < tol < 1e-2):
        raise SynthesisError(f"tol: must be a number in (0, 1e-2), got {tol!r}")
    if not isinstance(normalize, bool):
        raise SynthesisError(f"normalize: must be a bool, got {normalize!r}")
    installed = cp.installed_solvers()
    if solver not in installed:
        raise SynthesisError(f"solver: {solver!r} is not an installed cvxpy solver {installed}")
    if fallback_solver is not None and fallback_solver not in installed:
        raise SynthesisError(f"fallback_solver: {fallback_solver!r} is not an installed cvxpy solver {installed}")
    if on_iteration is not None and not callable(on_iteration):
        raise SynthesisError("on_iteration: must be callable(iteration, objective, max_eig) or None")
    if progress is not None and not callable(progress):
        raise SynthesisError("progress: must be callable(done, total) or None")


# ----------------------------------------------------------------------------- the LMI


def oc_matrix(Acl, X_P, M, Q11, H=None, gamma=None, r: float = 1.0, G=None):
    """The Theorem 3.1 block matrix with ``Q11`` in its (1,1) block (numpy or cvxpy).

    ``Q11`` is ``-Q`` (CCL step), ``-M'M/r`` (the unrelaxed check) or ``r I - (M + M')``
    (convex variant). The ``X_P G`` and ``H`` rows and columns exist only when ``H`` is given
    (``G`` defaults to I).
    """
    n = X_P.shape[0]
    Z, I = np.zeros((n, n)), np.eye(n)
    rows = [
        [Q11, Acl.T + M.T, X_P - M.T],
        [Acl + M, -r * I, Z],
        [X_P - M, Z, -I],
    ]
    if H is not None:
        G = np.eye(n) if G is None else G
        q, g = H.shape[0], G.shape[1]
        XG = X_P @ G
        zg, zq = np.zeros((g, n)), np.zeros((q, n))
        rows[0][2:2] = [XG, H.T]
        rows[1][2:2] = [zg.T, zq.T]
        rows[2][2:2] = [zg.T, zq.T]
        rows[2:2] = [
            [XG.T, zg, -np.eye(g), np.zeros((g, q)), zg],
            [H, zq, np.zeros((q, g)), -gamma * np.eye(q), zq],
        ]
    if any(isinstance(b, cp.Expression) for row in rows for b in row):
        return cp.bmat(rows)
    return np.block(rows)


def _max_eig(F: np.ndarray) -> float:
    return float(np.linalg.eigvalsh((F + F.T) / 2).max())


def fixed_modes(A, B, C, mask, *, rtol: float = 1e-7) -> np.ndarray:
    """Eigenvalues of ``A`` that no ``K`` with this mask moves (structured fixed modes).

    Wang-Davison test: ``lambda`` is fixed if it stays an eigenvalue of ``A + B K C`` for three
    random masked ``K`` (seeded: deterministic). A fixed mode with ``Re >= 0`` makes
    stabilization by any ``K`` with this mask impossible; it is the infeasibility certificate.
    """
    A, B, C, mask, _, _ = _plant(A, B, C, mask)
    rng = np.random.default_rng(31)
    scale = 1.0 + np.linalg.norm(A, 2)
    gains = []
    for _ in range(3):
        K = mask * rng.standard_normal(mask.shape)
        size = np.linalg.norm(B @ K @ C, 2)
        gains.append(K * (scale / size) if size > 0 else K)
    n = A.shape[0]
    fixed = [
        lam for lam in np.linalg.eigvals(A)
        if all(np.linalg.svd(A + B @ K @ C - lam * np.eye(n), compute_uv=False)[-1]
               <= rtol * (scale + np.linalg.norm(B @ K @ C, 2)) for K in gains)
    ]
    return np.array(fixed, dtype=complex)


# ----------------------------------------------------------------------------- solving


def _solve(problem: cp.Problem, solver: str, fallback: str | None) -> tuple[str, str, list[str]]:
    """Solve; retry with ``fallback`` after an error or any status but optimal/infeasible.

    Inaccurate statuses are reported in the notes (the numpy checks decide), so cvxpy's
    "may be inaccurate" UserWarning is silenced here.
    """
    notes: list[str] = []
    status, used = cp.SOLVER_ERROR, solver
    for name in dict.fromkeys(x for x in (solver, fallback) if x is not None):
        used = name
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                problem.solve(solver=name, **_SOLVER_OPTIONS.get(name, {}))
            status = problem.status
        except cp.error.SolverError as exc:
            status = cp.SOLVER_ERROR
            notes.append(f"{name}: {exc}")
            continue
        if status in (cp.OPTIMAL, cp.INFEASIBLE):
            return status, name, notes
        notes.append(f"{name}: {status}")
    return status, used, notes


def _readonly(x):
    if x is None:
        return None
    x = np.array(x)
    x.setflags(write=False)
    return x


def _result(status: str, t0: float, *, with_h: bool, **fields) -> OverlappingResult:
    gamma = fields.pop("gamma", None) if with_h else None
    fields.pop("gamma", None)
    history = fields.pop("history", ())
    for key in ("K", "X_P", "M", "closed_loop_eigenvalues"):
        fields[key] = _readonly(fields.get(key))
    return OverlappingResult(
        status=status, iterations=fields.pop("iterations", 0),
        objective_history=tuple(float(v) for v in history),
        max_eig_unrelaxed=_float(fields.pop("max_eig_unrelaxed", None)),
        alpha=None if gamma is None else float(gamma) ** -0.5,
        gamma=None if gamma is None else float(gamma),
        solver=fields.pop("solver", ""), solve_time_s=time.perf_counter() - t0,
        spectral_abscissa=_float(fields.pop("spectral_abscissa", None)),
        X_P_min_eig=_float(fields.pop("X_P_min_eig", None)),
        region_max_eig=_float(fields.pop("region_max_eig", None)),
        **fields,
    )


def _float(x):
    return None if x is None else float(x)


def _region_lmis(Acl, X, region: PoleRegion | None) -> list:
    """The exact region conditions for a fixed ``Acl`` (cvxpy, linear in ``X``)."""
    if region is None:
        return []
    n = Acl.shape[0]
    out = []
    for L, R in characteristic_matrices(region):
        k = L.shape[0]
        UV = cp.kron(R.T, X) @ np.kron(np.eye(k), Acl)
        out.append((cp.kron(L, X) + UV + UV.T, k * n))
    return out


def _refine_gamma(Acl, H, G, normalize, margin, solver, fallback, region=None, shift=0.0):
    """For a fixed ``K``: min gamma over ``X_P`` with Theorem 3.1 at r = 1 and ``M = X_P - Acl``.

    With that ``M`` the LMI reduces exactly to
    ``[[As'X + X As, X G, H'], [G'X, -I, 0], [H, 0, -gamma I]] < 0`` with ``As = Acl + shift I``
    (the decay region); a region, when given, is kept on the same ``X`` (its conditions are
    linear in ``X`` for a fixed ``Acl``).
    """
    n, q, g = Acl.shape[0], H.shape[0], G.shape[1]
    X = cp.Variable((n, n), symmetric=True)
    gam = cp.Variable()
    As = Acl + shift * np.eye(n)
    L = cp.bmat([
        [As.T @ X + X @ As, X @ G, H.T],
        [G.T @ X, -np.eye(g), np.zeros((g, q))],
        [H, np.zeros((q, g)), -gam * np.eye(q)],
    ])
    lower = 1.0 if normalize else margin
    cons = [(L + L.T) / 2 << -margin * np.eye(n + g + q), X >> lower * np.eye(n)]
    cons += [(F + F.T) / 2 << -margin * np.eye(k) for F, k in _region_lmis(Acl, X, region)]
    problem = cp.Problem(cp.Minimize(gam), cons)
    status, used, _ = _solve(problem, solver, fallback)
    if status not in _SOLVED:
        return None
    Xv = (X.value + X.value.T) / 2
    return Xv, Xv - Acl, float(gam.value), used


def _without_decay(region: PoleRegion | None) -> PoleRegion | None:
    """The disc and sector of ``region`` (the decay is carried by the shift of A)."""
    if region is None or (region.w_nmax is None and region.zeta is None):
        return None
    return PoleRegion(zeta=region.zeta, w_nmax=region.w_nmax)


def _slack_pairs(region: PoleRegion | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The characteristic pairs that need a CCL slack of their own: disc and sector."""
    reduced = _without_decay(region)
    return characteristic_matrices(reduced) if reduced is not None else []


@dataclass(frozen=True, eq=False)
class _RegionSlack:
    """One characteristic pair ``(L, R)`` of a region with its CCL slack (module docstring)."""

    L: np.ndarray
    R: np.ndarray
    W: cp.Variable
    Wk: cp.Parameter | None  # the linearization point (ccl only)

    def matrix(self, Acl, X_P, Q11):
        """``[[kron(L, X) + Q11, (V + W)', U - W'], [V + W, -I, 0], [U' - W, 0, -I]]``."""
        k = self.L.shape[0]
        n = X_P.shape[0]
        U = cp.kron(self.R.T, X_P)
        V = cp.kron(np.eye(k), Acl) if isinstance(Acl, cp.Expression) else np.kron(np.eye(k), Acl)
        Z, I = np.zeros((k * n, k * n)), np.eye(k * n)
        return cp.bmat([[cp.kron(self.L, X_P) + Q11, (V + self.W).T, U - self.W.T],
                        [V + self.W, -I, Z], [U.T - self.W, Z, -I]])

    def start(self, X0: np.ndarray, Acl0: np.ndarray) -> np.ndarray:
        """The slack ``U' - V`` at which the relaxed and exact conditions agree."""
        k = self.L.shape[0]
        return np.kron(self.R, X0) - np.kron(np.eye(k), Acl0)


def _warm_start(A, B, C, mask, K0, region, margin, solver, fallback):
    """``(X_P0, Acl0)`` from a starting gain: ``Acl0 = A + B K0 C`` and the best-conditioned
    certificate of it, ``I <= X_P0 <= t I`` with ``t`` minimal subject to ``Acl0' X + X Acl0 < 0``
    (and the region's conditions when ``Acl0`` meets them); the identity when ``Acl0`` is not
    Hurwitz. ``K0`` must respect the mask."""
    m, p = B.shape[1], C.shape[0]
    K0 = _matrix("K0", K0, rows=m, cols=p)
    if np.any(K0[mask == 0] != 0):
        raise SynthesisError("K0: has non-zero entries where the mask is 0")
    Acl0 = A + B @ K0 @ C
    n = A.shape[0]
    eig0 = np.linalg.eigvals(Acl0)
    if eig0.real.max() >= 0:
        return np.eye(n), Acl0
    X = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    lyap = Acl0.T @ X + X @ Acl0
    cons = [X >> np.eye(n), X << t * np.eye(n), (lyap + lyap.T) / 2 << -margin * np.eye(n)]
    if region is not None and np.all(region.contains(eig0)):
        cons += [(F + F.T) / 2 << -margin * np.eye(k) for F, k in _region_lmis(Acl0, X, region)]
    status, _, _ = _solve(cp.Problem(cp.Minimize(t), cons), solver, fallback)
    if status not in _SOLVED or X.value is None:
        return np.eye(n), Acl0
    return (X.value + X.value.T) / 2, Acl0


def overlapping_static(
    A, B, C, mask, H=None, *, G=None, gamma: float | None = None, variant: str = "ccl",
    normalize: bool = True, r: float = 1.0, max_iterations: int = 50, tol: float = 1e-6,
    region: PoleRegion | None = None, K0=None,
    solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
    on_iteration: Callable[[int, float, float], None] | None = None,
    progress: Progress | None = None,
) -> OverlappingResult:
    """Static overlapping output feedback ``u = K y``, ``K[i, j] = 0`` where ``mask[i, j] = 0``.

    ``A`` (n x n), ``B`` (n x m), ``C`` (p x n), ``mask`` (m x p: rows = inputs, columns =
    measurements). ``H`` (q x n): interconnection bound ``h'h <= alpha^2 x'H'Hx``, or None;
    ``G`` (n x g, default I): how ``h`` enters, only with ``H``.
    ``gamma``: None with ``H`` leaves gamma free in the CCL steps (``<= GAMMA_MAX = 1e6``) and, once
    ``K`` is certified, minimizes it for that ``K`` (r = 1 certificate); the convex variant
    minimizes it jointly with ``K``. A number fixes it.
    ``variant``: "ccl" (Theorem 3.1 by cone-complementarity linearization) or "convex".
    ``normalize``: ``X_P >= I`` (else ``X_P >= 10 tol I``). ``r >= 1``: slack ``X = r I``.
    ``tol``: converged when the unrelaxed matrix has largest eigenvalue ``<= -tol``.
    ``region``: closed-loop pole region on ``A + B K C``, certified with the same ``X_P``.
    ``K0``: warm start (ccl), a gain respecting the mask (module docstring).
    ``on_iteration(iteration, objective, max_eig)`` is called after every step;
    ``progress(done, total)`` counts the steps, ``total = max_iterations`` (1 for convex),
    ``done == total`` once it stops.

    Never raises for non-convergence or infeasibility (see ``status``). Raises SynthesisError
    (a ValueError) for bad arguments, SynthesisCheckError if a certified K fails the
    eigenvalue check.
    """
    t0 = time.perf_counter()
    A, B, C, mask, H, G = _plant(A, B, C, mask, H, G)
    _check_options(H, gamma, variant, r, max_iterations, tol, solver, fallback_solver, on_iteration,
                   progress, normalize)
    if region is not None and not isinstance(region, PoleRegion):
        raise SynthesisError(f"region: must be a PoleRegion or None, got {type(region).__name__}")
    if K0 is not None and variant != "ccl":
        raise SynthesisError("K0: a warm start is for the ccl variant (the convex variant is one SDP)")
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    with_h = H is not None
    margin = 10.0 * tol
    steps = 1 if variant == "convex" else max_iterations

    # Certain infeasibility: an eigenvalue no masked K moves, in the region the certificate
    # excludes (Re >= 0; with H and X_P >= I also Re >= -r/2 lambda_min(G G'); outside the
    # requested pole region).
    decay = 0.0
    if with_h and normalize and G.shape[1] >= n:
        decay = r / 2.0 * float(np.linalg.eigvalsh(G @ G.T).min())
    fixed = fixed_modes(A, B, C, mask)
    bad = fixed[(fixed.real >= -decay) | (~region.contains(fixed) if region is not None else False)]
    if bad.size:
        why = "" if np.any(bad.real >= 0) else (
            " (outside the requested region)" if region is not None and not np.all(region.contains(bad)) else
            f" (with H, G and X_P >= I the certificate needs Re < -{decay:.3g}; try normalize=False)")
        report(progress, steps, steps)  # nothing to iterate: the count is complete
        return _result("infeasible", t0, with_h=with_h,
                       message=f"fixed modes {np.round(bad, 6).tolist()} cannot be moved by any K "
                               f"with this mask{why}")

    Kv = cp.Variable((m, p), name="K")
    K = cp.multiply(mask, Kv)
    X_P = cp.Variable((n, n), symmetric=True, name="X_P")
    M = cp.Variable((n, n), name="M")
    g = (cp.Variable(name="gamma") if gamma is None else float(gamma)) if with_h else None
    # The decay region is Theorem 3.1 on the shifted closed loop Acl + a_min I (exact, no slack).
    shift = region.a_min if region is not None and region.a_min is not None else 0.0
    A_shift = A + shift * np.eye(n)
    Acl = A + B @ K @ C
    Acl_shift = A_shift + B @ K @ C
    cons = [X_P >> (1.0 if normalize else margin) * np.eye(n)]
    if isinstance(g, cp.Variable):
        cons.append(g <= GAMMA_MAX)
    slacks = [
        _RegionSlack(L, R, cp.Variable((L.shape[0] * n,) * 2, name=f"W{j}"),
                     None if variant == "convex" else cp.Parameter((L.shape[0] * n,) * 2, name=f"Wk{j}"))
        for j, (L, R) in enumerate(_slack_pairs(region))
    ]
    if variant == "convex":
        Q11, Mk = r * np.eye(n) - (M + M.T), None
        objective = cp.Minimize(g) if isinstance(g, cp.Variable) else cp.Minimize(0)
        for sl in slacks:
            F = sl.matrix(Acl, X_P, np.eye(sl.W.shape[0]) - (sl.W + sl.W.T))
            cons.append((F + F.T) / 2 << -margin * np.eye(F.shape[0]))
    else:
        Q = cp.Variable((n, n), symmetric=True, name="Q")
        Q11 = -Q
        cons.append(cp.bmat([[Q, M.T], [M, r * np.eye(n)]]) >> 0)
        Mk = cp.Parameter((n, n), name="Mk", value=np.zeros((n, n)))
        ccl = cp.trace(Q) - (2.0 / r) * cp.sum(cp.multiply(Mk, M))
        for j, sl in enumerate(slacks):
            kn = sl.W.shape[0]
            Qj = cp.Variable((kn, kn), symmetric=True, name=f"Q{j}")
            cons.append(cp.bmat([[Qj, sl.W.T], [sl.W, np.eye(kn)]]) >> 0)
            F = sl.matrix(Acl, X_P, -Qj)
            cons.append((F + F.T) / 2 << -margin * np.eye(F.shape[0]))
            sl.Wk.value = np.zeros((kn, kn))
            ccl = ccl + cp.trace(Qj) - 2.0 * cp.sum(cp.multiply(sl.Wk, sl.W))
        objective = cp.Minimize(ccl)
        if K0 is not None:
            X0, Acl0 = _warm_start(A, B, C, mask, K0, region, margin, solver, fallback_solver)
            Mk.value = X0 - (Acl0 + shift * np.eye(n)) / r
            for sl in slacks:
                sl.Wk.value = sl.start(X0, Acl0)
    F = oc_matrix(Acl_shift, X_P, M, Q11, H, g, r, G)
    cons.append((F + F.T) / 2 << -margin * np.eye(F.shape[0]))
    problem = cp.Problem(objective, cons)

    history: list[float] = []
    used: list[str] = []
    notes: list[str] = []
    certified = False
    region_eig = None
    with counting(progress, steps) as step:  # an early stop or return completes the count
        for iteration in range(1, steps + 1):
            status, name, step_notes = _solve(problem, solver, fallback_solver)
            used.append(name)
            notes += [f"step {iteration}: {s}" for s in step_notes]
            if status in _INFEASIBLE:
                return _result("infeasible", t0, with_h=with_h, iterations=iteration, history=history,
                               solver=name, message=f"{variant} LMI infeasible ({name}: {status})"
                               + (f"; {'; '.join(notes)}" if notes else ""))
            if status not in _SOLVED or Kv.value is None or X_P.value is None or M.value is None:
                return _result("not_converged", t0, with_h=with_h, iterations=iteration,
                               history=history, solver=name,
                               message=f"solver failure at step {iteration}: {'; '.join(notes)}")
            Kval = np.where(mask == 1, Kv.value, 0.0)
            Xval = (X_P.value + X_P.value.T) / 2
            Mval = np.array(M.value)
            gval = (float(g.value) if isinstance(g, cp.Variable) else g) if with_h else None
            Aval = A + B @ Kval @ C
            As_val = Aval + shift * np.eye(n)
            if variant == "convex":
                max_eig = _max_eig(oc_matrix(As_val, Xval, Mval, r * np.eye(n) - (Mval + Mval.T), H, gval, r, G))
                M_cert, star = Mval, False
            else:
                max_eig = _max_eig(oc_matrix(As_val, Xval, Mval, -(Mval.T @ Mval) / r, H, gval, r, G))
                # The best slack for this (K, X_P, gamma) in the Loewner order: Theorem 3.1 holds
                # with some M iff it holds with M* = X_P - Acl / r.
                Ms = Xval - As_val / r
                max_eig_s = _max_eig(oc_matrix(As_val, Xval, Ms, -(Ms.T @ Ms) / r, H, gval, r, G))
                star = max_eig_s <= -tol < max_eig
                max_eig, M_cert = (max_eig_s, Ms) if star else (max_eig, Mval)
            worst = max_eig
            if region is not None:
                # The region condition itself (the slacks at their optimum), in numpy.
                region_eig = region_residual(Aval.T, Xval, region)
                worst = max(max_eig, region_eig)
            x_min = float(np.linalg.eigvalsh(Xval).min())
            history.append(float(problem.value))
            if on_iteration is not None:
                on_iteration(iteration, history[-1], worst)
            step(iteration)
            if worst <= -tol and x_min > 0:
                certified = True
                break
            if Mk is not None:
                Mk.value = Mval
                for sl in slacks:
                    sl.Wk.value = np.array(sl.W.value)

    abscissa = float(np.linalg.eigvals(Aval).real.max())
    diagnosis = dict(iterations=len(history), history=history, solver=used[-1],
                     max_eig_unrelaxed=max_eig, spectral_abscissa=abscissa, X_P_min_eig=x_min,
                     region_max_eig=region_eig)
    if not certified:
        what = ("the convex LMI solved but fails its own numpy check"
                if variant == "convex" else f"CCL stopped after {len(history)} iterations")
        return _result(
            "not_converged", t0, with_h=with_h, **diagnosis,
            message=(f"{what} without the unrelaxed Theorem 3.1 condition"
                     + (" and the region condition" if region is not None else "")
                     + f": largest eigenvalue "
                     f"{worst:.3g} > -tol = {-tol:g} (last iterate: spectral abscissa "
                     f"{abscissa:.3g}, lambda_min(X_P) {x_min:.3g}); not a proof that no K exists")
            + (f"; {'; '.join(notes)}" if notes else ""),
        )

    if variant == "convex":
        message = "convex: its LMI holds in the numpy check (it implies Theorem 3.1)"
    else:
        message = (f"ccl: unrelaxed condition holds after {len(history)} iteration(s)"
                   + (" with the slack M* = X_P - Acl/r" if star else "")
                   + (" (warm start)" if K0 is not None else ""))
    if gamma is None and with_h and variant == "ccl":
        refined = _refine_gamma(Aval, H, G, normalize, margin, solver, fallback_solver,
                                _without_decay(region), shift)
        if refined is not None:
            Xr, Mr, gr, _ = refined
            me = _max_eig(oc_matrix(As_val, Xr, Mr, -(Mr.T @ Mr), H, gr, 1.0, G))
            re = region_residual(Aval.T, Xr, region) if region is not None else -np.inf
            if max(me, re) <= -tol and gr < gval:
                message += f"; gamma minimized for this K: {gval:.6g} -> {gr:.6g} (r = 1 certificate)"
                Xval, M_cert, gval = Xr, Mr, gr
                diagnosis.update(max_eig_unrelaxed=me, X_P_min_eig=float(np.linalg.eigvalsh(Xr).min()),
                                 region_max_eig=re if region is not None else None)
    if notes:
        message += "; " + "; ".join(notes)

    eigs = np.linalg.eigvals(Aval)
    eigs = eigs[np.lexsort((eigs.imag, eigs.real))]
    if not np.all(eigs.real < 0):
        raise SynthesisCheckError(
            f"K certified by the LMI (largest eigenvalue {diagnosis['max_eig_unrelaxed']:.3g}) but "
            f"A + B K C has eigenvalues {eigs.tolist()}: the certificate is numerically unsound"
        )
    if region is not None and not np.all(region.contains(eigs)):
        raise SynthesisCheckError(
            f"K certified in the region (largest eigenvalue {diagnosis['region_max_eig']:.3g}) but "
            f"A + B K C has eigenvalues outside it: {eigs[~region.contains(eigs)].tolist()}"
        )
    return _result("converged", t0, with_h=with_h, **diagnosis, K=Kval, gamma=gval,
                   message=message, closed_loop_eigenvalues=eigs, X_P=Xval, M=M_cert)


# ----------------------------------------------------------------------------- dynamic


def augment_for_dynamic(A, B, C, mask, orders: Sequence[int], H=None, G=None):
    """The augmented static problem for dynamic overlapping controllers.

    Input ``i``'s controller has ``orders[i]`` states, sees the measurements ``mask[i]``
    allows and drives input ``i`` only. Returns ``(A_aug, B_aug, C_aug, mask_aug, H_aug,
    G_aug, state_owner)`` with ``A_aug = [[A, 0], [0, 0]]``, ``B_aug = [[B, 0], [0, I]]``,
    ``C_aug = [[C, 0], [0, I]]`` and ``K_aug = [[Dk, Ck], [Bk, Ak]]`` masked accordingly
    (``Ak`` block diagonal by owner).
    """
    A, B, C, mask, H, G = _plant(A, B, C, mask, H, G)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if isinstance(orders, (int, np.integer)) or len(orders) != m:
        raise SynthesisError(f"orders: one controller order per input ({m}), got {orders!r}")
    if any(isinstance(o, bool) or not isinstance(o, (int, np.integer)) or o < 0 for o in orders):
        raise SynthesisError(f"orders: must be ints >= 0, got {orders!r}")
    owner = tuple(i for i, o in enumerate(orders) for _ in range(int(o)))
    nc = len(owner)
    own = np.zeros((m, nc))
    own[list(owner), range(nc)] = 1.0
    A_aug = np.block([[A, np.zeros((n, nc))], [np.zeros((nc, n)), np.zeros((nc, nc))]])
    B_aug = np.block([[B, np.zeros((n, nc))], [np.zeros((nc, m)), np.eye(nc)]])
    C_aug = np.block([[C, np.zeros((p, nc))], [np.zeros((nc, n)), np.eye(nc)]])
    mask_aug = np.block([[mask, own], [own.T @ mask, own.T @ own]])  # [[Dk, Ck], [Bk, Ak]]
    H_aug = None if H is None else np.hstack([H, np.zeros((H.shape[0], nc))])
    G_aug = None if G is None else np.vstack([G, np.zeros((nc, G.shape[1]))])
    return A_aug, B_aug, C_aug, mask_aug, H_aug, G_aug, owner


def overlapping_dynamic(A, B, C, mask, orders: Sequence[int], H=None, *, G=None,
                        **options) -> DynamicOverlappingResult:
    """Dynamic overlapping output feedback: :func:`overlapping_static` on the augmented plant.

    ``orders[i]``: number of states of input ``i``'s controller. ``options``: the keyword
    options of :func:`overlapping_static` (unknown ones are refused by it). The eigenvalue
    check covers the whole closed loop ``[[A + B Dk C, B Ck], [Bk C, Ak]]``.
    """
    A_aug, B_aug, C_aug, mask_aug, H_aug, G_aug, owner = augment_for_dynamic(A, B, C, mask, orders, H, G)
    res = overlapping_static(A_aug, B_aug, C_aug, mask_aug, H_aug, G=G_aug, **options)
    if res.K is None:
        return DynamicOverlappingResult(None, None, None, None, owner, res)
    m, p = B_aug.shape[1] - len(owner), C_aug.shape[0] - len(owner)
    K = res.K
    Dk, Ck, Bk, Ak = (_readonly(x) for x in (K[:m, :p], K[:m, p:], K[m:, :p], K[m:, p:]))
    return DynamicOverlappingResult(Ak=Ak, Bk=Bk, Ck=Ck, Dk=Dk, state_owner=owner, static=res)
