"""The diagonal approximation Gtilde of a square plant that keeps G's unstable poles (thesis chapter 4).

The mu interaction theorem needs ``G`` and ``Gtilde`` to have the same number of unstable
poles (closed right half plane, integrators included: the Nyquist contour is indented to
the left of imaginary-axis poles). Steps:

1. When the plain diagonal part ``diag(G_11, ..., G_pp)`` already has as many unstable poles
   as ``G`` (McMillan degrees of the unstable parts), it is ``Gtilde`` and the fit error is 0.
2. Otherwise ``G = G_s + G_u`` (stable and anti-stable parts, :func:`split_unstable`). The
   stable diagonal ``(G_s)_ii`` is kept exactly (the best fit of the stable part: error 0).
   Each unstable mode (a cluster of equal or conjugate eigenvalues) is assigned to the one
   loop whose diagonal element it dominates (largest H-infinity norm of the mode's part of
   ``(G_u)_ii``), so the count is kept by construction. For each loop the anti-stable
   element ``gtilde_u,i`` has the assigned poles and a free numerator, fitted by the
   H-infinity LMI (bounded real lemma) on the mirrored error ``e(-s)``, with
   ``e = (G_u)_ii - gtilde_u,i`` anti-stable, so ``|e(-jw)| = |e(jw)|``:
   ``min gamma`` s.t. ``||e||_inf < gamma`` and, per assigned real pole or pair, the residue
   kept away from zero (``Re(conj(phi) r) >= delta``, ``phi`` the plant's residue direction)
   so the pole cannot cancel. The achieved error ``antistable_error[i]`` is reported absolute
   and scaled by ``D_r = 1 / ||(G_u)_ii||_inf`` (relative; the fit does not depend on the scale).
3. The result's unstable poles are counted again; a different count is an error, and every
   fit error is re-checked by the Hamiltonian test of the error system.

Continuous time only. With multi-loop blocks (:class:`~design.mu.blocks.LoopBlocks`) only
step 1 is available: ``Gtilde`` is the block-diagonal part, and a block-diagonal part that
changes the unstable-pole count is an error (the fit of step 2 is SISO).

Names: ``antistable_error`` is this fit's per-loop error (step 2, reported as
``antistable_fit_error``). The thesis's ``gamma``, the
L-infinity norm of the relative approximation error ``E = (G - Gtilde) Gtilde^-1``, needs a
frequency grid and is computed by :func:`design.mu.interaction.relative_error_norm`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.linalg

from design.mu.blocks import LoopBlocks
from design.mu.frequency import StateSpace, minimal, split_unstable, structural_trim, unstable_count
from design.sdp import solve

AXIS_TOL = 1e-9
_PRESENCE = 1e-3  # residue floor, as a fraction of the mode's largest residue in G


class ApproximationError(ValueError):
    """No diagonal approximation with G's unstable-pole count could be found or verified."""


@dataclass(frozen=True, eq=False)
class DiagonalApproximation:
    """``Gtilde`` as one system per block (one SISO system per loop by default), with the fit's figures.

    ``antistable_error[i]`` is ``||(G_u)_ii - gtilde_u,i||_inf`` (absolute, the element's
    units) and ``antistable_error_relative[i]`` the same times ``D_r``; ``assignment[k]`` is
    the loop of unstable mode k (its eigenvalues in ``modes[k]``). ``blocks``: the loop
    partition (None: one loop per element).
    """

    elements: tuple[StateSpace, ...]
    method: str
    unstable_plant: int
    unstable_approximation: int
    antistable_error: tuple[float, ...]
    antistable_error_relative: tuple[float | None, ...]
    modes: tuple[tuple[complex, ...], ...] = ()
    assignment: tuple[int, ...] = ()
    blocks: LoopBlocks | None = None

    @property
    def loop_blocks(self) -> LoopBlocks:
        return self.blocks or LoopBlocks.singletons(len(self.elements))

    def report(self) -> dict:
        return {
            "method": self.method,
            "unstable_poles_plant": self.unstable_plant,
            "unstable_poles_approximation": self.unstable_approximation,
            "antistable_fit_error": list(self.antistable_error),
            "antistable_fit_error_max": max(self.antistable_error) if self.antistable_error else 0.0,
            "antistable_fit_error_relative": list(self.antistable_error_relative),
            "modes": [[[z.real, z.imag] for z in mode] for mode in self.modes],
            "assignment": list(self.assignment),
            "orders": [e.n for e in self.elements],
            "blocks": self.loop_blocks.as_list(),
        }


def diagonal_approximation(G: StateSpace, axis_tol: float = AXIS_TOL,
                           blocks: LoopBlocks | None = None) -> DiagonalApproximation:
    """Gtilde for the square, paired plant ``G`` (loop i: output i, input i); module docstring.

    ``blocks``: multi-loop blocks (default: one loop per block)."""
    p, m = G.D.shape
    if p != m:
        raise ApproximationError(f"the paired plant must be square, got {p} outputs x {m} inputs")
    if G.Ts is not None:
        raise ApproximationError("the diagonal approximation is implemented for continuous plants only")
    n_g = unstable_count(G, axis_tol)
    if blocks is not None and blocks.p != p:
        raise ApproximationError(f"blocks: the plant has {p} loops, the blocks name {blocks.p}")
    if blocks is not None and not blocks.is_diagonal:
        return _block_part(G, blocks, n_g, axis_tol)
    diagonal = tuple(minimal(G.sub([i], [i])) for i in range(p))
    n_d = sum(unstable_count(e, axis_tol) for e in diagonal)
    if n_d == n_g:
        return DiagonalApproximation(diagonal, "diagonal part (keeps the unstable-pole count)", n_g, n_d,
                                     (0.0,) * p, (0.0,) * p)
    stable, unstable = split_unstable(G, axis_tol)
    if any(abs(z.real) <= axis_tol for z in np.linalg.eigvals(unstable.A)):
        raise ApproximationError(
            "the plain diagonal changes the unstable-pole count and G has poles on the imaginary axis: "
            "an H-infinity fit cannot weigh them (shift or remove them first)")
    modes = _modes(minimal(unstable))
    assignment = tuple(_assign(mode, p) for mode in modes)
    elements, gammas, relative = [], [], []
    for i in range(p):
        mine = [mode for mode, loop in zip(modes, assignment) if loop == i]
        g_s = minimal(stable.sub([i], [i]))
        g_u = unstable.sub([i], [i])
        fit, gamma, scale = _fit_unstable(g_u, mine, i)
        elements.append(minimal(_parallel(g_s, fit)) if fit is not None else g_s)
        gammas.append(gamma)
        relative.append(gamma * scale if scale is not None else None)
    n_a = sum(unstable_count(e, axis_tol) for e in elements)
    if n_a != n_g:
        raise ApproximationError(f"the fitted Gtilde has {n_a} unstable poles, G has {n_g}: the fit changed the count")
    return DiagonalApproximation(
        tuple(elements), "stable diagonal kept, anti-stable part fitted by the H-infinity LMI", n_g, n_a,
        tuple(gammas), tuple(relative), tuple(tuple(complex(z) for z in m.poles) for m in modes), assignment,
    )


def _block_part(G: StateSpace, blocks: LoopBlocks, n_g: int, axis_tol: float) -> DiagonalApproximation:
    """Step 1 for multi-loop blocks: the block-diagonal part, if it keeps G's unstable-pole count."""
    # Trimmed first: a block's own realization keeps near-cancelled modes otherwise. (The SISO
    # path is left as it was: trimming there changes the boiler's elements and its design.)
    elements = tuple(minimal(structural_trim(G.sub(g, g))) for g in blocks.groups)
    n_b = sum(unstable_count(e, axis_tol) for e in elements)
    if n_b != n_g:
        raise ApproximationError(
            f"the block-diagonal part {blocks.as_list()} has {n_b} unstable poles, G has {n_g}: the anti-stable "
            "fit that would restore the count is implemented for SISO loops only")
    zeros = (0.0,) * len(elements)
    return DiagonalApproximation(elements, "block-diagonal part (keeps the unstable-pole count)", n_g, n_b,
                                 zeros, zeros, blocks=blocks)


@dataclass(frozen=True, eq=False)
class _Mode:
    """One unstable eigenvalue cluster of G in modal coordinates: ``(A, B, C)``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    @property
    def poles(self) -> np.ndarray:
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.imag, ev.real))]

    def element(self, i: int) -> StateSpace:
        return StateSpace(self.A, self.B[:, [i]], self.C[[i], :], np.zeros((1, 1)))


def _modes(unstable: StateSpace) -> list[_Mode]:
    """Split the unstable part into clusters of equal or conjugate eigenvalues (Schur + Sylvester)."""
    A, B, C = unstable.A, unstable.B, unstable.C
    out = []
    while A.shape[0]:
        ev = np.linalg.eigvals(A)
        lead = ev[np.argmax(ev.real)]
        tol = 1e-6 * max(1.0, abs(lead))
        in_cluster = lambda re, im, z=lead, t=tol: abs(complex(re, abs(im)) - complex(z.real, abs(z.imag))) <= t  # noqa: E731
        T, Z, k = scipy.linalg.schur(A, output="real", sort=in_cluster)
        k = max(k, 1)
        A11, A12, A22 = T[:k, :k], T[:k, k:], T[k:, k:]
        X = scipy.linalg.solve_sylvester(A11, -A22, -A12) if k < A.shape[0] else np.zeros((k, 0))
        Bz, Cz = Z.T @ B, C @ Z
        out.append(_Mode(A11, Bz[:k] - X @ Bz[k:], Cz[:, :k]))
        A, B, C = A22, Bz[k:], Cz[:, :k] @ X + Cz[:, k:]
    return out


def _mirror_norm(sys: StateSpace) -> float:
    """``||sys||_inf`` of an anti-stable strictly proper system (its mirror ``(-A, B, -C)``)."""
    return hinf_norm(StateSpace(-sys.A, sys.B, -sys.C, sys.D))


def _assign(mode: _Mode, p: int) -> int:
    scores = [_mirror_norm(mode.element(i)) for i in range(p)]
    return int(np.argmax(scores))


def _fit_unstable(g_u: StateSpace, mine: list[_Mode], loop: int):
    """``(gtilde_u,i, gamma, D_r)``: the assigned poles with the LMI-fitted numerator."""
    norm_u = _mirror_norm(g_u) if g_u.n else 0.0
    scale = 1.0 / norm_u if norm_u > 0 else None
    if not mine:
        return None, norm_u, scale
    Af = scipy.linalg.block_diag(*[m.A for m in mine])
    bf = _controllable_input(Af, np.vstack([m.B[:, [loop]] for m in mine]))
    nf = Af.shape[0]
    # Mirrored error e(-s): states (plant part, fitted part), A_e = diag(-A_u, -A_f).
    Ae = scipy.linalg.block_diag(-g_u.A, -Af)
    Be = np.vstack([g_u.B, bf])
    n_e = Ae.shape[0]
    c = cp.Variable((1, nf))
    gamma = cp.Variable(nonneg=True)
    P = cp.Variable((n_e, n_e), symmetric=True)
    Ce = cp.hstack([cp.Constant(-g_u.C), c])  # e(-s) = -C_u (sI + A_u)^-1 B_u + c (sI + A_f)^-1 b_f
    lmi = cp.bmat([
        [Ae.T @ P + P @ Ae, P @ Be, Ce.T],
        [Be.T @ P, -gamma * np.eye(1), np.zeros((1, 1))],
        [Ce, np.zeros((1, 1)), -gamma * np.eye(1)],
    ])
    constraints = [P >> 1e-9 * np.eye(n_e), (lmi + lmi.T) / 2 << -1e-9 * np.eye(n_e + 2)]
    start = 0
    for mode in mine:
        size = mode.A.shape[0]
        constraints.extend(_presence(mode, bf, c, start, loop))
        start += size
    problem = cp.Problem(cp.Minimize(gamma), constraints)
    info = solve(problem)
    if info.status not in ("optimal", "optimal_inaccurate") or c.value is None:
        raise ApproximationError(f"the H-infinity fit of a diagonal element failed: {info.status} ({info.attempts})")
    fit = StateSpace(Af, bf, np.asarray(c.value), np.zeros((1, 1)))
    error = StateSpace(scipy.linalg.block_diag(g_u.A, Af), np.vstack([g_u.B, bf]),
                       np.hstack([g_u.C, -fit.C]), np.zeros((1, 1)))
    achieved = _mirror_norm(error)
    if achieved > float(gamma.value) * (1 + 1e-3) + 1e-9:
        raise ApproximationError(f"the fit's error norm {achieved:.6g} exceeds the LMI's gamma {float(gamma.value):.6g}")
    return fit, achieved, scale


def _controllable_input(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``b`` if ``(A, b)`` is well controllable, else a fixed generic vector that is."""
    n = A.shape[0]
    for candidate in (b, np.ones((n, 1)), np.arange(1.0, n + 1.0)[:, None]):
        K = np.hstack([np.linalg.matrix_power(A, k) @ candidate for k in range(n)])
        s = np.linalg.svd(K, compute_uv=False)
        if s[-1] > 1e-8 * s[0]:
            return candidate / np.linalg.norm(candidate)
    raise ApproximationError("no controllable realization for an unstable mode (defective cluster?)")


def _presence(mode: _Mode, bf: np.ndarray, c, start: int, loop: int) -> list:
    """Linear constraints keeping the residue of each distinct pole of ``mode`` away from zero.

    The fitted residue at pole ``lam`` is ``(c v)(w b)`` (``v``, ``w`` right and left
    eigenvectors), linear in ``c``. It must satisfy ``Re(conj(phi) r) >= delta`` with ``phi``
    the direction of the plant's own residue in ``G_ii`` (or of its largest residue in any
    element when ``G_ii`` lacks the pole) and ``delta`` a fraction of that residue's size.
    """
    ev, V = np.linalg.eig(mode.A)
    if np.linalg.cond(V) > 1e8:
        return []  # a defective cluster: the final count check decides
    W = np.linalg.inv(V)  # rows are left eigenvectors, W V = I
    size = mode.A.shape[0]
    b = bf[start:start + size, 0]
    out = []
    for k, lam in enumerate(ev):
        if lam.imag < 0:
            continue  # a conjugate pair shares one residue condition
        residues = np.outer(mode.C @ V[:, k], W[k] @ mode.B)  # residue matrix of G at lam
        own = residues[loop, loop]
        largest = residues.flat[int(np.argmax(np.abs(residues)))]
        ref = own if abs(own) > 1e-6 * abs(largest) else largest
        phi = ref / abs(ref) if abs(ref) > 0 else 1.0
        delta = _PRESENCE * max(abs(ref), 1e-12)
        row = np.zeros(bf.shape[0], complex)
        row[start:start + size] = V[:, k] * (W[k] @ b)
        out.append(c @ (np.conj(phi) * row).real >= delta)
    return out


def _parallel(a: StateSpace, b: StateSpace) -> StateSpace:
    return StateSpace(scipy.linalg.block_diag(a.A, b.A), np.vstack([a.B, b.B]), np.hstack([a.C, b.C]),
                      a.D + b.D, a.Ts)


def hinf_norm(sys: StateSpace, rtol: float = 1e-6) -> float:
    """``||C (sI - A)^-1 B + D||_inf`` of a stable continuous system.

    Bisection on gamma with the Hamiltonian test (Boyd, Balakrishnan and Kabamba 1989):
    gamma exceeds the norm iff the Hamiltonian of ``gamma`` has no imaginary eigenvalue.
    """
    if sys.Ts is not None:
        raise ApproximationError("hinf_norm is for continuous systems")
    if sys.n == 0:
        return float(np.linalg.norm(sys.D, 2))
    if not sys.is_stable():
        raise ApproximationError("hinf_norm needs a stable system")
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    grid = np.abs(np.linalg.eigvals(A))
    w = np.concatenate([[0.0], np.logspace(math.log10(max(grid.min(), 1e-12)) - 1, math.log10(grid.max()) + 1, 60)])
    lo = max(float(np.linalg.norm(D, 2)), max(float(np.linalg.norm(g, 2)) for g in sys.response(w)))
    if lo == 0:
        return 0.0
    hi = 2 * lo
    while _has_imaginary(A, B, C, D, hi):
        lo, hi = hi, 2 * hi
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if _has_imaginary(A, B, C, D, mid):
            lo = mid
        else:
            hi = mid
    return hi


def _has_imaginary(A, B, C, D, gamma: float) -> bool:
    m = B.shape[1]
    R = gamma**2 * np.eye(m) - D.T @ D
    Ri = np.linalg.inv(R)
    H = np.block([
        [A + B @ Ri @ D.T @ C, B @ Ri @ B.T],
        [-C.T @ (np.eye(C.shape[0]) + D @ Ri @ D.T) @ C, -(A + B @ Ri @ D.T @ C).T],
    ])
    ev = np.linalg.eigvals(H)
    scale = max(1.0, float(np.max(np.abs(ev))))
    return bool(np.any(np.abs(ev.real) < 1e-8 * scale))
