"""Static state feedback maximizing the degree of robustness alpha (the classic decentralized LMI baseline).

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
    EPS, NominalPlant, Partition, SynthesisResult, accept, block_matrix, block_symmetric, gamma_objective, max_eig_sym, robust_lmi, setup, solved_or_failed, sym,
)
from design.sdp import solve
from design.lmi.regions import PoleRegion, region_constraints, region_residual

METHOD = "static-sf"


def robustness_lmi(AclY, Y, G, H, gammas):
    """The 2a block matrix for a given ``Acl Y`` (cvxpy or numpy)."""
    bmat = cp.bmat if isinstance(AclY, cp.Expression) else np.block
    return robust_lmi(AclY + AclY.T, G, [h @ Y for h in H], H, gammas, bmat)


def static_state_feedback(
    A, B, G=None, H=(), partition: Partition | None = None, region: PoleRegion | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
) -> SynthesisResult:
    """Decentralized static state feedback maximizing alpha_i (see the module docstring).

    ``nominal`` (optional): the full coupled plant, for the independent eigenvalue check
    (state feedback: ``A + B K`` with the nominal A and B); a K that does not stabilize it
    is refused. Returns status "optimal", "infeasible" or the solver's.
    """
    s = setup(A, B, None, G, H, partition)
    n, m = s.n, s.B.shape[1]
    Y, _ = block_symmetric(s.partition.states, n, "Y")
    L, _ = block_matrix(s.partition.inputs, s.partition.states, m, n, "L")
    gamma, gam, objective = gamma_objective(s.H)
    AclY = s.A @ Y + s.B @ L
    big = robustness_lmi(AclY, Y, s.G, s.H, gam)
    cons = [Y >> EPS * np.eye(n), sym(big) << -EPS * np.eye(big.shape[0])]
    if region is not None:
        cons += region_constraints(AclY, Y, region)
    info = solve(cp.Problem(objective, cons), solver, fallback_solver)
    if (unsolved := solved_or_failed(METHOD, info, s)) is not None:
        return unsolved

    Yv = sym(Y.value)
    K = L.value @ np.linalg.inv(Yv)
    K[np.abs(K) < 1e-12 * max(1.0, np.abs(K).max())] = 0.0
    gammas = [float(g) for g in gamma.value] if s.H else []
    return _checked(s, K, Yv, gammas, region, nominal, info)


def _checked(s, K, Y, gammas, region, nominal, info) -> SynthesisResult:
    """Independent checks in numpy; a failing check raises SynthesisCheckError."""
    Acl = s.A + s.B @ K
    eig = np.linalg.eigvals(Acl)
    checks = {
        "closed_loop_max_real": float(eig.real.max()),
        "lmi_max_eigenvalue": max_eig_sym(robustness_lmi(Acl @ Y, Y, s.G, s.H, gammas)),
        "lyapunov_min_eigenvalue": float(np.linalg.eigvalsh(Y).min()),
        "structure_respected": bool(_respects(K, s.partition)),
    }
    problems = []
    if region is not None:
        checks["region_residual"] = region_residual(Acl, Y, region)
        checks["eigenvalues_in_region"] = bool(region.contains(eig).all())
        if not checks["eigenvalues_in_region"]:
            problems.append("closed-loop eigenvalues outside the requested region")
    if nominal is not None:
        eig_nom = np.linalg.eigvals(np.asarray(nominal.A) + np.asarray(nominal.B) @ K)
        checks["nominal_closed_loop_max_real"] = float(eig_nom.real.max())
    if checks["lyapunov_min_eigenvalue"] <= 0:
        problems.append("Y is not positive definite")
    if not checks["structure_respected"]:
        problems.append("K violates the decentralized structure")
    return accept(METHOD, {"K": K}, Acl, gammas, s, info, checks, problems)


def _respects(K: np.ndarray, partition: Partition) -> bool:
    allowed = np.zeros(K.shape, dtype=bool)
    for ins, sts in zip(partition.inputs, partition.states):
        allowed[np.ix_(ins, sts)] = True
    return bool(np.all(K[~allowed] == 0.0))
