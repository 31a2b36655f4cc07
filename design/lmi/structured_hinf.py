"""Structured static output feedback for disturbance rejection, by alternating LMIs.

Plant ``x' = A x + B u + Bw w``, ``y = C x``, error ``z = Cz x + Dzw w``; control ``u = K y``
with ``K`` (inputs x measurements) non-zero only where ``mask`` is 1 (any information
structure: decentralized, partially overlapping, ...). Minimizes the certified bound
``gamma`` on ``||T_zw||_inf`` of ``Acl = A + B K C``, with a decay rate ``a_min``
(``Re(eig(Acl)) < -a_min``) and ``|K_ij| <= gain_bound``.

Why not Theorem 2.3 with an overlapping mask: it certifies with a Lyapunov matrix that is
block diagonal by subsystem and bounds the coupling as an uncertainty, so what one subsystem's
input does to another subsystem's states is invisible to it and a cross channel can only cost
(docs/lmi.md measures it on the boiler: the alpha-optimal overlapping controller does not use
its extra channel). Algorithm OC sees the coupling but maximizes robustness, not disturbance
rejection. Here the Lyapunov matrix is full, the coupling is part of the model, and the
objective is the disturbance's effect, so a cross channel is used exactly when it lowers the
bound.

The bounded-real lemma ``[[He(P Acl), P Bw, Cz'], [*, -gamma I, Dzw'], [*, *, -gamma I]] < 0``
with ``P > 0`` certifies ``||T_zw||_inf < gamma``; the decay ``He(P2 Acl) + 2 a_min P2 < 0``
with ``P2 >= I`` certifies the rate (its own Lyapunov matrix, so it does not tie the bound;
both strict by a margin of 1e-7).
Both are bilinear in ``(P, K)`` and linear in each, so each iteration solves two LMIs (the
classical V-K iteration): analysis (``K`` fixed: ``P``, ``P2``, ``gamma``), then synthesis
(``P``, ``P2`` fixed: ``K``, ``gamma``). In exact arithmetic each step is feasible at the
previous iterate, so the bound cannot increase; in practice an inaccurate solve, or the
fallback solver's answer after the first one failed, can return a worse ``K``, and the
iteration goes on from there. The bound recorded per iteration is the one certified in numpy:
the analysis step's (raised by up to 1 % where the LMI rebuilt with the solver's value is not
strictly negative), or the synthesis step's fixed ``P`` with the new ``K`` when that is lower
or the analysis solve failed. The best certified iterate is returned. It stops when the last
``patience + 1`` bounds agree within ``tol`` (relative): "converged" at the best level,
"stalled" at a higher one after a setback (a setback followed by a recovery keeps going); at
``max_iterations``; or when a solve fails with no certificate in hand. A local method, and
its fixed points are not local optima: the start ``K0`` (stabilizing, meeting the decay,
respecting the mask) matters, so a caller may start it from several gains (the boiler's
overlapping design does: :mod:`design.plants.boiler_hinf`).

Independent checks of the returned ``K``: ``||T_zw||_inf`` by the Hamiltonian test (below the
bound), the closed-loop eigenvalues (decay), the two LMIs rebuilt in numpy from ``K`` and its
certificate ``P``, ``P2`` (negative), the mask.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from design.lmi.common import SynthesisCheckError, SynthesisError, max_eig_sym, sym
from design.progress import Progress, counting
from design.sdp import solve
from design.mu.approximation import hinf_norm
from design.mu.frequency import StateSpace

METHOD = "structured-hinf"
MARGIN = 1e-7  # strictness of the bounded-real LMI


@dataclass(frozen=True, eq=False)
class StructuredHinfResult:
    """``K`` (inputs x measurements); ``gamma`` the certified bound and ``hinf`` the norm by the
    Hamiltonian test; per iteration, ``history`` the certified bound, ``sources`` which solve
    certified it (the analysis step and its solver, or the synthesis step's fixed ``P``) and
    ``iterates`` the gain; ``status`` "converged", "stalled", "iteration_limit" or "stopped:
    <solver trouble>" (the best certified iterate in every case)."""

    K: np.ndarray
    gamma: float
    hinf: float
    start_hinf: float
    iterations: int
    history: tuple[float, ...]
    sources: tuple[str, ...]
    iterates: tuple[np.ndarray, ...]
    status: str
    solver: str
    solve_time_s: float
    checks: dict = field(default_factory=dict)


def structured_hinf(
    A, B, C, Bw, Cz, Dzw=None, *, mask, K0, a_min: float = 0.0, gain_bound: float | None = None,
    max_iterations: int = 200, tol: float = 1e-3, patience: int = 5, solver: str = "CLARABEL",
    fallback_solver: str | None = "SCS", on_iteration: Callable[[int, float], None] | None = None,
    progress: Progress | None = None,
) -> StructuredHinfResult:
    """Minimize the ``||T_zw||_inf`` bound over ``K`` with ``mask`` (module docstring).

    ``on_iteration(iteration, bound)`` after every certified bound (iteration 0: the start);
    ``progress(done, total)`` with ``total = max_iterations``, ``done == total`` once it stops.

    Raises SynthesisError for bad shapes or a start ``K0`` that is not stabilizing, violates
    the mask or the decay; SynthesisCheckError when the independent checks refuse the result.
    """
    A, B, C, Bw, Cz, Dzw, mask, K = _arrays(A, B, C, Bw, Cz, Dzw, mask, K0)
    if not (np.isfinite(a_min) and a_min >= 0):
        raise SynthesisError(f"a_min: must be a finite number >= 0, got {a_min!r}")
    start = _hinf(A, B, C, Bw, Cz, Dzw, K)
    if not np.isfinite(start):
        raise SynthesisError("K0: the start gain does not stabilize the plant")
    if np.linalg.eigvals(A + B @ K @ C).real.max() >= -a_min:
        raise SynthesisError(f"K0: the start closed loop does not decay faster than a_min = {a_min:g}")
    t0 = time.perf_counter()
    history: list[float] = []
    sources: list[str] = []  # per iteration: which solve certified its bound
    iterates: list[np.ndarray] = []
    status, used = "iteration_limit", solver
    best = None  # (K, P, P2, gamma) of the best certified iterate
    carried = None  # the synthesis step's P, P2 and bound, certified for the new K
    with counting(progress, max_iterations) as step:  # an early stop completes the count
        for iteration in range(max_iterations + 1):
            analysis = _analysis(A, B, C, Bw, Cz, Dzw, K, a_min, solver, fallback_solver)
            if analysis is None and carried is None:
                status = "stopped: the analysis LMI did not solve"
                break
            if analysis is not None and (carried is None or analysis[2] <= carried[2]):
                P, P2, gamma, used = analysis
                sources.append(f"analysis ({used})")
            else:  # the analysis solve failed or came out worse than the certificate in hand
                P, P2, gamma = carried
                sources.append("synthesis step's certificate")
            if best is None or gamma < best[3]:
                best = (K, P, P2, gamma)
            history.append(gamma)
            iterates.append(K)
            if on_iteration is not None:
                on_iteration(iteration, gamma)
            step(iteration)
            flat = _flat(history, best[3], tol, patience)
            if flat is not None:
                status = flat
                break
            if iteration == max_iterations:
                break
            new_K = _synthesis(A, B, C, Bw, Cz, Dzw, P, P2, mask, a_min, gain_bound, solver, fallback_solver)
            if new_K is None:
                status = "stopped: the synthesis LMI did not solve"
                break
            carried = _recertified(A, B, C, Bw, Cz, Dzw, new_K, P, P2, gamma, a_min)
            K = new_K
    if best is None:
        raise SynthesisError(f"{METHOD}: the start gain could not be certified ({status})")
    K, P, P2, gamma = best
    return _checked(A, B, C, Bw, Cz, Dzw, mask, K, P, P2, gamma, a_min, start, history, sources, iterates,
                    status, used, time.perf_counter() - t0)


def _flat(history: list[float], best: float, tol: float, patience: int) -> str | None:
    """When the last ``patience + 1`` bounds agree within ``tol`` (relative): "converged" if
    they sit at the best bound, "stalled" if at a higher one after a setback (the best iterate
    is returned either way); None while the bound still moves."""
    if len(history) <= patience:
        return None
    window = history[-patience - 1:]
    if max(window) - min(window) > tol * min(window):
        return None
    return "converged" if min(window) <= best * (1 + tol) else "stalled"


def _arrays(A, B, C, Bw, Cz, Dzw, mask, K0):
    A, B, C, Bw, Cz = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, Bw, Cz))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    shapes = {"A": (A, (n, n)), "B": (B, (n, m)), "C": (C, (p, n)), "Bw": (Bw, (n, Bw.shape[1])),
              "Cz": (Cz, (Cz.shape[0], n))}
    for name, (M, shape) in shapes.items():
        if M.shape != shape:
            raise SynthesisError(f"{name}: expected shape {shape}, got {M.shape}")
    Dzw = np.zeros((Cz.shape[0], Bw.shape[1])) if Dzw is None else np.atleast_2d(np.asarray(Dzw, float))
    if Dzw.shape != (Cz.shape[0], Bw.shape[1]):
        raise SynthesisError(f"Dzw: expected shape {(Cz.shape[0], Bw.shape[1])}, got {Dzw.shape}")
    mask = np.asarray(mask)
    if mask.shape != (m, p) or not np.all((mask == 0) | (mask == 1)):
        raise SynthesisError(f"mask: expected {m} x {p} zeros and ones (inputs x measurements)")
    mask = mask.astype(bool)
    K = np.asarray(K0, float)
    if K.shape != (m, p):
        raise SynthesisError(f"K0: expected shape {(m, p)}, got {K.shape}")
    if np.any(K[~mask] != 0):
        raise SynthesisError("K0: non-zero entries outside the mask")
    for name, M in (("A", A), ("B", B), ("C", C), ("Bw", Bw), ("Cz", Cz), ("Dzw", Dzw), ("K0", K)):
        if not np.all(np.isfinite(M)):
            raise SynthesisError(f"{name}: entries must be finite")
    return A, B, C, Bw, Cz, Dzw, mask, K


def _brl(Acl_term, P, Bw, Cz, Dzw, gamma, bmat):
    """The bounded-real matrix; ``Acl_term`` is ``P Acl`` (a product the caller forms)."""
    q, r = Bw.shape[1], Cz.shape[0]
    return bmat([
        [Acl_term + Acl_term.T, P @ Bw, Cz.T],
        [(P @ Bw).T, -gamma * np.eye(q), Dzw.T],
        [Cz, Dzw, -gamma * np.eye(r)],
    ])


def _analysis(A, B, C, Bw, Cz, Dzw, K, a_min, solver, fallback):
    n = A.shape[0]
    Acl = A + B @ K @ C
    P = cp.Variable((n, n), symmetric=True)
    P2 = cp.Variable((n, n), symmetric=True)
    gamma = cp.Variable()
    L = _brl(P @ Acl, P, Bw, Cz, Dzw, gamma, cp.bmat)
    decay = _decay(P2, Acl, a_min)
    cons = [P >> MARGIN * np.eye(n), sym(L) << -MARGIN * np.eye(L.shape[0]), P2 >> np.eye(n),
            sym(decay) << -MARGIN * np.eye(n)]
    info = solve(cp.Problem(cp.Minimize(gamma), cons), solver, fallback)
    if P.value is None or P2.value is None or gamma.value is None or info.status not in ("optimal", "optimal_inaccurate"):
        return None
    Pv, P2v = sym(np.asarray(P.value)), sym(np.asarray(P2.value))
    gv = _certified_gamma(Acl, Pv, Bw, Cz, Dzw, float(gamma.value))
    if gv is None or np.linalg.eigvalsh(Pv).min() <= 0 or _decay_residual(P2v, Acl, a_min) >= 0:
        return None
    return Pv, P2v, gv, info.solver


def _certified_gamma(Acl, P, Bw, Cz, Dzw, gamma) -> float | None:
    """The smallest gamma (at most 1 % above the solver's) for which the bounded-real matrix
    built in numpy with this ``P`` is negative definite; None if there is none."""
    return _first_certified(Acl, P, Bw, Cz, Dzw, gamma * (1 + np.array([0.0, 1e-6, 1e-4, 1e-3, 1e-2])))


def _first_certified(Acl, P, Bw, Cz, Dzw, candidates) -> float | None:
    """The first of ``candidates`` (increasing) that the bounded-real matrix with ``P``
    certifies in numpy; None if none does."""
    for g in candidates:
        if max_eig_sym(_brl(P @ Acl, P, Bw, Cz, Dzw, g, np.block)) < 0:
            return float(g)
    return None


def _decay(P2, Acl, a_min):
    """``He(P2 Acl) + 2 a_min P2`` (numpy arrays or cvxpy expressions)."""
    return P2 @ Acl + Acl.T @ P2 + 2 * a_min * P2


def _decay_residual(P2, Acl, a_min) -> float:
    """Largest eigenvalue of :func:`_decay` in numpy (negative: the decay is certified)."""
    return max_eig_sym(sym(_decay(P2, Acl, a_min)))


def _synthesis(A, B, C, Bw, Cz, Dzw, P, P2, mask, a_min, gain_bound, solver, fallback):
    m, p = mask.shape
    k = int(mask.sum())
    rows, cols = np.nonzero(mask)
    entries = cp.Variable(k, name="K")
    K = sum(entries[t] * _unit(m, p, rows[t], cols[t]) for t in range(k))
    Acl = A + B @ K @ C
    gamma = cp.Variable()
    L = _brl(P @ Acl, P, Bw, Cz, Dzw, gamma, cp.bmat)
    decay = _decay(P2, Acl, a_min)
    cons = [sym(L) << -MARGIN * np.eye(L.shape[0]), sym(decay) << -MARGIN * np.eye(A.shape[0])]
    if gain_bound is not None:
        cons.append(cp.abs(entries) <= gain_bound)
    info = solve(cp.Problem(cp.Minimize(gamma), cons), solver, fallback)
    if entries.value is None or info.status not in ("optimal", "optimal_inaccurate"):
        return None
    out = np.zeros((m, p))
    out[rows, cols] = entries.value
    return out


def _recertified(A, B, C, Bw, Cz, Dzw, K, P, P2, gamma, a_min):
    """``(P, P2, bound)`` if the synthesis step's fixed ``P, P2`` certify the new ``K`` at a
    bound at most ``gamma`` (checked in numpy), else None."""
    Acl = A + B @ K @ C
    if _decay_residual(P2, Acl, a_min) >= 0:
        return None
    g = _first_certified(Acl, P, Bw, Cz, Dzw, gamma * (1 - np.array([0.5, 0.2, 0.1, 0.05, 0.02, 0.01, 0.0])))
    return None if g is None else (P, P2, g)


def _unit(m, p, i, j):
    E = np.zeros((m, p))
    E[i, j] = 1.0
    return E


def _hinf(A, B, C, Bw, Cz, Dzw, K) -> float:
    sys = StateSpace(A + B @ K @ C, Bw, Cz, Dzw)
    return hinf_norm(sys) if sys.is_stable() else float("inf")


def _checked(A, B, C, Bw, Cz, Dzw, mask, K, P, P2, gamma, a_min, start, history, sources, iterates, status,
             used, elapsed):
    Acl = A + B @ K @ C
    eig = np.linalg.eigvals(Acl)
    hinf = _hinf(A, B, C, Bw, Cz, Dzw, K)
    checks = {
        "closed_loop_max_real": float(eig.real.max()),
        "a_min": a_min,
        "brl_max_eigenvalue": max_eig_sym(_brl(P @ Acl, P, Bw, Cz, Dzw, gamma, np.block)),
        "decay_max_eigenvalue": _decay_residual(P2, Acl, a_min),
        "hinf_hamiltonian": hinf,
        "structure_respected": bool(np.all(K[~mask] == 0)),
    }
    problems = []
    if not checks["closed_loop_max_real"] < -a_min:
        problems.append(f"closed-loop eigenvalue with real part {checks['closed_loop_max_real']:.4g} >= -a_min")
    if checks["brl_max_eigenvalue"] >= 0:
        problems.append(f"the bounded-real LMI rebuilt from K has largest eigenvalue {checks['brl_max_eigenvalue']:.3g}")
    if checks["decay_max_eigenvalue"] >= 0:
        problems.append(f"the decay LMI rebuilt from K has largest eigenvalue {checks['decay_max_eigenvalue']:.3g}")
    if not hinf < gamma * (1 + 1e-6):
        problems.append(f"||T_zw||_inf = {hinf:.6g} is not below the certified bound {gamma:.6g}")
    if not checks["structure_respected"]:
        problems.append("K has entries outside the mask")
    if problems:
        raise SynthesisCheckError(f"{METHOD}: result refused: " + "; ".join(problems))
    return StructuredHinfResult(K=K, gamma=gamma, hinf=hinf, start_hinf=start, iterations=len(history) - 1,
                                history=tuple(history), sources=tuple(sources), iterates=tuple(iterates),
                                status=status, solver=used, solve_time_s=elapsed, checks=checks)
