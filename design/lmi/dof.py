"""Decentralized dynamic output feedback (thesis Theorems 2.2 and 2.3, digest 2b).

Controller ``xk' = Ak xk + Bk y``, ``u = Ck xk + Dk y`` of the plant's order, per subsystem.
With ``X1, Y1`` symmetric and ``Ahat, Bhat, Chat, Dhat`` free, all block diagonal by subsystem
(Theorem 2.3: the Lyapunov matrix is block diagonal, one block per subsystem)::

    [[X1, I], [I, Y1]] > 0
    [[F11, F12, G,    X1 H_i'],
     [*,   F22, Y1 G, H_i'   ],
     [*,   *,   -I,   0      ],
     [*,   *,   *,    -gamma_i I]] < 0
    F11 = A X1 + X1 A' + B Chat + (B Chat)'
    F12 = A + Ahat' + B Dhat C
    F22 = Y1 A + Bhat C + A' Y1 + C' Bhat'

which is ``He(M)`` with ``M = [[A X1 + B Chat, A + B Dhat C], [Ahat, Y1 A + Bhat C]]``, the
closed-loop matrix under the congruence ``Pi_1``; a pole region acts on ``M`` with
``P = [[X1, I], [I, Y1]]``. Recovery, one subsystem at a time: ``N1 M1' = I - Y1 X1`` by SVD,
``Dk = Dhat``, ``Ck = (Chat - Dk C X1) M1'^-1``, ``Bk = N1^-1 (Bhat - Y1 B Dk)``,
``Ak = N1^-1 (Ahat - Y1 A X1 - Y1 B Chat - N1 Bk C X1) M1'^-1``.
The plant must be strictly proper (``D = 0``); a small feedthrough is neglected by the
synthesis and included exactly in the closed-loop eigenvalue check.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from design.lmi.common import (
    EPS, NominalPlant, Partition, SynthesisResult, accept, block_matrix, block_symmetric,
    closed_loop_matrix, gamma_objective, max_eig_sym, nominal_max_real, robust_lmi, setup, solve,
    solved_or_failed, sym,
)
from design.lmi.regions import PoleRegion, region_constraints, region_residual

METHOD = "dof"


def _lmi(A, B, C, G, H, v, gammas, bmat):
    n = A.shape[0]
    M = bmat([[A @ v["X"] + B @ v["Chat"], A + B @ v["Dhat"] @ C], [v["Ahat"], v["Y"] @ A + v["Bhat"] @ C]])
    GG = bmat([[G], [v["Y"] @ G]])
    big = robust_lmi(M + M.T, GG, [bmat([[h @ v["X"], h]]) for h in H], H, gammas, bmat)
    P = bmat([[v["X"], np.eye(n)], [np.eye(n), v["Y"]]])
    return big, M, P


def dynamic_output_feedback(
    A, B, C, G=None, H=(), partition: Partition | None = None, region: PoleRegion | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
) -> SynthesisResult:
    """Decentralized full-order dynamic output feedback maximizing alpha_i.

    ``nominal``: the full plant (coupled A, B, C and feedthrough D) for the independent
    closed-loop check; a controller that does not stabilize it is refused.
    """
    s = setup(A, B, C, G, H, partition)
    n, m, p = s.n, s.B.shape[1], s.C.shape[0]
    st, ins, outs = s.partition.states, s.partition.inputs, s.partition.outputs
    v = {}
    v["X"], _ = block_symmetric(st, n, "X")
    v["Y"], _ = block_symmetric(st, n, "Y")
    v["Ahat"], _ = block_matrix(st, st, n, n, "Ah")
    v["Bhat"], _ = block_matrix(st, outs, n, p, "Bh")
    v["Chat"], _ = block_matrix(ins, st, m, n, "Ch")
    v["Dhat"], _ = block_matrix(ins, outs, m, p, "Dh")
    gamma, gam, objective = gamma_objective(s.H)
    big, M, P = _lmi(s.A, s.B, s.C, s.G, s.H, v, gam, cp.bmat)
    cons = [sym(big) << -EPS * np.eye(big.shape[0]), sym(P) >> EPS * np.eye(2 * n)]
    if region is not None:
        cons += region_constraints(M, P, region)
    info = solve(cp.Problem(objective, cons), solver, fallback_solver)
    if (unsolved := solved_or_failed(METHOD, info, s)) is not None:
        return unsolved
    val = {k: np.asarray(x.value) for k, x in v.items()}
    val["X"], val["Y"] = sym(val["X"]), sym(val["Y"])
    gammas = [float(g) for g in gamma.value] if s.H else []
    ctrl, NM = recover(s.A, s.B, s.C, val, s.partition)
    return _checked(s, ctrl, NM, val, gammas, region, nominal, info)


def recover_block(A, B, C, X, Y, Ahat, Bhat, Chat, Dhat):
    """Theorem 2.2's recovery for one subsystem: ``N1 M1' = I - Y X`` by SVD, then
    ``Dk = Dhat``, ``Ck = (Chat - Dk C X) M1'^-1``, ``Bk = N1^-1 (Bhat - Y B Dk)``,
    ``Ak = N1^-1 (Ahat - Y A X - Y B Chat - N1 Bk C X) M1'^-1``; returns (Ak, Bk, Ck, Dk, N1, M1)."""
    U, S, Vt = np.linalg.svd(np.eye(X.shape[0]) - Y @ X)
    N1, M1 = U * np.sqrt(S), Vt.T * np.sqrt(S)
    M1t_inv = np.linalg.inv(M1.T)
    dk = Dhat
    ck = (Chat - dk @ C @ X) @ M1t_inv
    bk = np.linalg.solve(N1, Bhat - Y @ B @ dk)
    ak = np.linalg.solve(N1, Ahat - Y @ A @ X - Y @ B @ Chat - N1 @ bk @ C @ X) @ M1t_inv
    return ak, bk, ck, dk, N1, M1


def forward_variables(A, B, C, ctrl, X, Y, N, M) -> dict:
    """The change of variables applied to a controller (the inverse of the recovery), so the
    LMI can be rebuilt from recovered matrices rather than from the solver's values."""
    Ak, Bk, Ck, Dk = (ctrl[k] for k in ("Ak", "Bk", "Ck", "Dk"))
    return {
        "X": X, "Y": Y, "Dhat": Dk, "Chat": Ck @ M.T + Dk @ C @ X, "Bhat": N @ Bk + Y @ B @ Dk,
        "Ahat": N @ Ak @ M.T + N @ Bk @ C @ X + Y @ B @ Ck @ M.T + Y @ (A + B @ Dk @ C) @ X,
    }


def recover(A, B, C, val, partition: Partition):
    """Controller matrices from the LMI variables, subsystem by subsystem (Theorem 2.2)."""
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Ak, Bk, Ck, Dk = np.zeros((n, n)), np.zeros((n, p)), np.zeros((m, n)), np.zeros((m, p))
    N, M = np.zeros((n, n)), np.zeros((n, n))
    for st, ins, ou in zip(partition.states, partition.inputs, partition.outputs):
        s, si, so, io = np.ix_(st, st), np.ix_(st, ins), np.ix_(st, ou), np.ix_(ins, ou)
        ak, bk, ck, dk, N1, M1 = recover_block(
            A[s], B[si], C[np.ix_(ou, st)], val["X"][s], val["Y"][s],
            val["Ahat"][s], val["Bhat"][so], val["Chat"][np.ix_(ins, st)], val["Dhat"][io])
        Ak[s], Bk[so], Ck[np.ix_(ins, st)], Dk[io] = ak, bk, ck, dk
        N[s], M[s] = N1, M1
    return {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}, (N, M)


def _checked(s, ctrl, NM, val, gammas, region, nominal, info) -> SynthesisResult:
    Acl = closed_loop_matrix(s.A, s.B, s.C, ctrl)
    eig = np.linalg.eigvals(Acl)
    rec = forward_variables(s.A, s.B, s.C, ctrl, val["X"], val["Y"], *NM)
    big, Mm, P = _lmi(s.A, s.B, s.C, s.G, s.H, rec, gammas, np.block)
    checks = {"closed_loop_max_real": float(eig.real.max()), "lmi_max_eigenvalue": max_eig_sym(big)}
    problems = []
    if region is not None:
        checks["region_residual"] = region_residual(Mm @ np.linalg.inv(P), P, region)
        checks["eigenvalues_in_region"] = bool(region.contains(eig).all())
        if not checks["eigenvalues_in_region"]:
            problems.append("closed-loop eigenvalues outside the requested region")
    if nominal is not None:
        checks["nominal_closed_loop_max_real"] = nominal_max_real(nominal, ctrl)
    return accept(METHOD, ctrl, Acl, gammas, s, info, checks, problems)
