"""Overlapping static output feedback by Algorithm OC (thesis Theorem 3.1, digest 2e).

Plant ``dx/dt = A x + B u + h(x)``, ``y = C x``, interconnection bounded by
``h' h <= alpha^2 x' H' H x`` (``G = I``; no ``H`` means ``h = 0``). Control ``u = K y`` where
``K`` (inputs x measurements) may be non-zero only where ``mask`` is 1: decentralized,
overlapping Type I/II, bordered block diagonal or any other pattern. ``Acl = A + B K C``.

Theorem 3.1: ``Acl`` is Hurwitz (and robustly so for every ``h`` within the bound with
``alpha = gamma^-1/2``) if there are ``X_P > 0``, ``M`` and ``gamma`` with ``F(Q) < 0`` at
``Q = M' M``, where

    F(Q) = [[-Q,      Acl' + M', X_P, H',       X_P - M'],
            [Acl + M, -I,        0,   0,        0       ],
            [X_P,     0,         -I,  0,        0       ],
            [H,       0,         0,   -gamma I, 0       ],
            [X_P - M, 0,         0,   0,        -I      ]]

Why it certifies stability: completing the square in ``M``, the Schur complement of ``F`` is
``(M + Acl - X_P)'(M + Acl - X_P) + Acl' X_P + X_P Acl + X_P^2 + H'H/gamma``, so ``F < 0``
implies ``Acl' X_P + X_P Acl + X_P^2 + H'H/gamma < 0``: ``V = x' X_P x`` decreases along
``Acl x + h`` for every admissible ``h`` (``2 x' X_P h <= x' X_P^2 x + h' h``). With
``M = X_P - Acl`` the two are equivalent, so nothing is lost by the slack. Eigenvector
argument: every eigenvalue satisfies ``Re(lambda) < -lambda_min(X_P)/2``.

Every constraint of one CCL step is an LMI in the decision variables ``K`` (masked entries),
``X_P``, ``M``, ``Q`` and ``gamma`` (when free), with ``Mk`` fixed: ``Acl`` is affine in
``K``, ``Q`` enters linearly, ``-gamma I`` linearly, and ``Q = M'M`` is relaxed to
``[[Q, M'], [M, r I]] >= 0``. Cone-complementarity linearization (CCL) then minimizes
``trace(Q - (Mk' M + M' Mk)/r)`` and sets ``Mk := M`` until the *unrelaxed* ``F(M'M/r)`` is
negative definite, checked in numpy (largest eigenvalue ``<= -tol``).

Reciprocal-projection slack ``X = r I`` (``r >= 1``): the ``(2,2)`` block becomes ``-r I`` and
``Q = M' X^-1 M = M'M / r``; ``r = 1`` is Theorem 3.1 as printed. For ``r > 1`` the condition
is a stricter one (it implies ``(1 - 1/r) Acl'Acl + Acl'X_P + X_P Acl + r X_P^2 + r H'H/gamma
< 0``, so still Hurwitz), traded for faster CCL convergence.

``variant="convex"`` replaces ``-Q`` by ``r I - (M + M')`` (>= ``-M'M/r``, hence conservative):
one convex SDP, no iteration; with ``H`` and ``gamma=None`` it minimizes ``gamma`` jointly.

Normalization: ``F`` is not scale-invariant (the ``X_P^2`` term). ``normalize=True`` imposes
``X_P >= I``, which keeps the CCL from drifting to ``X_P -> 0`` but is *not* free: it implies
every closed-loop eigenvalue has ``Re < -r/2``. ``normalize=False`` only asks ``X_P >= eps I``.

Every "< 0" is imposed with a margin ``10 tol``; a returned ``K`` always passes an
independent closed-loop eigenvalue check, or :class:`SynthesisCheckError` is raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from design.lmi.common import SynthesisCheckError, SynthesisError

__all__ = [
    "DynamicOverlappingResult",
    "OverlappingResult",
    "SynthesisCheckError",
    "augment_for_dynamic",
    "fixed_modes",
    "oc_matrix",
    "overlapping_dynamic",
    "overlapping_static",
]

_VARIANTS = ("ccl", "convex")
_GAMMA_MAX = 1e6  # upper bound on a free gamma inside the CCL steps (keeps them bounded)
_SOLVED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
_INFEASIBLE = (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)
_SOLVER_OPTIONS = {"SCS": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 100_000}}


@dataclass(frozen=True)
class OverlappingResult:
    """Outcome of :func:`overlapping_static`.

    ``status``: "converged" (``K`` certified by the unrelaxed Theorem 3.1 LMI *and* the
    closed-loop eigenvalue check), "not_converged" (iteration limit or solver failure; ``K``
    is None, see ``message``) or "infeasible" (``K`` None). ``objective_history``: the CCL
    objective ``trace(Q - (Mk'M + M'Mk)/r)`` per step (the convex variant: its one objective).
    ``max_eig_unrelaxed``: largest eigenvalue of ``F(M'M/r)`` (convex: of its own matrix) at the
    returned certificate ``(X_P, M, gamma)``. ``alpha = gamma^-1/2`` when ``H`` is given.
    ``solve_time_s``: wall time of the whole synthesis. ``closed_loop_eigenvalues``: of
    ``A + B K C``, sorted by real part.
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


@dataclass(frozen=True)
class DynamicOverlappingResult:
    """Dynamic overlapping controller ``xk' = Ak xk + Bk y``, ``u = Ck xk + Dk y`` (continuous).

    ``static`` is the static synthesis on the augmented plant (its ``K`` is
    ``[[Dk, Ck], [Bk, Ak]]`` and its eigenvalues are the closed loop's); the four matrices are
    None unless ``static.status == "converged"``. ``state_owner[j]`` is the input whose
    controller owns controller state ``j``.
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


def _plant(A, B, C, mask, H):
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
            f"mask: must be inputs x measurements = ({m}, {p}) (rows = B's columns, "
            f"columns = C's rows), got shape {mask.shape}"
        )
    if not np.all((mask == 0) | (mask == 1)):
        raise SynthesisError("mask: entries must be 0 or 1 (or booleans)")
    if H is not None:
        H = _matrix("H", H, cols=n)
        if H.shape[0] == 0:
            raise SynthesisError("H: has no rows (pass H=None for a plant without interconnection)")
    return A, B, C, mask, H


def _options(H, gamma, variant, r, max_iterations, tol, solver, fallback_solver, progress, normalize):
    if variant not in _VARIANTS:
        raise SynthesisError(f"variant: must be one of {_VARIANTS}, got {variant!r}")
    if gamma is not None:
        if H is None:
            raise SynthesisError("gamma: given but H is None (gamma weighs the H bound only)")
        if isinstance(gamma, bool) or not (np.isfinite(gamma) and gamma > 0):
            raise SynthesisError(f"gamma: must be finite and > 0, got {gamma!r}")
    if isinstance(r, bool) or not (np.isfinite(r) and r >= 1.0):
        raise SynthesisError(f"r: the reciprocal-projection scale must be finite and >= 1, got {r!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise SynthesisError(f"max_iterations: must be an int >= 1, got {max_iterations!r}")
    if isinstance(tol, bool) or not (np.isfinite(tol) and 0 < tol < 1e-2):
        raise SynthesisError(f"tol: must be in (0, 1e-2), got {tol!r}")
    if not isinstance(normalize, bool):
        raise SynthesisError(f"normalize: must be a bool, got {normalize!r}")
    installed = cp.installed_solvers()
    for name, value in (("solver", solver), ("fallback_solver", fallback_solver)):
        if value is None and name == "fallback_solver":
            continue
        if value not in installed:
            raise SynthesisError(f"{name}: {value!r} is not an installed cvxpy solver ({installed})")
    if progress is not None and not callable(progress):
        raise SynthesisError("progress: must be callable(iteration, objective, max_eig) or None")


# ----------------------------------------------------------------------------- the LMI


def oc_matrix(Acl, X_P, M, Q11, H=None, gamma=None, r: float = 1.0):
    """The Theorem 3.1 block matrix with ``Q11`` in the (1,1) block (numpy or cvxpy).

    ``Q11`` is ``-Q`` (CCL), ``-M'M/r`` (unrelaxed check) or ``r I - (M + M')`` (convex).
    The ``H`` row and column are present only when ``H`` is given.
    """
    n = X_P.shape[0]
    Z, I = np.zeros((n, n)), np.eye(n)
    MT = M.T
    rows = [
        [Q11, Acl.T + MT, X_P, X_P - MT],
        [Acl + M, -r * I, Z, Z],
        [X_P, Z, -I, Z],
        [X_P - M, Z, Z, -I],
    ]
    if H is not None:
        q = H.shape[0]
        zq = np.zeros((q, n))
        rows[0].insert(3, H.T)
        for row in rows[1:]:
            row.insert(3, zq.T)
        rows.insert(3, [H, zq, zq, -gamma * np.eye(q), zq])
    if any(isinstance(b, cp.Expression) for row in rows for b in row):
        return cp.bmat(rows)
    return np.block(rows)


def _max_eig(F: np.ndarray) -> float:
    return float(np.linalg.eigvalsh((F + F.T) / 2).max())


def fixed_modes(A, B, C, mask, *, rtol: float = 1e-7) -> np.ndarray:
    """Eigenvalues of ``A`` that no ``K`` with the mask moves (structured fixed modes).

    Tested as in Wang-Davison: ``lambda`` is fixed if it stays an eigenvalue of
    ``A + B K C`` for three random masked ``K`` (seeded, deterministic). A fixed mode with
    ``Re >= 0`` makes stabilization by any ``K`` with this mask impossible.
    """
    A, B, C, mask, _ = _plant(A, B, C, mask, None)
    rng = np.random.default_rng(31)
    gains = []
    scale = 1.0 + np.linalg.norm(A, 2)
    for _ in range(3):
        K = mask * rng.standard_normal(mask.shape)
        size = np.linalg.norm(B @ K @ C, 2)
        gains.append(K * (scale / size) if size > 0 else K)
    n = A.shape[0]
    fixed = []
    for lam in np.linalg.eigvals(A):
        if all(
            np.linalg.svd(A + B @ K @ C - lam * np.eye(n), compute_uv=False)[-1]
            <= rtol * (scale + np.linalg.norm(B @ K @ C, 2))
            for K in gains
        ):
            fixed.append(lam)
    return np.array(fixed, dtype=complex)


# ----------------------------------------------------------------------------- solving


def _solve(problem: cp.Problem, solver: str, fallback: str | None) -> tuple[str, str, list[str]]:
    """Solve; retry with ``fallback`` on an error, an unsolved or an inaccurate status."""
    notes: list[str] = []
    status, used = cp.SOLVER_ERROR, solver
    for name in (solver, fallback):
        if name is None:
            continue
        used = name
        try:
            problem.solve(solver=name, **_SOLVER_OPTIONS.get(name, {}))
            status = problem.status
        except cp.error.SolverError as exc:
            status = cp.SOLVER_ERROR
            notes.append(f"{name}: {exc}")
            continue
        if status in (cp.OPTIMAL, cp.INFEASIBLE):
            return status, name, notes
        notes.append(f"{name}: {status}")
        if fallback is None or name == fallback:
            break
    return status, used, notes


def _sorted_eigs(Acl: np.ndarray) -> np.ndarray:
    ev = np.linalg.eigvals(Acl)
    return ev[np.lexsort((ev.imag, ev.real))]


def _result(status, t0, *, K=None, iterations=0, history=(), max_eig=None, gamma=None, solver="",
            message="", eigs=None, X_P=None, M=None, with_h=False) -> OverlappingResult:
    def frozen(x):
        if x is None:
            return None
        x = np.array(x)
        x.setflags(write=False)
        return x

    return OverlappingResult(
        K=frozen(K), status=status, iterations=iterations,
        objective_history=tuple(float(v) for v in history),
        max_eig_unrelaxed=None if max_eig is None else float(max_eig),
        alpha=float(gamma ** -0.5) if (with_h and gamma is not None) else None,
        gamma=float(gamma) if (with_h and gamma is not None) else None,
        solver=solver, solve_time_s=time.perf_counter() - t0,
        closed_loop_eigenvalues=frozen(eigs), message=message, X_P=frozen(X_P), M=frozen(M),
    )


def _refine_gamma(Acl, H, normalize, margin, solver, fallback):
    """For a fixed ``K``: min gamma s.t. the Theorem 3.1 LMI at r = 1 with ``M = X_P - Acl``.

    With that ``M`` the LMI reduces exactly to
    ``[[Acl'X + X Acl, X, H'], [X, -I, 0], [H, 0, -gamma I]] < 0``.
    """
    n, q = Acl.shape[0], H.shape[0]
    X = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    L = cp.bmat([
        [Acl.T @ X + X @ Acl, X, H.T],
        [X, -np.eye(n), np.zeros((n, q))],
        [H, np.zeros((q, n)), -g * np.eye(q)],
    ])
    lower = 1.0 if normalize else margin
    problem = cp.Problem(cp.Minimize(g), [(L + L.T) / 2 << -margin * np.eye(2 * n + q),
                                          X >> lower * np.eye(n)])
    status, used, _ = _solve(problem, solver, fallback)
    if status not in _SOLVED:
        return None
    Xv = (X.value + X.value.T) / 2
    return Xv, Xv - Acl, float(g.value), used


def overlapping_static(
    A, B, C, mask, H=None, *, gamma: float | None = None, variant: str = "ccl",
    normalize: bool = True, r: float = 1.0, max_iterations: int = 50, tol: float = 1e-6,
    solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
    progress: Callable[[int, float, float], None] | None = None,
) -> OverlappingResult:
    """Static overlapping output feedback ``u = K y``, ``K`` zero where ``mask`` is 0.

    ``A`` (n x n), ``B`` (n x m), ``C`` (p x n), ``mask`` (m x p: rows = inputs, columns =
    measurements), ``H`` (q x n) the interconnection bound or None. ``gamma``: None with ``H``
    leaves gamma free in the CCL steps (``<= 1e6``) and, once a ``K`` is certified, minimizes
    it for that ``K`` (the convex variant minimizes it jointly with ``K``); a number fixes it.
    ``variant``: "ccl" (Theorem 3.1 by cone-complementarity linearization) or "convex" (the
    conservative one-shot variant). ``normalize``: impose ``X_P >= I`` (implies a decay
    rate ``r/2``). ``r >= 1``: reciprocal-projection slack ``X = r I``. ``tol``: the unrelaxed
    matrix must have largest eigenvalue ``<= -tol`` (the LMIs carry a margin ``10 tol``).
    ``progress(iteration, objective, max_eig)`` is called after every step.

    Raises :class:`SynthesisError` (a ValueError) for inconsistent arguments and
    :class:`SynthesisCheckError` if a certified ``K`` fails the eigenvalue check.
    """
    t0 = time.perf_counter()
    A, B, C, mask, H = _plant(A, B, C, mask, H)
    _options(H, gamma, variant, r, max_iterations, tol, solver, fallback_solver, progress, normalize)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    with_h = H is not None
    margin = 10.0 * tol
    decay = r / 2.0 if normalize else 0.0

    fixed = fixed_modes(A, B, C, mask)
    bad = fixed[fixed.real >= -decay]
    if bad.size:
        why = (f" (X_P >= I requires every closed-loop eigenvalue to have Re < -{decay:g}; "
               "normalize=False drops that)") if normalize and np.all(bad.real < 0) else ""
        return _result("infeasible", t0, with_h=with_h, solver="",
                       message=f"fixed modes {np.round(bad, 6).tolist()} cannot be moved by any K "
                               f"with this mask{why}")

    Kv = cp.Variable((m, p), name="K")
    K = cp.multiply(mask, Kv)
    X_P = cp.Variable((n, n), symmetric=True, name="X_P")
    M = cp.Variable((n, n), name="M")
    g = (cp.Variable(name="gamma") if gamma is None else float(gamma)) if with_h else None
    Acl = A + B @ K @ C
    cons = [X_P >> (1.0 if normalize else margin) * np.eye(n)]
    if isinstance(g, cp.Variable):
        cons.append(g <= _GAMMA_MAX)
    if variant == "convex":
        Q11 = r * np.eye(n) - (M + M.T)
        Mk = None
    else:
        Q = cp.Variable((n, n), symmetric=True, name="Q")
        Q11 = -Q
        cons.append(cp.bmat([[Q, M.T], [M, r * np.eye(n)]]) >> 0)
        Mk = cp.Parameter((n, n), name="Mk", value=np.zeros((n, n)))
    F = oc_matrix(Acl, X_P, M, Q11, H, g, r)
    cons.append((F + F.T) / 2 << -margin * np.eye(F.shape[0]))

    if variant == "convex":
        objective = cp.Minimize(g) if isinstance(g, cp.Variable) else cp.Minimize(0)
    else:
        objective = cp.Minimize(cp.trace(Q) - (2.0 / r) * cp.sum(cp.multiply(Mk, M)))
    problem = cp.Problem(objective, cons)

    history: list[float] = []
    used: list[str] = []
    notes: list[str] = []
    max_eig = np.inf
    Kval = Xval = Mval = gval = None
    for iteration in range(1, (1 if variant == "convex" else max_iterations) + 1):
        status, name, step_notes = _solve(problem, solver, fallback_solver)
        used.append(name)
        notes += [f"step {iteration}: {s}" for s in step_notes]
        if status in _INFEASIBLE:
            return _result("infeasible", t0, iterations=iteration, history=history, with_h=with_h,
                           solver=name, message=f"LMI infeasible ({variant} variant, solver {name}: "
                                                f"{status}); {'; '.join(notes)}".rstrip("; "))
        if status not in _SOLVED:
            return _result("not_converged", t0, iterations=iteration, history=history,
                           with_h=with_h, solver=name,
                           message=f"solver failure at step {iteration}: {'; '.join(notes)}")
        Kval = np.where(mask == 1, Kv.value, 0.0)
        Xval = (X_P.value + X_P.value.T) / 2
        Mval = np.array(M.value)
        gval = (float(g.value) if isinstance(g, cp.Variable) else g) if with_h else None
        Aval = A + B @ Kval @ C
        if variant == "convex":
            Q11v = r * np.eye(n) - (Mval + Mval.T)
        else:
            Q11v = -(Mval.T @ Mval) / r
        max_eig = _max_eig(oc_matrix(Aval, Xval, Mval, Q11v, H, gval, r))
        history.append(float(problem.value))
        if progress is not None:
            progress(iteration, history[-1], max_eig)
        if variant == "convex" or (max_eig <= -tol and np.linalg.eigvalsh(Xval).min() > 0):
            break
        if Mk is not None:
            Mk.value = Mval
    else:
        Aval = A + B @ Kval @ C
        abscissa = float(np.linalg.eigvals(Aval).real.max())
        return _result(
            "not_converged", t0, iterations=len(history), history=history, with_h=with_h,
            solver=used[-1],
            message=(f"CCL stopped after {len(history)} iterations without the unrelaxed Theorem 3.1 "
                     f"condition: largest eigenvalue {max_eig:.3g} > -tol = {-tol:g} (last iterate's "
                     f"spectral abscissa {abscissa:.3g}); not a proof that no K exists. Try more "
                     "iterations, r > 1, or normalize=False"),
        )
    iterations = len(history)
    if variant == "convex" and max_eig > -tol:
        return _result("not_converged", t0, iterations=1, history=history, with_h=with_h,
                       solver=used[-1], message=f"convex LMI solved but its check gave largest "
                                                f"eigenvalue {max_eig:.3g} > -tol (numerical)")

    message = f"{variant}: certified after {iterations} iteration(s)"
    if gamma is None and with_h and variant == "ccl":
        refined = _refine_gamma(A + B @ Kval @ C, H, normalize, margin, solver, fallback_solver)
        if refined is not None:
            Xr, Mr, gr, name = refined
            F1 = oc_matrix(A + B @ Kval @ C, Xr, Mr, -(Mr.T @ Mr), H, gr, 1.0)
            me = _max_eig(F1)
            if me <= -tol and gr < gval:
                message += f"; gamma minimized for this K: {gval:.6g} -> {gr:.6g} (r = 1 certificate)"
                Xval, Mval, gval, max_eig = Xr, Mr, gr, me
                used.append(name)
    if notes:
        message += "; " + "; ".join(notes)

    eigs = _sorted_eigs(A + B @ Kval @ C)
    if not np.all(eigs.real < 0):
        raise SynthesisCheckError(
            f"K certified by the LMI (largest eigenvalue {max_eig:.3g}) but A + B K C has "
            f"eigenvalues {eigs.tolist()} with Re >= 0: the certificate is numerically unsound"
        )
    return _result("converged", t0, K=Kval, iterations=iterations, history=history,
                   max_eig=max_eig, gamma=gval, solver=used[-1], message=message, eigs=eigs,
                   X_P=Xval, M=Mval, with_h=with_h)


# ----------------------------------------------------------------------------- dynamic


def augment_for_dynamic(A, B, C, mask, orders: Sequence[int], H=None):
    """The augmented static problem for dynamic overlapping controllers.

    Input ``i``'s controller has ``orders[i]`` states, sees the measurements ``mask[i]``
    allows and drives input ``i`` only. Returns ``(A_aug, B_aug, C_aug, mask_aug, H_aug,
    state_owner)`` with ``A_aug = [[A, 0], [0, 0]]``, ``B_aug = [[B, 0], [0, I]]``,
    ``C_aug = [[C, 0], [0, I]]``, and ``K_aug = [[Dk, Ck], [Bk, Ak]]`` masked accordingly.
    """
    A, B, C, mask, H = _plant(A, B, C, mask, H)
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if isinstance(orders, (int, np.integer)) or len(orders) != m:
        raise SynthesisError(f"orders: one controller order per input ({m}), got {orders!r}")
    if any(isinstance(o, bool) or not isinstance(o, (int, np.integer)) or o < 0 for o in orders):
        raise SynthesisError(f"orders: must be ints >= 0, got {orders!r}")
    owner = tuple(i for i, o in enumerate(orders) for _ in range(int(o)))
    nc = len(owner)
    A_aug = np.block([[A, np.zeros((n, nc))], [np.zeros((nc, n)), np.zeros((nc, nc))]])
    B_aug = np.block([[B, np.zeros((n, nc))], [np.zeros((nc, m)), np.eye(nc)]])
    C_aug = np.block([[C, np.zeros((p, nc))], [np.zeros((nc, n)), np.eye(nc)]])
    own = np.array([[1.0 if owner[j] == i else 0.0 for j in range(nc)] for i in range(m)]).reshape(m, nc)
    mask_aug = np.block([
        [mask, own],                                           # Dk, Ck
        [own.T @ mask, own.T @ own],                           # Bk, Ak (block diagonal)
    ])
    H_aug = None if H is None else np.hstack([H, np.zeros((H.shape[0], nc))])
    return A_aug, B_aug, C_aug, mask_aug, H_aug, owner


def overlapping_dynamic(A, B, C, mask, orders: Sequence[int], H=None, **options) -> DynamicOverlappingResult:
    """Dynamic overlapping output feedback: :func:`overlapping_static` on the augmented plant.

    ``orders[i]``: number of states of input ``i``'s controller. ``options``: the keyword
    options of :func:`overlapping_static`. The eigenvalue check covers the full closed loop
    ``[[A + B Dk C, B Ck], [Bk C, Ak]]``.
    """
    A_aug, B_aug, C_aug, mask_aug, H_aug, owner = augment_for_dynamic(A, B, C, mask, orders, H)
    res = overlapping_static(A_aug, B_aug, C_aug, mask_aug, H_aug, **options)
    m, p = np.asarray(B).shape[1], np.asarray(C).shape[0]
    if res.K is None:
        return DynamicOverlappingResult(None, None, None, None, owner, res)
    K = np.array(res.K)
    Dk, Ck, Bk, Ak = K[:m, :p], K[:m, p:], K[m:, :p], K[m:, p:]
    for x in (Dk, Ck, Bk, Ak):
        x.setflags(write=False)
    return DynamicOverlappingResult(Ak=Ak, Bk=Bk, Ck=Ck, Dk=Dk, state_owner=owner, static=res)
