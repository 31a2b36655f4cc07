"""Decentralized (and overlapping) dynamic output feedback (thesis Theorems 2.2 and 2.3).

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
``P = [[X1, I], [I, Y1]]``. Recovery: ``N1 M1' = I - Y1 X1`` by one SVD per subsystem (identical
subsystems give repeated singular values, for which one SVD of the whole matrix can mix the
blocks), then ``Dk = Dhat``, ``Ck = (Chat - Dk C X1) M1'^-1``, ``Bk = N1^-1 (Bhat - Y1 B Dk)``,
``Ak = N1^-1 (Ahat - Y1 A X1 - Y1 B Chat - N1 Bk C X1) M1'^-1``.
The plant must be strictly proper (``D = 0``); a small feedthrough is neglected by the
synthesis and included exactly in the closed-loop eigenvalue check.

**Overlapping information structure** (``measurement_mask``, m x p, rows inputs): input ``u_k``
may use measurement ``y_j`` where the mask is 1. ``Dhat`` takes the mask, and ``Bhat``'s rows of
subsystem i the outputs that subsystem i's inputs may use (they must all use the same ones:
the controller states of a subsystem serve all its inputs). ``X1, Y1, Ahat, Chat`` stay block
diagonal, so every condition is still an LMI and the recovery formulas hold as they are; the
recovered controller of subsystem i is then driven by the measurements it may use and by the
controller states of the subsystems those come from (``Ak``, ``Ck`` get those blocks), so its
input-output map still uses only the allowed measurements. Default: each subsystem's own.

**Pole regions per subsystem** (``region`` a sequence, one per subsystem): without the
interconnection the closed loop of the design model is block diagonal by subsystem (block
triangular with an overlapping mask that creates no cycle among subsystems, which is checked),
so its eigenvalues are those of the diagonal blocks, and the region LMIs are imposed on each
subsystem's block of ``M`` and ``P`` with that subsystem's region. One region (the default
form) acts on the whole matrix.

**Bounds** (engineering limits on what alpha may buy): ``size_bound`` kappa bounds ``X1, Y1 <=
kappa I`` and the spectral norms of ``Ahat, Bhat, Chat, Dhat`` by kappa; ``feedthrough_bound``
(m x p, ``inf`` where free) bounds ``|Dk|`` entry by entry. Without them alpha grows with the
gains (docs/lmi.md). ``eps``: the strictness margin of every inequality.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import cvxpy as cp
import numpy as np
import scipy.sparse as sparse

from design.lmi.common import (
    EPS, NominalPlant, Partition, SynthesisCheckError, SynthesisError, SynthesisResult, accept, active_bounds, block_matrix, block_symmetric, closed_loop_matrix, gamma_objective, max_eig_sym, nominal_max_real, robust_lmi, setup, solved_or_failed, sym,
)
from design.sdp import solve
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
    A, B, C, G=None, H=(), partition: Partition | None = None,
    region: PoleRegion | Sequence[PoleRegion] | None = None,
    nominal: NominalPlant | None = None, solver: str = "CLARABEL", fallback_solver: str | None = "SCS",
    *, measurement_mask=None, size_bound: float | None = None, feedthrough_bound=None,
    eps: float = EPS,
) -> SynthesisResult:
    """Decentralized (or overlapping) full-order dynamic output feedback maximizing alpha_i.

    ``nominal``: the full plant (coupled A, B, C and feedthrough D) for the independent
    closed-loop check; a controller that does not stabilize it is refused. ``region``: one
    :class:`PoleRegion` for the whole closed loop or one per subsystem. Keyword options: see
    the module docstring.
    """
    s = setup(A, B, C, G, H, partition)
    n, m, p = s.n, s.B.shape[1], s.C.shape[0]
    st, ins = s.partition.states, s.partition.inputs
    mask = _measurement_mask(measurement_mask, s.partition, m, p)
    seen = _seen_outputs(mask, s.partition)
    regions = _regions(region, s, mask, seen)
    kappa = _positive("size_bound", size_bound)
    dbound = _feedthrough_bound(feedthrough_bound, m, p)
    eps = _positive("eps", eps)
    v = {}
    v["X"], _ = block_symmetric(st, n, "X")
    v["Y"], _ = block_symmetric(st, n, "Y")
    v["Ahat"], _ = block_matrix(st, st, n, n, "Ah")
    v["Chat"], _ = block_matrix(ins, st, m, n, "Ch")
    v["Bhat"] = _pattern_variable(_state_output_pattern(seen, s.partition, n, p), "Bh")
    v["Dhat"] = _pattern_variable(mask, "Dh")
    gamma, gam, objective = gamma_objective(s.H)
    big, M, P = _lmi(s.A, s.B, s.C, s.G, s.H, v, gam, cp.bmat)
    cons = [sym(big) << -eps * np.eye(big.shape[0]), sym(P) >> eps * np.eye(2 * n)]
    for idx, reg in regions:
        whole = len(idx) == 2 * n
        cons += region_constraints(M if whole else M[idx][:, idx], P if whole else P[idx][:, idx], reg, eps)
    if kappa is not None:
        cons += [v["X"] << kappa * np.eye(n), v["Y"] << kappa * np.eye(n)]
        cons += [_norm_bound(v[k], kappa) for k in ("Ahat", "Bhat", "Chat", "Dhat")]
    if dbound is not None:
        finite = np.isfinite(dbound) & mask
        cons += [cp.abs(v["Dhat"][i, j]) <= dbound[i, j] for i, j in zip(*np.nonzero(finite))]
    info = solve(cp.Problem(objective, cons), solver, fallback_solver)
    if (unsolved := solved_or_failed(METHOD, info, s)) is not None:
        return unsolved
    val = {k: np.asarray(x.value) for k, x in v.items()}
    val["X"], val["Y"] = sym(val["X"]), sym(val["Y"])
    gammas = [float(g) for g in gamma.value] if s.H else []
    ctrl, NM = recover_structured(s.A, s.B, s.C, val, s.partition, mask)
    return _checked(s, ctrl, NM, val, gammas, regions, nominal, info, mask, dbound, kappa)


def recover_block(A, B, C, X, Y, Ahat, Bhat, Chat, Dhat):
    """Theorem 2.2's recovery for one subsystem: ``N1 M1' = I - Y X`` by SVD, then
    ``Dk = Dhat``, ``Ck = (Chat - Dk C X) M1'^-1``, ``Bk = N1^-1 (Bhat - Y B Dk)``,
    ``Ak = N1^-1 (Ahat - Y A X - Y B Chat - N1 Bk C X) M1'^-1``; returns (Ak, Bk, Ck, Dk, N1, M1)."""
    N1, M1 = _factor(X, Y)
    M1t_inv = np.linalg.inv(M1.T)
    dk = Dhat
    ck = (Chat - dk @ C @ X) @ M1t_inv
    bk = np.linalg.solve(N1, Bhat - Y @ B @ dk)
    ak = np.linalg.solve(N1, Ahat - Y @ A @ X - Y @ B @ Chat - N1 @ bk @ C @ X) @ M1t_inv
    return ak, bk, ck, dk, N1, M1


def _factor(X, Y):
    """``N1, M1`` with ``N1 M1' = I - Y X`` (SVD, the singular values split evenly)."""
    U, S, Vt = np.linalg.svd(np.eye(X.shape[0]) - Y @ X)
    return U * np.sqrt(S), Vt.T * np.sqrt(S)


def forward_variables(A, B, C, ctrl, X, Y, N, M) -> dict:
    """The change of variables applied to a controller (the inverse of the recovery), so the
    LMI can be rebuilt from recovered matrices rather than from the solver's values."""
    Ak, Bk, Ck, Dk = (ctrl[k] for k in ("Ak", "Bk", "Ck", "Dk"))
    return {
        "X": X, "Y": Y, "Dhat": Dk, "Chat": Ck @ M.T + Dk @ C @ X, "Bhat": N @ Bk + Y @ B @ Dk,
        "Ahat": N @ Ak @ M.T + N @ Bk @ C @ X + Y @ B @ Ck @ M.T + Y @ (A + B @ Dk @ C) @ X,
    }


def certificate_residual(A, B, C, G, H, ctrl: dict, certificate: dict, gamma) -> float:
    """Largest eigenvalue of the Theorem 2.3 LMI rebuilt in numpy from a controller and the
    certificate ``X1, Y1, N1, M1`` of a :func:`dynamic_output_feedback` result (negative: the
    controller is certified). ``H``: one bound per subsystem as given to the synthesis;
    ``gamma``: the result's per-subsystem gammas (None where the bound is zero)."""
    A, B, C = (np.asarray(M, float) for M in (A, B, C))
    G = np.eye(A.shape[0]) if G is None else np.asarray(G, float)
    active, bounds = active_bounds(H)
    gammas = [float(gamma[i]) for i in active]
    rec = forward_variables(A, B, C, ctrl, certificate["X1"], certificate["Y1"], certificate["N1"], certificate["M1"])
    big, _, _ = _lmi(A, B, C, G, bounds, rec, gammas, np.block)
    return max_eig_sym(big)


def recover(A, B, C, val, partition: Partition):
    """Controller matrices from the LMI variables, subsystem by subsystem (Theorem 2.2);
    block-diagonal (decentralized) variables only."""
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


def recover_structured(A, B, C, val, partition: Partition, mask: np.ndarray):
    """The recovery with ``N1, M1`` block diagonal (one SVD per subsystem) and the formulas on
    the whole matrices, which an overlapping ``Bhat``/``Dhat`` needs; entries the information
    structure makes zero are set to exactly zero after checking they are rounding-sized."""
    n = A.shape[0]
    N, M = np.zeros((n, n)), np.zeros((n, n))
    for st in partition.states:
        b = np.ix_(st, st)
        N[b], M[b] = _factor(val["X"][b], val["Y"][b])
    X, Y = val["X"], val["Y"]
    Mt_inv = np.linalg.inv(M.T)
    Dk = np.where(mask, val["Dhat"], 0.0)
    Ck = (val["Chat"] - Dk @ C @ X) @ Mt_inv
    Bk = np.linalg.solve(N, val["Bhat"] - Y @ B @ Dk)
    Ak = np.linalg.solve(N, val["Ahat"] - Y @ A @ X - Y @ B @ val["Chat"] - N @ Bk @ C @ X) @ Mt_inv
    ctrl = {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}
    for key, pattern in controller_pattern(mask, partition, n, C.shape[0], B.shape[1]).items():
        stray = np.abs(ctrl[key][~pattern])
        scale = max(1.0, float(np.abs(ctrl[key]).max()))
        if stray.size and stray.max() > 1e-9 * scale:
            raise SynthesisCheckError(
                f"{METHOD}: recovered {key} has entries {stray.max():.3g} outside the information structure")
        ctrl[key] = np.where(pattern, ctrl[key], 0.0)
    return ctrl, (N, M)


def controller_pattern(mask, partition: Partition, n: int, p: int, m: int) -> dict:
    """Where ``Ak, Bk, Ck, Dk`` may be non-zero for a measurement mask (module docstring)."""
    seen = _seen_outputs(mask, partition)
    owner_y = _owner(partition.outputs, p)
    Bk = _state_output_pattern(seen, partition, n, p)
    Ak = np.zeros((n, n), bool)
    Ck = np.zeros((m, n), bool)
    for i, (st, ins) in enumerate(zip(partition.states, partition.inputs)):
        sources = {i} | {int(owner_y[j]) for j in seen[i]}
        for k in sources:
            Ak[np.ix_(st, partition.states[k])] = True
            Ck[np.ix_(ins, partition.states[k])] = True
    return {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": np.asarray(mask, bool)}


def _owner(groups, size):
    owner = np.empty(size, dtype=int)
    for i, g in enumerate(groups):
        owner[list(g)] = i
    return owner


def _measurement_mask(mask, partition: Partition, m: int, p: int) -> np.ndarray:
    """The validated m x p mask (default: each subsystem's inputs see its own outputs)."""
    default = np.zeros((m, p), bool)
    for ins, outs in zip(partition.inputs, partition.outputs):
        default[np.ix_(ins, outs)] = True
    if mask is None:
        return default
    raw = np.asarray(mask)
    if raw.shape != (m, p):
        raise SynthesisError(f"structure: expected {m} x {p} (inputs x measurements), got shape {raw.shape}")
    if not np.all((raw == 0) | (raw == 1)):
        raise SynthesisError("structure: entries must be 0 or 1")
    out = raw.astype(bool)
    for i, ins in enumerate(partition.inputs):
        rows = out[list(ins)]
        if len(ins) and not np.all(rows == rows[0]):
            raise SynthesisError(
                f"structure: the inputs {list(ins)} of subsystem {i} see different measurements; a dynamic "
                "controller serves a subsystem's inputs from one state, so give them the same row")
        missing = default[list(ins)] & ~rows
        if missing.any():
            raise SynthesisError(f"structure: subsystem {i}'s inputs must see the subsystem's own measurements")
    return out


def _seen_outputs(mask, partition: Partition) -> list[list[int]]:
    """Per subsystem, the measurements its inputs use (the same for all of them)."""
    return [sorted(np.nonzero(mask[list(ins)].any(axis=0))[0].tolist()) if len(ins) else list(outs)
            for ins, outs in zip(partition.inputs, partition.outputs)]


def _state_output_pattern(seen, partition: Partition, n: int, p: int) -> np.ndarray:
    pattern = np.zeros((n, p), bool)
    for st, cols in zip(partition.states, seen):
        pattern[np.ix_(st, cols)] = True
    return pattern


def _pattern_variable(pattern: np.ndarray, name: str):
    """A matrix expression with one scalar variable per True entry of ``pattern`` (zero elsewhere)."""
    rows, cols = pattern.shape
    k = int(pattern.sum())
    if k == 0:
        return cp.Constant(np.zeros((rows, cols)))
    # Column-major positions, so that reshape(order="F") puts entry t at its place.
    flat = np.flatnonzero(pattern.T)
    S = sparse.csc_matrix((np.ones(k), (flat, np.arange(k))), shape=(rows * cols, k))
    return cp.reshape(S @ cp.Variable(k, name=name), (rows, cols), order="F")


def _norm_bound(V, kappa):
    r, c = V.shape
    return cp.bmat([[kappa * np.eye(r), V], [V.T, kappa * np.eye(c)]]) >> 0


def _positive(name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
        raise SynthesisError(f"{name}: must be a finite number > 0, got {value!r}")
    return float(value)


def _feedthrough_bound(bound, m, p):
    if bound is None:
        return None
    b = np.broadcast_to(np.asarray(bound, dtype=float), (m, p)).copy() if np.ndim(bound) == 0 else np.asarray(bound, float)
    if b.shape != (m, p) or np.any(np.isnan(b)) or np.any(b <= 0):
        raise SynthesisError(f"feedthrough_bound: expected {m} x {p} positive numbers (inf where free), got {bound!r}")
    return b


def _regions(region, s, mask, seen) -> list[tuple[list[int], PoleRegion]]:
    """``(indices into M, region)`` pairs: the whole matrix, or one block per subsystem."""
    n = s.n
    if region is None:
        return []
    if isinstance(region, PoleRegion):
        return [(list(range(2 * n)), region)]
    regions = tuple(region)
    if len(regions) != s.partition.count or not all(isinstance(r, PoleRegion) for r in regions):
        raise SynthesisError(f"region: one PoleRegion per subsystem ({s.partition.count}) or one for all")
    _require_acyclic(s, seen)
    return [(list(st) + [n + k for k in st], r) for st, r in zip(s.partition.states, regions)]


def _require_acyclic(s, seen) -> None:
    """Per-subsystem regions certify the design model only if its closed loop is block
    triangular: no cycle among subsystems through A's off-block entries or the mask."""
    count = s.partition.count
    owner_y = _owner(s.partition.outputs, s.C.shape[0])
    edges = {i: set() for i in range(count)}  # i -> j: subsystem i's dynamics depend on j
    for i, st in enumerate(s.partition.states):
        for j, sj in enumerate(s.partition.states):
            if i != j and np.any(s.A[np.ix_(st, sj)] != 0):
                edges[i].add(j)
        edges[i] |= {int(owner_y[k]) for k in seen[i]} - {i}
    state = [0] * count  # 0 new, 1 on the path, 2 done

    def visit(i):
        state[i] = 1
        for j in edges[i]:
            if state[j] == 1 or (state[j] == 0 and visit(j)):
                return True
        state[i] = 2
        return False

    if any(state[i] == 0 and visit(i) for i in range(count)):
        raise SynthesisError("region: per-subsystem regions need a design model whose subsystems depend on "
                             "each other without a cycle (A's off-block entries and the structure mask)")


def _checked(s, ctrl, NM, val, gammas, regions, nominal, info, mask, dbound, kappa) -> SynthesisResult:
    Acl = closed_loop_matrix(s.A, s.B, s.C, ctrl)
    eig = np.linalg.eigvals(Acl)
    rec = forward_variables(s.A, s.B, s.C, ctrl, val["X"], val["Y"], *NM)
    big, Mm, P = _lmi(s.A, s.B, s.C, s.G, s.H, rec, gammas, np.block)
    checks = {"closed_loop_max_real": float(eig.real.max()), "lmi_max_eigenvalue": max_eig_sym(big)}
    problems = []
    if regions:
        n = s.n
        # Acl in the (x, xk) order is similar to Mm P^-1; per subsystem, its block of
        # (x_i, xk_i) carries that subsystem's eigenvalues when the design loop is triangular.
        Mcl = Mm @ np.linalg.inv(P)
        checks["region_residual"] = max(region_residual(Mcl[np.ix_(i, i)], P[np.ix_(i, i)], r) for i, r in regions)
        inside = True
        for idx, r in regions:
            states = [k for k in idx if k < n]
            block = np.ix_(states + [n + k for k in states], states + [n + k for k in states])
            inside &= bool(r.contains(np.linalg.eigvals(Acl[block])).all())
        checks["eigenvalues_in_region"] = inside
        if not inside:
            problems.append("closed-loop eigenvalues outside the requested region")
    pattern = controller_pattern(mask, s.partition, s.n, s.C.shape[0], s.B.shape[1])
    checks["structure_respected"] = bool(all(np.all(ctrl[k][~pat] == 0) for k, pat in pattern.items()))
    if not checks["structure_respected"]:
        problems.append("the controller uses measurements the structure does not allow")
    if dbound is not None:
        checks["feedthrough_max_ratio"] = float(np.max(np.abs(ctrl["Dk"]) / dbound))
        if checks["feedthrough_max_ratio"] > 1 + 1e-6:
            problems.append("|Dk| exceeds feedthrough_bound")
    if kappa is not None:
        checks["size_bound"] = kappa
    if nominal is not None:
        checks["nominal_closed_loop_max_real"] = nominal_max_real(nominal, ctrl)
    result = accept(METHOD, ctrl, Acl, gammas, s, info, checks, problems)
    return replace(result, certificate={"X1": val["X"], "Y1": val["Y"], "N1": NM[0], "M1": NM[1]})
