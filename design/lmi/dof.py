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
    EPS, SOLVED, active_bounds, per_subsystem,
    NominalPlant, Partition, SynthesisCheckError, closed_loop_matrix, nominal_max_real, SynthesisResult, block_matrix, block_symmetric,
    eig_pairs, failed, max_eig_sym, solve, sym,
)
from design.lmi.regions import PoleRegion, region_constraints, region_residual
from design.lmi.static_sf import check_shapes

METHOD = "dof"


def _lmi(A, B, C, G, H, v, gammas, bmat):
    n, q = A.shape[0], G.shape[1]
    Z = np.zeros
    M = bmat([[A @ v["X"] + B @ v["Chat"], A + B @ v["Dhat"] @ C], [v["Ahat"], v["Y"] @ A + v["Bhat"] @ C]])
    GG = bmat([[G], [v["Y"] @ G]])
    rows = [[M + M.T, GG] + [bmat([[v["X"] @ h.T], [h.T]]) for h in H]]
    rows.append([GG.T, -np.eye(q)] + [Z((q, h.shape[0])) for h in H])
    for i, h in enumerate(H):
        row = [bmat([[h @ v["X"], h]]), Z((h.shape[0], q))]
        row += [-gammas[i] * np.eye(h.shape[0]) if i == j else Z((h.shape[0], hj.shape[0])) for j, hj in enumerate(H)]
        rows.append(row)
    P = bmat([[v["X"], np.eye(n)], [np.eye(n), v["Y"]]])
    return bmat(rows), M, P


def dynamic_output_feedback(
    A, B, C, G=None, H=(), partition: Partition | None = None, region: PoleRegion | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
) -> SynthesisResult:
    """Decentralized full-order dynamic output feedback maximizing alpha_i.

    ``nominal``: the full plant (coupled A, B, C and feedthrough D) for the independent
    closed-loop check; a controller that does not stabilize it is refused.
    """
    A, B, C = (np.asarray(M, float) for M in (A, B, C))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    G = np.eye(n) if G is None else np.asarray(G, float)
    H_given = tuple(np.asarray(h, float) for h in H)
    partition = partition or Partition.single(n, m, p)
    check_shapes(A, B, G, H_given, partition, C=C)
    partition.validate(n, m, p)
    active, H = active_bounds(H_given)

    st, ins, outs = partition.states, partition.inputs, partition.outputs
    v = {}
    v["X"], _ = block_symmetric(st, n, "X")
    v["Y"], _ = block_symmetric(st, n, "Y")
    v["Ahat"], _ = block_matrix(st, st, n, n, "Ah")
    v["Bhat"], _ = block_matrix(st, outs, n, p, "Bh")
    v["Chat"], _ = block_matrix(ins, st, m, n, "Ch")
    v["Dhat"], _ = block_matrix(ins, outs, m, p, "Dh")
    gamma = cp.Variable(len(H), name="gamma") if H else None
    big, M, P = _lmi(A, B, C, G, H, v, [gamma[i] for i in range(len(H))], cp.bmat)
    cons = [sym(big) << -EPS * np.eye(big.shape[0]), sym(P) >> EPS * np.eye(2 * n)]
    if region is not None:
        cons += region_constraints(M, P, region)
    problem = cp.Problem(cp.Minimize(cp.sum(gamma)) if H else cp.Minimize(0), cons)
    info = solve(problem, solver, fallback_solver)
    if info.status not in SOLVED:
        return failed(METHOD, "infeasible" if "infeasible" in info.status else info.status, info,
                      f"LMI not solved: {'; '.join(info.attempts)}", partition.count)
    val = {k: np.asarray(x.value) for k, x in v.items()}
    val["X"], val["Y"] = sym(val["X"]), sym(val["Y"])
    gammas = [float(g) for g in gamma.value] if H else []
    ctrl, NM = recover(A, B, C, val, partition)
    return _checked(A, B, C, G, H, ctrl, NM, val, gammas, region, partition, nominal, info, active)


def recover(A, B, C, val, partition: Partition):
    """Controller matrices from the LMI variables, subsystem by subsystem (Theorem 2.2)."""
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Ak, Bk, Ck, Dk = np.zeros((n, n)), np.zeros((n, p)), np.zeros((m, n)), np.zeros((m, p))
    N, M = np.zeros((n, n)), np.zeros((n, n))
    for st, ins, ou in zip(partition.states, partition.inputs, partition.outputs):
        s = np.ix_(st, st)
        X, Y = val["X"][s], val["Y"][s]
        Ai, Bi, Ci = A[s], B[np.ix_(st, ins)], C[np.ix_(ou, st)]
        U, S, Vt = np.linalg.svd(np.eye(len(st)) - Y @ X)
        N1, M1 = U * np.sqrt(S), Vt.T * np.sqrt(S)
        Ahat, Bhat = val["Ahat"][s], val["Bhat"][np.ix_(st, ou)]
        Chat, Dhat = val["Chat"][np.ix_(ins, st)], val["Dhat"][np.ix_(ins, ou)]
        dk = Dhat
        ck = (Chat - dk @ Ci @ X) @ np.linalg.inv(M1.T)
        bk = np.linalg.solve(N1, Bhat - Y @ Bi @ dk)
        ak = np.linalg.solve(N1, Ahat - Y @ Ai @ X - Y @ Bi @ Chat - N1 @ bk @ Ci @ X) @ np.linalg.inv(M1.T)
        Ak[s], Bk[np.ix_(st, ou)], Ck[np.ix_(ins, st)], Dk[np.ix_(ins, ou)] = ak, bk, ck, dk
        N[s], M[s] = N1, M1
    return {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}, (N, M)


def _checked(A, B, C, G, H, ctrl, NM, val, gammas, region, partition, nominal, info, active) -> SynthesisResult:
    N, M = NM
    X, Y = val["X"], val["Y"]
    Acl = closed_loop_matrix(A, B, C, ctrl)
    eig = np.linalg.eigvals(Acl)
    # The LMI rebuilt from the recovered controller by the forward change of variables.
    rec = {"X": X, "Y": Y, "Dhat": ctrl["Dk"], "Chat": ctrl["Ck"] @ M.T + ctrl["Dk"] @ C @ X,
           "Bhat": N @ ctrl["Bk"] + Y @ B @ ctrl["Dk"]}
    rec["Ahat"] = (N @ ctrl["Ak"] @ M.T + N @ ctrl["Bk"] @ C @ X + Y @ B @ ctrl["Ck"] @ M.T
                   + Y @ (A + B @ ctrl["Dk"] @ C) @ X)
    big, Mm, P = _lmi(A, B, C, G, H, rec, gammas, np.block)
    lmi = max_eig_sym(big)
    checks = {"closed_loop_max_real": float(eig.real.max()), "lmi_max_eigenvalue": lmi}
    if region is not None:
        checks["region_residual"] = region_residual(Mm @ np.linalg.inv(P), P, region)
        checks["eigenvalues_in_region"] = bool(region.contains(eig).all())
    if nominal is not None:
        checks["nominal_closed_loop_max_real"] = nominal_max_real(nominal, ctrl)
    problems = []
    if checks["closed_loop_max_real"] >= 0:
        problems.append(f"closed loop has an eigenvalue with real part {checks['closed_loop_max_real']:.3g} >= 0")
    if lmi >= 1e-6:
        problems.append(f"the LMI rebuilt from the recovered controller has largest eigenvalue {lmi:.3g}")
    if region is not None and not checks["eigenvalues_in_region"]:
        problems.append("closed-loop eigenvalues outside the requested region")
    if nominal is not None and checks["nominal_closed_loop_max_real"] >= 0:
        problems.append("the controller does not stabilize the full (coupled) plant: eigenvalue with "
                        f"real part {checks['nominal_closed_loop_max_real']:.3g}")
    if problems:
        raise SynthesisCheckError(f"{METHOD}: solver result refused: " + "; ".join(problems))
    alpha, gamma_out = per_subsystem(gammas, active, partition.count)
    return SynthesisResult(
        method=METHOD, status="optimal", controller=ctrl, alpha=alpha,
        gamma=gamma_out, closed_loop_eigenvalues=eig_pairs(Acl),
        iterations=1, solver=info.solver, solve_time_s=info.solve_time_s, checks=checks,
        problem=info.stats,
    )
