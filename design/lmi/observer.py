"""Decentralized observer-based control with a dynamic observer correction (thesis Theorem 2.1).

Per subsystem i, with the decoupled model ``(A_ii, B_i, C_i)`` and ``e = x - xhat``::

    xhat' = A xhat + B u + uhat          u    = K xhat
    xobv' = Aobv xobv + Bobv C e         uhat = Cobv xobv + Dobv C e

so the closed loop in ``xi = (xhat, e, xobv)`` is block upper triangular apart from the
interconnection, which enters the error equation ``e' = A e - uhat + G h(x)`` and is bounded
on the true state ``x = xhat + e``. Lyapunov ``P = diag(R1^-1, P_o)`` with ``P_o`` coupling
``(e, xobv)``; the congruence ``diag(R1, Pi_1)`` and the change of variables of Theorem 2.2
(``X``, ``Y``, ``Ahat``, ``Bhat``, ``Chat``, ``Dhat`` for the error subsystem, whose "input
matrix" is ``-I``; ``L = K R1`` for the controller) make every condition an LMI:

    [[He(A R1 + B L),  [Chat, Dhat C],                 0,       R1 H_i'     ],
     [*,               He([[A X - Chat, A - Dhat C],
                            [Ahat,      Y A + Bhat C]]),  [G; Y G], [X H_i'; H_i']],
     [*,               *,                              -I,      0           ],
     [*,               *,                               *,      -gamma_i I  ]] < 0

Pole regions act on the whole transformed closed-loop matrix with ``P = diag(R1, [[X, I],
[I, Y]])``, block-scaled (see design.lmi.regions): decay ``a_c`` on the controller block and
``a_o`` on the two observer blocks, disc radii ``w_c`` and ``w_o`` likewise, the sector at the
smaller half-angle. With the digest's regions this reproduces the thesis's pendulum result
(alpha 0.581, K = [-30.60, -9.23]); placing the regions on the diagonal blocks alone, which the
triangular structure also allows, is less conservative (see docs/lmi.md).

Every decentralized variable is block diagonal by subsystem, and the controller is recovered
block by block (identical subsystems give repeated singular values, so one SVD of the whole
``I - Y X`` could mix blocks).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from design.lmi.common import (
    EPS, SOLVED, active_bounds, per_subsystem,
    NominalPlant, Partition, SynthesisCheckError, closed_loop_matrix, nominal_max_real, SynthesisError, SynthesisResult, block_matrix,
    block_symmetric, eig_pairs, failed, max_eig_sym, solve, sym,
)
from design.lmi.regions import PoleRegion, region_constraints, region_residual
from design.lmi.static_sf import check_shapes

METHOD = "observer"


def _lmi_blocks(A, B, C, G, H, v, gammas, bmat):
    """The Theorem 2.1 matrices from variables ``v`` (cvxpy or numpy), assembled with ``bmat``."""
    n, q = A.shape[0], G.shape[1]
    Z = np.zeros
    M11 = A @ v["R1"] + B @ v["L"]
    M12 = bmat([[v["Chat"], v["Dhat"] @ C]])
    Mo = bmat([[A @ v["X"] - v["Chat"], A - v["Dhat"] @ C], [v["Ahat"], v["Y"] @ A + v["Bhat"] @ C]])
    Mfull = bmat([[M11, M12], [Z((2 * n, n)), Mo]])
    Gt = bmat([[Z((n, q))], [G], [v["Y"] @ G]])
    rows = [[Mfull + Mfull.T, Gt] + [bmat([[v["R1"] @ h.T], [v["X"] @ h.T], [h.T]]) for h in H]]
    rows.append([Gt.T, -np.eye(q)] + [Z((q, h.shape[0])) for h in H])
    for i, h in enumerate(H):
        row = [bmat([[h @ v["R1"], h @ v["X"], h]]), Z((h.shape[0], q))]
        row += [-gammas[i] * np.eye(h.shape[0]) if i == j else Z((h.shape[0], hj.shape[0])) for j, hj in enumerate(H)]
        rows.append(row)
    Po = bmat([[v["X"], np.eye(n)], [np.eye(n), v["Y"]]])
    Pfull = bmat([[v["R1"], Z((n, 2 * n))], [Z((2 * n, n)), Po]])
    return bmat(rows), Mfull, Pfull, Po


def observer_based(
    A, B, C, G=None, H=(), partition: Partition | None = None,
    controller_region: PoleRegion | None = None, observer_region: PoleRegion | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
) -> SynthesisResult:
    """Theorem 2.1 synthesis; returns K, the observer matrices and the combined controller.

    The combined controller per subsystem has states ``(xhat_i, xobv_i)``, input ``y_i`` and
    output ``u_i`` (``Ak, Bk, Ck, Dk`` in the result, continuous time).
    """
    A, B, C = (np.asarray(M, float) for M in (A, B, C))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    G = np.eye(n) if G is None else np.asarray(G, float)
    H_given = tuple(np.asarray(h, float) for h in H)
    partition = partition or Partition.single(n, m, p)
    check_shapes(A, B, G, H_given, partition, C=C)
    partition.validate(n, m, p)
    active, H = active_bounds(H_given)
    _require_decoupled(A, B, C, partition)

    st, ins, outs = partition.states, partition.inputs, partition.outputs
    v = {}
    v["R1"], _ = block_symmetric(st, n, "R")
    v["X"], _ = block_symmetric(st, n, "X")
    v["Y"], _ = block_symmetric(st, n, "Yo")
    v["L"], _ = block_matrix(ins, st, m, n, "L")
    v["Ahat"], _ = block_matrix(st, st, n, n, "Ah")
    v["Bhat"], _ = block_matrix(st, outs, n, p, "Bh")
    v["Chat"], _ = block_matrix(st, st, n, n, "Ch")
    v["Dhat"], _ = block_matrix(st, outs, n, p, "Dh")
    gamma = cp.Variable(len(H), name="gamma") if H else None
    gam = [gamma[i] for i in range(len(H))]
    big, Mfull, Pfull, Po = _lmi_blocks(A, B, C, G, H, v, gam, cp.bmat)
    cons = [sym(big) << -EPS * np.eye(big.shape[0]), v["R1"] >> EPS * np.eye(n), sym(Po) >> EPS * np.eye(2 * n)]
    blocks = _region_blocks(n, controller_region, observer_region)
    if blocks:
        cons += region_constraints(Mfull, Pfull, blocks)
    problem = cp.Problem(cp.Minimize(cp.sum(gamma)) if H else cp.Minimize(0), cons)
    info = solve(problem, solver, fallback_solver)
    if info.status not in SOLVED:
        return failed(METHOD, "infeasible" if "infeasible" in info.status else info.status, info,
                      f"LMI not solved: {'; '.join(info.attempts)}", partition.count)

    val = {k: np.asarray(x.value) for k, x in v.items()}
    for k in ("R1", "X", "Y"):
        val[k] = sym(val[k])
    gammas = [float(g) for g in gamma.value] if H else []
    K = val["L"] @ np.linalg.inv(val["R1"])
    obs = _recover_observer(A, C, val, partition)
    ctrl = _combined_controller(A, B, C, K, obs, partition)
    return _checked(A, B, C, G, H, K, obs, ctrl, val, gammas, blocks, partition, nominal, info, active)


def _require_decoupled(A, B, C, partition: Partition) -> None:
    # A decentralized observer runs subsystem i's own model; the plant's A, B, C must be
    # the decoupled (block-diagonal) part, with the coupling in G h(x).
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    mask_a = np.zeros((n, n), bool)
    mask_b = np.zeros((n, m), bool)
    mask_c = np.zeros((p, n), bool)
    for s, i, o in zip(partition.states, partition.inputs, partition.outputs):
        mask_a[np.ix_(s, s)] = True
        mask_b[np.ix_(s, i)] = True
        mask_c[np.ix_(o, s)] = True
    for name, M, mask in (("A", A, mask_a), ("B", B, mask_b), ("C", C, mask_c)):
        if np.any(M[~mask] != 0):
            raise SynthesisError(
                f"{name}: has entries coupling subsystems; for observer-based design give the "
                "decoupled part in A, B, C and the coupling through G and H"
            )


def _recover_observer(A, C, val, partition: Partition) -> dict:
    """Aobv, Bobv, Cobv, Dobv by the Theorem 2.2 recovery, with B = -I, one subsystem at a time."""
    n, p = A.shape[0], C.shape[0]
    out = {"Aobv": np.zeros((n, n)), "Bobv": np.zeros((n, p)), "Cobv": np.zeros((n, n)), "Dobv": np.zeros((n, p)),
           "N": np.zeros((n, n)), "M": np.zeros((n, n))}
    for st, ou in zip(partition.states, partition.outputs):
        s, o = np.ix_(st, st), np.ix_(st, ou)
        X, Y = val["X"][s], val["Y"][s]
        Ai, Ci = A[s], C[np.ix_(ou, st)]
        Be = -np.eye(len(st))
        U, S, Vt = np.linalg.svd(np.eye(len(st)) - Y @ X)
        N1, M1 = U * np.sqrt(S), Vt.T * np.sqrt(S)
        Dk = val["Dhat"][o]
        Ck = (val["Chat"][s] - Dk @ Ci @ X) @ np.linalg.inv(M1.T)
        Bk = np.linalg.solve(N1, val["Bhat"][o] - Y @ Be @ Dk)
        Ak = np.linalg.solve(N1, val["Ahat"][s] - Y @ Ai @ X - Y @ Be @ val["Chat"][s] - N1 @ Bk @ Ci @ X) @ np.linalg.inv(M1.T)
        out["Aobv"][s], out["Bobv"][o], out["Cobv"][s], out["Dobv"][o] = Ak, Bk, Ck, Dk
        out["N"][s], out["M"][s] = N1, M1
    return out


def _combined_controller(A, B, C, K, obs, partition: Partition) -> dict:
    """The output-feedback controller y -> u, states (xhat, xobv) per subsystem, stacked."""
    m, p = B.shape[1], C.shape[0]
    blocks = []
    for st, ins, ou in zip(partition.states, partition.inputs, partition.outputs):
        s = np.ix_(st, st)
        Ai, Bi, Ci, Ki = A[s], B[np.ix_(st, ins)], C[np.ix_(ou, st)], K[np.ix_(ins, st)]
        Dob, Cob, Bob, Aob = obs["Dobv"][np.ix_(st, ou)], obs["Cobv"][s], obs["Bobv"][np.ix_(st, ou)], obs["Aobv"][s]
        Ak = np.block([[Ai + Bi @ Ki - Dob @ Ci, Cob], [-Bob @ Ci, Aob]])
        Bk = np.vstack((Dob, Bob))
        Ck = np.hstack((Ki, np.zeros((len(ins), len(st)))))
        blocks.append((Ak, Bk, Ck, st, ins, ou))
    nk = sum(b[0].shape[0] for b in blocks)
    Ak, Bk, Ck, Dk = np.zeros((nk, nk)), np.zeros((nk, p)), np.zeros((m, nk)), np.zeros((m, p))
    row = 0
    for a, b, c, st, ins, ou in blocks:
        k = a.shape[0]
        Ak[row:row + k, row:row + k] = a
        Bk[row:row + k, list(ou)] = b
        Ck[list(ins), row:row + k] = c
        row += k
    return {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}


def _region_blocks(n, controller_region, observer_region):
    if controller_region is None and observer_region is None:
        return []
    c = controller_region or PoleRegion()
    o = observer_region or PoleRegion()
    if (c.w_nmax is None) != (o.w_nmax is None):
        raise SynthesisError("regions: give w_nmax for both the controller and the observer, or for neither")
    return [(n, c), (2 * n, o)]


def _checked(A, B, C, G, H, K, obs, ctrl, val, gammas, blocks, partition, nominal, info, active) -> SynthesisResult:
    n = A.shape[0]
    # Independent check 1: the closed loop of the plant with the recovered output-feedback
    # controller, built from scratch (states x, xk).
    Acl = closed_loop_matrix(A, B, C, ctrl)
    eig = np.linalg.eigvals(Acl)
    # Independent check 2: the Theorem 2.1 LMI rebuilt in numpy from the recovered matrices
    # by the forward change of variables (not from the solver's Ahat... values).
    rec = dict(val)
    N, M = obs["N"], obs["M"]
    X, Y = val["X"], val["Y"]
    Be = -np.eye(n)
    rec["L"] = K @ val["R1"]
    rec["Dhat"] = obs["Dobv"]
    rec["Chat"] = obs["Cobv"] @ M.T + obs["Dobv"] @ C @ X
    rec["Bhat"] = N @ obs["Bobv"] + Y @ Be @ obs["Dobv"]
    rec["Ahat"] = (N @ obs["Aobv"] @ M.T + N @ obs["Bobv"] @ C @ X + Y @ Be @ obs["Cobv"] @ M.T
                   + Y @ (A + Be @ obs["Dobv"] @ C) @ X)
    big, Mfull, Pfull, _ = _lmi_blocks(A, B, C, G, H, rec, gammas, np.block)
    lmi = max_eig_sym(big)
    checks = {
        "closed_loop_max_real": float(eig.real.max()),
        "lmi_max_eigenvalue": lmi,
        "controller_max_real": float(np.linalg.eigvals(A + B @ K).real.max()),
        "observer_error_max_real": float(np.linalg.eigvals(
            np.block([[A - obs["Dobv"] @ C, -obs["Cobv"]], [obs["Bobv"] @ C, obs["Aobv"]]])).real.max()),
    }
    if blocks:
        # Mfull = T' P Acl_xi T with T = diag(R1, Pi_1), i.e. Acl_xi similar to Mfull Pfull^-1.
        checks["region_residual"] = region_residual(Mfull @ np.linalg.inv(Pfull), Pfull, blocks)
        ctrl_eig = np.linalg.eigvals(A + B @ K)
        obs_eig = np.linalg.eigvals(np.block([[A - obs["Dobv"] @ C, -obs["Cobv"]], [obs["Bobv"] @ C, obs["Aobv"]]]))
        checks["controller_eigenvalues_in_region"] = bool(blocks[0][1].contains(ctrl_eig).all())
        checks["observer_eigenvalues_in_region"] = bool(blocks[1][1].contains(obs_eig).all())
    if nominal is not None:
        checks["nominal_closed_loop_max_real"] = nominal_max_real(nominal, ctrl)
    problems = []
    if checks["closed_loop_max_real"] >= 0:
        problems.append(f"closed loop has an eigenvalue with real part {checks['closed_loop_max_real']:.3g} >= 0")
    if lmi >= 1e-6:
        problems.append(f"the LMI rebuilt from the recovered controller has largest eigenvalue {lmi:.3g}")
    if blocks and not (checks["controller_eigenvalues_in_region"] and checks["observer_eigenvalues_in_region"]):
        problems.append("eigenvalues outside the requested regions")
    if nominal is not None and checks["nominal_closed_loop_max_real"] >= 0:
        problems.append("the controller does not stabilize the full (coupled) plant: eigenvalue with "
                        f"real part {checks['nominal_closed_loop_max_real']:.3g}")
    if problems:
        raise SynthesisCheckError(f"{METHOD}: solver result refused: " + "; ".join(problems))
    alpha, gamma_out = per_subsystem(gammas, active, partition.count)
    controller = {"K": K, **{k: obs[k] for k in ("Aobv", "Bobv", "Cobv", "Dobv")}, **ctrl}
    return SynthesisResult(
        method=METHOD, status="optimal", controller=controller, alpha=alpha,
        gamma=gamma_out, closed_loop_eigenvalues=eig_pairs(Acl),
        iterations=1, solver=info.solver, solve_time_s=info.solve_time_s, checks=checks,
        problem=info.stats,
    )

