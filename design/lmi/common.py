"""What every LMI synthesis shares: structured variables, solving with a fallback, results.

Subsystems are index sets (0-based) into the plant's states, inputs and outputs; a
decentralized variable is the sum of one block per subsystem scattered by selection
matrices, ``Y = sum_i E_i Y_i E_i'``, so subsystems need not be contiguous.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cvxpy as cp
import numpy as np

from design.closed_loop import closed_loop_matrix
from design.sdp import SOLVED, SolveInfo

EPS = 1e-7  # strictness margin of every "< 0" and "> 0" in the LMIs


class SynthesisError(ValueError):
    """A synthesis could not produce a controller (bad input or an infeasible problem)."""


class SynthesisCheckError(SynthesisError):
    """The solver returned a result that the independent checks refuse."""


@dataclass(frozen=True)
class Partition:
    """Subsystem index sets over states, inputs and outputs (each a partition)."""

    states: tuple[tuple[int, ...], ...]
    inputs: tuple[tuple[int, ...], ...]
    outputs: tuple[tuple[int, ...], ...]

    @classmethod
    def single(cls, n: int, m: int, p: int) -> "Partition":
        return cls((tuple(range(n)),), (tuple(range(m)),), (tuple(range(p)),))

    @property
    def count(self) -> int:
        return len(self.states)

    def validate(self, n: int, m: int, p: int) -> None:
        if not (len(self.states) == len(self.inputs) == len(self.outputs)) or not self.states:
            raise SynthesisError("subsystems: states, inputs and outputs need one entry per subsystem")
        for name, groups, size in (("states", self.states, n), ("inputs", self.inputs, m), ("outputs", self.outputs, p)):
            flat = sorted(i for g in groups for i in g)
            if flat != list(range(size)):
                raise SynthesisError(f"subsystems.{name}: must partition 0..{size - 1} (each index exactly once)")


def selector(indices: Sequence[int], size: int) -> np.ndarray:
    """size x len(indices) matrix whose columns are the unit vectors of ``indices``."""
    E = np.zeros((size, len(indices)))
    E[list(indices), range(len(indices))] = 1.0
    return E


def block_symmetric(groups, size: int, name: str) -> tuple[cp.Expression, list[cp.Variable]]:
    """A block-diagonal symmetric variable over ``groups`` of indices."""
    blocks = [cp.Variable((len(g), len(g)), symmetric=True, name=f"{name}{i}") for i, g in enumerate(groups)]
    return _scatter(blocks, groups, groups, size, size), blocks


def block_matrix(row_groups, col_groups, rows: int, cols: int, name: str):
    """A block-diagonal (by subsystem) rectangular variable: rows of group i see cols of group i."""
    blocks = [
        cp.Variable((len(r), len(c)), name=f"{name}{i}") if len(r) and len(c) else None
        for i, (r, c) in enumerate(zip(row_groups, col_groups))
    ]
    present = [(b, r, c) for b, r, c in zip(blocks, row_groups, col_groups) if b is not None]
    if not present:
        return cp.Constant(np.zeros((rows, cols))), blocks
    return _scatter([b for b, _, _ in present], [r for _, r, _ in present], [c for _, _, c in present], rows, cols), blocks


def _scatter(blocks, row_groups, col_groups, rows, cols):
    terms = [selector(r, rows) @ b @ selector(c, cols).T for b, r, c in zip(blocks, row_groups, col_groups)]
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    return total


def active_bounds(H) -> tuple[tuple[int, ...], tuple[np.ndarray, ...]]:
    """The subsystems whose bound H_i is not identically zero, and those H_i.

    A zero H_i means no interconnection reaches subsystem i: its gamma_i would be pushed to
    zero (alpha_i unbounded) and leave the problem without a minimizer, so it is left out and
    its alpha reported as None.
    """
    active = tuple(i for i, h in enumerate(H) if np.any(np.asarray(h) != 0))
    return active, tuple(np.asarray(H[i], float) for i in active)


def per_subsystem(gammas, active, count) -> tuple[tuple, tuple]:
    """(alpha, gamma) per subsystem from the active bounds' gammas; None where unbounded."""
    alpha, gamma = [None] * count, [None] * count
    for i, g in zip(active, gammas):
        gamma[i] = g
        alpha[i] = 1.0 / np.sqrt(g) if g > 0 else None
    return tuple(alpha), tuple(gamma)


def sym(x):
    return (x + x.T) / 2


@dataclass(frozen=True, eq=False)
class NominalPlant:
    """The full linear plant the controller must stabilize (coupling in A, B, C included).

    Syntheses work on the decoupled model with the coupling bounded through G and H; the
    independent check closes the loop on this plant, and an unstable result is refused.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray | None = None


def nominal_max_real(nominal: NominalPlant, ctrl: dict) -> float:
    """Largest real part of the closed loop of ``nominal`` with a dynamic controller."""
    return float(np.linalg.eigvals(
        closed_loop_matrix(nominal.A, nominal.B, nominal.C, ctrl, nominal.D)).real.max())


def max_eig_sym(x: np.ndarray) -> float:
    """Largest eigenvalue of the symmetric part of a numpy matrix."""
    return float(np.linalg.eigvalsh((x + x.T) / 2).max())


def eig_pairs(matrix: np.ndarray) -> list[list[float]]:
    """Eigenvalues as [re, im] pairs sorted by real part (report format)."""
    ev = np.linalg.eigvals(matrix)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    return [[float(e.real), float(e.imag)] for e in ev]


@dataclass(frozen=True)
class SynthesisResult:
    """One synthesis run, with the independent checks that accepted it.

    ``controller`` holds numpy arrays: ``K`` for static feedback, or ``Ak, Bk, Ck, Dk`` for
    a dynamic controller (continuous time, ``xk' = Ak xk + Bk y``, ``u = Ck xk + Dk y``),
    plus method-specific extras. ``alpha`` has one entry per subsystem (None where the
    plant declares no interconnection bound).
    """

    method: str
    status: str
    controller: dict
    alpha: tuple[float | None, ...]
    gamma: tuple[float | None, ...]
    closed_loop_eigenvalues: list[list[float]]
    iterations: int
    solver: str
    solve_time_s: float
    checks: dict
    message: str = ""
    problem: dict = field(default_factory=dict)  # problem_stats() of the final solve
    # The Lyapunov certificate behind the result (method-specific numpy arrays, e.g. dof's
    # X1, Y1, N1, M1), so a caller can rebuild the LMI after transforming the controller.
    certificate: dict = field(default_factory=dict)

    def report(self) -> dict:
        """The report JSON (issue keys: method, status, alpha, gamma, ...)."""
        return {
            "method": self.method,
            "status": self.status,
            "message": self.message,
            "alpha": list(self.alpha),
            "gamma": list(self.gamma),
            "closed_loop_eigenvalues": self.closed_loop_eigenvalues,
            "iterations": self.iterations,
            "solver": self.solver,
            "solve_time_s": self.solve_time_s,
            "controller": {k: np.asarray(v).tolist() for k, v in self.controller.items()},
            "checks": self.checks,
            "problem": self.problem,
        }


def check_shapes(A, B, G, H, partition: Partition, C=None) -> None:
    """Refuse inconsistent matrices with a message naming the matrix."""
    A = np.asarray(A)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise SynthesisError(f"A: must be square, got shape {A.shape}")
    n = A.shape[0]
    if np.asarray(B).ndim != 2 or np.asarray(B).shape[0] != n:
        raise SynthesisError(f"B: must have {n} rows, got shape {np.asarray(B).shape}")
    if np.asarray(G).ndim != 2 or np.asarray(G).shape[0] != n:
        raise SynthesisError(f"G: must have {n} rows, got shape {np.asarray(G).shape}")
    if C is not None and (np.asarray(C).ndim != 2 or np.asarray(C).shape[1] != n):
        raise SynthesisError(f"C: must have {n} columns, got shape {np.asarray(C).shape}")
    if H and len(H) != partition.count:
        raise SynthesisError(f"H: one matrix per subsystem ({partition.count}), got {len(H)}")
    for i, h in enumerate(H):
        if np.asarray(h).ndim != 2 or np.asarray(h).shape[1] != n:
            raise SynthesisError(f"H[{i}]: must have {n} columns, got shape {np.asarray(h).shape}")
    for name, M in (("A", A), ("B", B), ("G", G)):
        if not np.all(np.isfinite(M)):
            raise SynthesisError(f"{name}: non-finite entries")


@dataclass(frozen=True, eq=False)
class Setup:
    """A synthesis's validated inputs: the plant matrices, the active bounds, the partition."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray | None
    G: np.ndarray
    H: tuple[np.ndarray, ...]  # the non-zero bounds only
    active: tuple[int, ...]  # their subsystem indices
    partition: Partition

    @property
    def n(self) -> int:
        return self.A.shape[0]


def setup(A, B, C, G, H, partition: Partition | None) -> Setup:
    """Arrays, defaults (G = I, one subsystem) and the shape and partition checks, once for
    every method. ``C`` is None for state feedback."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    C = None if C is None else np.asarray(C, float)
    n, m = A.shape[0] if A.ndim == 2 else 0, B.shape[1] if B.ndim == 2 else 0
    p = 0 if C is None else C.shape[0]
    G = np.eye(n) if G is None else np.asarray(G, float)
    H = tuple(np.asarray(h, float) for h in H)
    partition = partition or Partition.single(n, m, p)
    check_shapes(A, B, G, H, partition, C=C)
    partition.validate(n, m, p if C is not None else len([i for g in partition.outputs for i in g]))
    active, bounds = active_bounds(H)
    return Setup(A, B, C, G, bounds, active, partition)


def gamma_objective(H) -> tuple[cp.Variable | None, list, cp.Minimize]:
    """One gamma_i per active bound and the objective sum(gamma_i) (feasibility without)."""
    if not H:
        return None, [], cp.Minimize(0)
    gamma = cp.Variable(len(H), name="gamma")
    return gamma, [gamma[i] for i in range(len(H))], cp.Minimize(cp.sum(gamma))


def robust_lmi(He, GG, rows, H, gammas, bmat):
    """``[[He, GG, rows'], [GG', -I, 0], [rows, 0, -diag(gamma_i I)]]`` (the S-procedure block
    matrix every method shares): ``rows[i]`` is bound i's row block in the method's
    coordinates (``H_i Y`` for state feedback, ``[H_i X, H_i]`` for dof, ...)."""
    q = GG.shape[1]
    Z = np.zeros
    out = [[He, GG] + [r.T for r in rows]]
    out.append([GG.T, -np.eye(q)] + [Z((q, h.shape[0])) for h in H])
    for i, (r, h) in enumerate(zip(rows, H)):
        out.append([r, Z((h.shape[0], q))] + [
            -gammas[i] * np.eye(h.shape[0]) if i == j else Z((h.shape[0], hj.shape[0])) for j, hj in enumerate(H)
        ])
    return bmat(out)


def accept(method: str, controller: dict, Acl: np.ndarray, gammas, s: Setup, info: SolveInfo,
           checks: dict, problems: list[str]) -> SynthesisResult:
    """The result, or SynthesisCheckError listing every failed independent check.

    Checks common to all methods are added here: the closed loop must be stable, the LMI
    rebuilt from the recovered matrices negative definite, and the full plant (when given)
    stabilized.
    """
    problems = list(problems)
    if checks["closed_loop_max_real"] >= 0:
        problems.insert(0, f"closed loop has an eigenvalue with real part {checks['closed_loop_max_real']:.3g} >= 0")
    if checks["lmi_max_eigenvalue"] >= 0:
        problems.append(f"the LMI rebuilt from the recovered controller has largest eigenvalue "
                        f"{checks['lmi_max_eigenvalue']:.3g} >= 0")
    if checks.get("nominal_closed_loop_max_real", -1.0) >= 0:
        problems.append("the controller does not stabilize the full (coupled) plant: eigenvalue with "
                        f"real part {checks['nominal_closed_loop_max_real']:.3g}")
    if problems:
        raise SynthesisCheckError(f"{method}: solver result refused: " + "; ".join(problems))
    alpha, gamma = per_subsystem(gammas, s.active, s.partition.count)
    checks = {**checks, "solver_status": info.status}  # "optimal_inaccurate" is accepted on the checks alone
    return SynthesisResult(
        method=method, status="optimal", controller=controller, alpha=alpha, gamma=gamma,
        closed_loop_eigenvalues=eig_pairs(Acl), iterations=1, solver=info.solver,
        solve_time_s=info.solve_time_s, checks=checks, problem=info.stats,
    )


def solved_or_failed(method: str, info: SolveInfo, s: Setup) -> SynthesisResult | None:
    """None when the LMI was solved; otherwise the result that reports why not."""
    if info.status in SOLVED:
        return None
    status = "infeasible" if "infeasible" in info.status else info.status
    return failed(method, status, info, f"LMI not solved: {'; '.join(info.attempts)}", s.partition.count)


def failed(method: str, status: str, info: SolveInfo | None, message: str, n_sub: int) -> SynthesisResult:
    """A result that carries no controller (infeasible, solver failure)."""
    return SynthesisResult(
        method=method, status=status, controller={}, alpha=(None,) * n_sub, gamma=(None,) * n_sub,
        closed_loop_eigenvalues=[], iterations=1, solver=info.solver if info else "",
        solve_time_s=info.solve_time_s if info else 0.0, checks={}, message=message,
        problem=info.stats if info else {},
    )
