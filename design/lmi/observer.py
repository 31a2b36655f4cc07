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
smaller half-angle. With the thesis's regions this reproduces the thesis's pendulum result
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
    EPS, NominalPlant, Partition, SynthesisError, SynthesisResult, accept, block_matrix, block_symmetric, closed_loop_matrix, gamma_objective, max_eig_sym, nominal_max_real, robust_lmi, setup, solved_or_failed, sym,
)
from design.sdp import solve
from design.lmi.dof import forward_variables, recover
from design.lmi.regions import PoleRegion, region_constraints, region_residual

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
    # The bound acts on the true state x = xhat + e, hence [H R1, H X, H].
    big = robust_lmi(Mfull + Mfull.T, Gt, [bmat([[h @ v["R1"], h @ v["X"], h]]) for h in H], H, gammas, bmat)
    Po = bmat([[v["X"], np.eye(n)], [np.eye(n), v["Y"]]])
    Pfull = bmat([[v["R1"], Z((n, 2 * n))], [Z((2 * n, n)), Po]])
    return big, Mfull, Pfull, Po


def observer_based(
    A, B, C, G=None, H=(), partition: Partition | None = None,
    controller_region: PoleRegion | None = None, observer_region: PoleRegion | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
) -> SynthesisResult:
    """Theorem 2.1 synthesis; returns K, the observer matrices and the combined controller.

    The combined controller per subsystem has states ``(xhat_i, xobv_i)``, input ``y_i`` and
    output ``u_i`` (``Ak, Bk, Ck, Dk`` in the result, continuous time).
    """
    s = setup(A, B, C, G, H, partition)
    _require_decoupled(s.A, s.B, s.C, s.partition)
    n, m, p = s.n, s.B.shape[1], s.C.shape[0]
    st, ins, outs = s.partition.states, s.partition.inputs, s.partition.outputs
    v = {}
    v["R1"], _ = block_symmetric(st, n, "R")
    v["X"], _ = block_symmetric(st, n, "X")
    v["Y"], _ = block_symmetric(st, n, "Yo")
    v["L"], _ = block_matrix(ins, st, m, n, "L")
    v["Ahat"], _ = block_matrix(st, st, n, n, "Ah")
    v["Bhat"], _ = block_matrix(st, outs, n, p, "Bh")
    v["Chat"], _ = block_matrix(st, st, n, n, "Ch")
    v["Dhat"], _ = block_matrix(st, outs, n, p, "Dh")
    gamma, gam, objective = gamma_objective(s.H)
    big, Mfull, Pfull, Po = _lmi_blocks(s.A, s.B, s.C, s.G, s.H, v, gam, cp.bmat)
    cons = [sym(big) << -EPS * np.eye(big.shape[0]), v["R1"] >> EPS * np.eye(n), sym(Po) >> EPS * np.eye(2 * n)]
    blocks = _region_blocks(n, controller_region, observer_region)
    if blocks:
        cons += region_constraints(Mfull, Pfull, blocks)
    info = solve(cp.Problem(objective, cons), solver, fallback_solver)
    if (unsolved := solved_or_failed(METHOD, info, s)) is not None:
        return unsolved

    val = {k: np.asarray(x.value) for k, x in v.items()}
    for k in ("R1", "X", "Y"):
        val[k] = sym(val[k])
    gammas = [float(g) for g in gamma.value] if s.H else []
    K = val["L"] @ np.linalg.inv(val["R1"])
    # The error subsystem is a dynamic-output-feedback problem with input matrix -I: Theorem
    # 2.2's recovery applies as is, each subsystem's "inputs" being its own states.
    error_partition = Partition(st, st, outs)
    obs, NM = recover(s.A, -np.eye(n), s.C, val, error_partition)
    ctrl = _combined_controller(s.A, s.B, s.C, K, obs, s.partition)
    return _checked(s, K, obs, NM, ctrl, val, gammas, blocks, nominal, info)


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


def _combined_controller(A, B, C, K, obs, partition: Partition) -> dict:
    """The output-feedback controller y -> u, states (xhat, xobv) per subsystem, stacked."""
    m, p = B.shape[1], C.shape[0]
    blocks = []
    for st, ins, ou in zip(partition.states, partition.inputs, partition.outputs):
        s = np.ix_(st, st)
        Ai, Bi, Ci, Ki = A[s], B[np.ix_(st, ins)], C[np.ix_(ou, st)], K[np.ix_(ins, st)]
        Dob, Cob, Bob, Aob = obs["Dk"][np.ix_(st, ou)], obs["Ck"][s], obs["Bk"][np.ix_(st, ou)], obs["Ak"][s]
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


def _checked(s, K, obs, NM, ctrl, val, gammas, blocks, nominal, info) -> SynthesisResult:
    n = s.n
    # Independent check 1: the closed loop of the plant with the recovered output-feedback
    # controller, built from scratch (states x, xk).
    Acl = closed_loop_matrix(s.A, s.B, s.C, ctrl)
    # Independent check 2: the Theorem 2.1 LMI rebuilt in numpy from the recovered matrices
    # by the forward change of variables (not from the solver's Ahat... values).
    rec = {**val, **forward_variables(s.A, -np.eye(n), s.C, obs, val["X"], val["Y"], *NM), "L": K @ val["R1"]}
    big, Mfull, Pfull, _ = _lmi_blocks(s.A, s.B, s.C, s.G, s.H, rec, gammas, np.block)
    ctrl_eig = np.linalg.eigvals(s.A + s.B @ K)
    obs_eig = np.linalg.eigvals(np.block([[s.A - obs["Dk"] @ s.C, -obs["Ck"]], [obs["Bk"] @ s.C, obs["Ak"]]]))
    checks = {
        "closed_loop_max_real": float(np.linalg.eigvals(Acl).real.max()),
        "lmi_max_eigenvalue": max_eig_sym(big),
        "controller_max_real": float(ctrl_eig.real.max()),
        "observer_error_max_real": float(obs_eig.real.max()),
    }
    problems = []
    if blocks:
        # Mfull = T' P Acl_xi T with T = diag(R1, Pi_1), i.e. Acl_xi similar to Mfull Pfull^-1.
        checks["region_residual"] = region_residual(Mfull @ np.linalg.inv(Pfull), Pfull, blocks)
        checks["controller_eigenvalues_in_region"] = bool(blocks[0][1].contains(ctrl_eig).all())
        checks["observer_eigenvalues_in_region"] = bool(blocks[1][1].contains(obs_eig).all())
        if not (checks["controller_eigenvalues_in_region"] and checks["observer_eigenvalues_in_region"]):
            problems.append("eigenvalues outside the requested regions")
    if nominal is not None:
        checks["nominal_closed_loop_max_real"] = nominal_max_real(nominal, ctrl)
    observer = {"Aobv": obs["Ak"], "Bobv": obs["Bk"], "Cobv": obs["Ck"], "Dobv": obs["Dk"]}
    return accept(METHOD, {"K": K, **observer, **ctrl}, Acl, gammas, s, info, checks, problems)
