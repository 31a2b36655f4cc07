"""Static state feedback maximizing the degree of robustness alpha (digest 2a).

Plant ``dx/dt = A x + B u + G h(x)`` with ``h_i' h_i <= alpha_i^2 x' H_i' H_i x``. With
``Y > 0``, ``L`` and ``gamma_i = 1/alpha_i^2``, minimize ``sum gamma_i`` subject to

    [[A Y + Y A' + B L + L' B', G, Y H_1', ..., Y H_N'],
     [G',                      -I, 0,      ..., 0     ],
     [H_1 Y,                    0, -gamma_1 I, ...    ], ...] < 0

and ``K = L Y^-1`` (``u = K x``). Decentralized: ``Y`` and ``L`` block diagonal by subsystem,
so subsystem i's inputs see only subsystem i's states. The LMI is the S-procedure on
``V = x' Y^-1 x``: it certifies stability for every interconnection within the bound.
Optional pole region on ``A + B K`` (with the same ``Y``).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from design.lmi.common import (
    EPS, SOLVED, active_bounds, per_subsystem,
    NominalPlant, Partition, SynthesisCheckError, SynthesisError, SynthesisResult, block_matrix,
    block_symmetric, eig_pairs, failed, max_eig_sym, solve, sym,
)
from design.lmi.regions import PoleRegion, region_constraints, region_residual

METHOD = "static-sf"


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


def robustness_lmi(AclY, Y, G, H, gammas):
    """The 2a/2b-style block matrix for a given ``Acl Y`` (cvxpy or numpy)."""
    q = G.shape[1]
    rows = [[AclY + AclY.T, G] + [Y @ h.T for h in H]]
    rows.append([G.T, -np.eye(q)] + [np.zeros((q, h.shape[0])) for h in H])
    for i, h in enumerate(H):
        row = [h @ Y, np.zeros((h.shape[0], q))]
        for j, hj in enumerate(H):
            row.append(-gammas[i] * np.eye(h.shape[0]) if i == j else np.zeros((h.shape[0], hj.shape[0])))
        rows.append(row)
    return cp.bmat(rows) if isinstance(AclY, cp.Expression) else np.block(rows)


def static_state_feedback(
    A, B, G=None, H=(), partition: Partition | None = None, region: PoleRegion | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
) -> SynthesisResult:
    """Decentralized static state feedback maximizing alpha_i (see the module docstring).

    ``nominal`` (optional): the full coupled plant, for the independent eigenvalue check
    (state feedback: ``A + B K`` with the nominal A and B); a K that does not stabilize it
    is refused. Returns status "optimal", "infeasible" or the solver's.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = A.shape[0], B.shape[1]
    G = np.eye(n) if G is None else np.asarray(G, float)
    H_given = tuple(np.asarray(h, float) for h in H)
    partition = partition or Partition.single(n, m, 0)
    check_shapes(A, B, G, H_given, partition)
    partition.validate(n, m, len([i for g in partition.outputs for i in g]))
    active, H = active_bounds(H_given)

    Y, _ = block_symmetric(partition.states, n, "Y")
    L, _ = block_matrix(partition.inputs, partition.states, m, n, "L")
    gamma = cp.Variable(len(H), name="gamma") if H else None
    AclY = A @ Y + B @ L
    cons = [Y >> EPS * np.eye(n)]
    big = robustness_lmi(AclY, Y, G, H, [gamma[i] for i in range(len(H))] if H else [])
    cons.append(sym(big) << -EPS * np.eye(big.shape[0]))
    if region is not None:
        cons += region_constraints(AclY, Y, region)
    objective = cp.Minimize(cp.sum(gamma)) if H else cp.Minimize(0)
    problem = cp.Problem(objective, cons)
    info = solve(problem, solver, fallback_solver)
    if info.status not in SOLVED:
        return failed(METHOD, "infeasible" if "infeasible" in info.status else info.status, info,
                      f"LMI not solved: {'; '.join(info.attempts)}", partition.count)

    Yv, Lv = sym(Y.value), L.value
    K = Lv @ np.linalg.inv(Yv)
    K[np.abs(K) < 1e-12 * max(1.0, np.abs(K).max())] = 0.0
    gammas = [float(g) for g in gamma.value] if H else []
    return _checked(A, B, G, H, K, Yv, gammas, region, partition, nominal, info, active)


def _checked(A, B, G, H, K, Y, gammas, region, partition, nominal, info, active) -> SynthesisResult:
    """Independent checks in numpy; a failing check raises SynthesisCheckError."""
    Acl = A + B @ K
    eig = np.linalg.eigvals(Acl)
    lmi = max_eig_sym(robustness_lmi(Acl @ Y, Y, G, H, gammas))
    checks = {
        "closed_loop_max_real": float(eig.real.max()),
        "lmi_max_eigenvalue": lmi,
        "lyapunov_min_eigenvalue": float(np.linalg.eigvalsh(Y).min()),
        "structure_respected": bool(_respects(K, partition)),
    }
    if region is not None:
        checks["region_residual"] = region_residual(Acl, Y, region)
        checks["eigenvalues_in_region"] = bool(region.contains(eig).all())
    if nominal is not None:
        eig_nom = np.linalg.eigvals(np.asarray(nominal.A) + np.asarray(nominal.B) @ K)
        checks["nominal_closed_loop_max_real"] = float(eig_nom.real.max())
    problems = []
    if checks["closed_loop_max_real"] >= 0:
        problems.append(f"closed loop has an eigenvalue with real part {checks['closed_loop_max_real']:.3g} >= 0")
    if lmi >= 0:
        problems.append(f"the LMI evaluated with the recovered K has largest eigenvalue {lmi:.3g} >= 0")
    if checks["lyapunov_min_eigenvalue"] <= 0:
        problems.append("Y is not positive definite")
    if not checks["structure_respected"]:
        problems.append("K violates the decentralized structure")
    if region is not None and not checks["eigenvalues_in_region"]:
        problems.append("closed-loop eigenvalues outside the requested region")
    if nominal is not None and checks["nominal_closed_loop_max_real"] >= 0:
        problems.append("K does not stabilize the full (coupled) plant: eigenvalue with "
                        f"real part {checks['nominal_closed_loop_max_real']:.3g}")
    if problems:
        raise SynthesisCheckError(f"{METHOD}: solver result refused: " + "; ".join(problems))
    alpha, gamma_out = per_subsystem(gammas, active, partition.count)
    return SynthesisResult(
        method=METHOD, status="optimal", controller={"K": K}, alpha=alpha,
        gamma=gamma_out, closed_loop_eigenvalues=eig_pairs(Acl),
        iterations=1, solver=info.solver, solve_time_s=info.solve_time_s, checks=checks,
        problem=info.stats,
    )


def _respects(K: np.ndarray, partition: Partition) -> bool:
    allowed = np.zeros(K.shape, dtype=bool)
    for ins, sts in zip(partition.inputs, partition.states):
        allowed[np.ix_(ins, sts)] = True
    return bool(np.all(K[~allowed] == 0.0))
