"""Frequency responses and small state-space helpers, in continuous and in discrete time.

A system is ``(A, B, C, D)`` with its time base: ``Ts = None`` for continuous time
(evaluated at ``s = j w``), ``Ts > 0`` for discrete time (at ``z = exp(j w Ts)``). Frequencies
``w`` are in rad/s throughout; a discrete grid lies in ``(0, pi/Ts]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

# Two decades either side of a truncation threshold: wide enough to reach past the factors by
# which tiny Hankel singular values differ between machines, narrow enough that a cut there is
# still negligible.
GAP_WINDOW = 100.0


class FrequencyError(ValueError):
    """A grid, a system or an evaluation point was rejected."""


@dataclass(frozen=True, eq=False)
class StateSpace:
    """``dx = A x + B u``, ``y = C x + D u``; ``Ts`` None (continuous) or the period in s."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float | None = None

    def __post_init__(self):
        for name in "ABCD":
            object.__setattr__(self, name, np.atleast_2d(np.asarray(getattr(self, name), dtype=float)))
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.shape[0] != n or self.C.shape[1] != n:
            raise FrequencyError(f"inconsistent state-space sizes A {self.A.shape}, B {self.B.shape}, C {self.C.shape}")
        if self.D.shape != (self.C.shape[0], self.B.shape[1]):
            raise FrequencyError(f"D must be {self.C.shape[0]} x {self.B.shape[1]}, got {self.D.shape}")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def point(self, w: float) -> complex:
        """The evaluation point of frequency ``w``: ``j w`` or ``exp(j w Ts)``."""
        return 1j * w if self.Ts is None else np.exp(1j * w * self.Ts)

    def response(self, w: np.ndarray) -> np.ndarray:
        """``G`` at each frequency: array ``(len(w), p, m)``, via a Hessenberg form of A."""
        return response(self, np.asarray(w, float))

    def sub(self, outputs, inputs) -> "StateSpace":
        """The subsystem from ``inputs`` to ``outputs`` (same states)."""
        return StateSpace(self.A, self.B[:, list(inputs)], self.C[list(outputs), :],
                          self.D[np.ix_(list(outputs), list(inputs))], self.Ts)

    def is_stable(self, margin: float = 0.0) -> bool:
        ev = np.linalg.eigvals(self.A) if self.n else np.zeros(0)
        if self.Ts is None:
            return bool(np.all(ev.real < -margin))
        return bool(np.all(np.abs(ev) < 1.0 - margin))


def response(sys: StateSpace, w: np.ndarray) -> np.ndarray:
    """``C (pI - A)^-1 B + D`` at ``p = sys.point(w_k)`` for each ``w_k``.

    Vectorized over frequency through the eigenvectors of A when they are well conditioned
    (``cond(V) <= 1e6``); otherwise one Hessenberg reduction and a solve per frequency.
    """
    p, m = sys.D.shape
    out = np.empty((len(w), p, m), dtype=complex)
    if sys.n == 0:
        out[:] = sys.D
        return out
    points = np.array([sys.point(wk) for wk in w])
    lam, V = np.linalg.eig(sys.A)
    if np.linalg.cond(V) <= 1e6 and np.min(np.abs(points[:, None] - lam[None, :])) > 0:
        CV, VB = sys.C @ V, np.linalg.solve(V, sys.B)
        out[:] = np.einsum("ik,fk,kj->fij", CV, 1.0 / (points[:, None] - lam[None, :]), VB) + sys.D
        return out
    H, Qh = scipy.linalg.hessenberg(sys.A, calc_q=True)
    Bh, Ch = Qh.T @ sys.B, sys.C @ Qh
    eye = np.eye(sys.n)
    for k, pk in enumerate(points):
        out[k] = Ch @ np.linalg.solve(pk * eye - H, Bh) + sys.D
    return out


def log_grid(w_min: float, w_max: float, points: int) -> np.ndarray:
    """``points`` log-spaced frequencies from ``w_min`` to ``w_max`` rad/s (both included)."""
    if not (math.isfinite(w_min) and math.isfinite(w_max) and 0 < w_min < w_max):
        raise FrequencyError(f"grid needs 0 < w_min < w_max, got {w_min!r}, {w_max!r}")
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise FrequencyError(f"grid needs at least 2 points, got {points!r}")
    return np.logspace(math.log10(w_min), math.log10(w_max), points)


def default_grid(A: np.ndarray, Ts: float | None, points: int = 200) -> np.ndarray:
    """A grid two decades around the plant's poles; up to ``pi/Ts`` in discrete time.

    From 1e-2 times the slowest nonzero pole (continuous; for discrete A, its equivalent
    ``log(z)/Ts``) to 1e2 times the fastest, clipped at the Nyquist frequency.
    """
    ev = np.linalg.eigvals(A)
    rates = np.abs(ev) if Ts is None else np.abs(np.log(ev[np.abs(ev) > 0]) / Ts)
    rates = rates[rates > 1e-12]
    slow = float(rates.min()) if rates.size else 1.0
    fast = float(rates.max()) if rates.size else 1.0
    w_max = 1e2 * fast if Ts is None else math.pi / Ts
    w_min = min(1e-2 * slow, w_max / 1e4)
    return log_grid(w_min, w_max, points)


def relative_degree(sys: StateSpace, rtol: float = 1e-10) -> int:
    """Relative degree of a SISO system: the first k with a nonzero Markov parameter.

    ``0`` when ``D != 0``; ``k`` when ``C A^(k-1) B`` is the first nonzero one (relative to
    the scale of the system); ``n + 1`` for a zero transfer function.
    """
    if sys.D.shape != (1, 1):
        raise FrequencyError(f"relative degree needs a SISO system, got {sys.D.shape}")
    scale = max(1.0, float(np.linalg.norm(sys.A, 2)))
    size = float(np.linalg.norm(sys.B) * np.linalg.norm(sys.C)) or 1.0
    if abs(sys.D[0, 0]) > rtol * max(size, abs(sys.D[0, 0])):
        return 0
    v = sys.B
    for k in range(1, sys.n + 1):
        if abs((sys.C @ v)[0, 0]) > rtol * size * scale ** (k - 1):
            return k
        v = sys.A @ v
    return sys.n + 1


def minimal(sys: StateSpace, rtol: float = 1e-9, axis_tol: float = 1e-9) -> StateSpace:
    """A minimal realization: balanced truncation of the Hankel singular values below ``rtol``.

    The stable and unstable parts are reduced separately (:func:`split_unstable`). The
    unstable part is reduced through a stable stand-in with the same controllable and
    observable subspaces (``-A - a I`` in continuous time, ``A / (2 rho(A))`` in discrete
    time), so exactly the modes that are uncontrollable or unobservable (Hankel singular
    value 0 up to rounding) are removed and the transfer function is kept.
    """
    if sys.n == 0:
        return sys
    stable, unstable = split_unstable(sys, axis_tol)
    parts = [_truncate(stable, stable.A, rtol, GAP_WINDOW)]
    if unstable.n:
        if sys.Ts is None:
            stand_in = -unstable.A - (1.0 + float(np.max(np.abs(unstable.A)))) * np.eye(unstable.n)
        else:
            stand_in = unstable.A / (2.0 * float(np.max(np.abs(np.linalg.eigvals(unstable.A)))))
        # The plain cut (a window of 1): the stand-in's values bound no error of the unstable
        # part, and every unstable mode that is there at all must stay (the unstable-pole count
        # depends on it).
        parts.append(_truncate(unstable, stand_in, rtol, window=1.0))
    A = scipy.linalg.block_diag(*[q.A for q in parts])
    B = np.vstack([q.B for q in parts])
    C = np.hstack([q.C for q in parts])
    return StateSpace(A, B, C, sys.D, sys.Ts)


def _empty(sys: StateSpace) -> StateSpace:
    return StateSpace(np.zeros((0, 0)), np.zeros((0, sys.B.shape[1])), np.zeros((sys.C.shape[0], 0)), sys.D, sys.Ts)


def _truncate(sys: StateSpace, stable_A: np.ndarray, rtol: float, window: float) -> StateSpace:
    """Square-root balanced truncation of ``sys`` using the gramians of ``(stable_A, B, C)``, to
    the order :func:`truncation_order` gives with ``window`` (1: every value above ``rtol * hsv[0]``)."""
    if sys.n == 0:
        return _empty(sys)
    if sys.Ts is None:
        Wc = scipy.linalg.solve_continuous_lyapunov(stable_A, -sys.B @ sys.B.T)
        Wo = scipy.linalg.solve_continuous_lyapunov(stable_A.T, -sys.C.T @ sys.C)
    else:
        Wc = scipy.linalg.solve_discrete_lyapunov(stable_A, sys.B @ sys.B.T)
        Wo = scipy.linalg.solve_discrete_lyapunov(stable_A.T, sys.C.T @ sys.C)
    Lc, Lo = _psd_factor(Wc), _psd_factor(Wo)
    U, hsv, Vt = np.linalg.svd(Lo.T @ Lc)
    r = truncation_order(hsv, rtol, window)
    if r == 0:
        return _empty(sys)
    root = 1.0 / np.sqrt(hsv[:r])
    T = Lc @ Vt[:r].T * root[None, :]
    Ti = (root[:, None] * U[:, :r].T) @ Lo.T
    return StateSpace(Ti @ sys.A @ T, Ti @ sys.B, sys.C @ T, sys.D, sys.Ts)


def truncation_order(hsv: np.ndarray, rtol: float, window: float = GAP_WINDOW) -> int:
    """How many of the Hankel singular values ``hsv`` (descending) of a stable system to keep:
    those above ``rtol * hsv[0]``, with the cut moved to the widest gap of the spectrum within
    ``window`` (a factor) on either side of that threshold.

    Values that small come out of the upstream fits and gramians differing by factors between
    machines and BLAS kernels, so a plain threshold among them gives one machine an extra
    state. At a wide gap the order is the same wherever it is computed. A gap is measured
    within the window only (both its sides clipped to the window's ends), so a value that
    moves across an end of the window does not move the cut either. Values below the window
    are always dropped, values above it always kept; what a cut within it drops changes the
    transfer function by at most twice the sum of the dropped values (the balanced-truncation
    bound), so at most ``2 (n - r) rtol window hsv[0]`` for ``n`` values and ``r`` kept. A window
    of 1 is the plain cut."""
    if not hsv.size or not hsv[0] > 0:
        return 0
    top, floor = rtol * window * hsv[0], rtol / window * hsv[0]
    first, last = max(int(np.sum(hsv > top)), 1), int(np.sum(hsv > floor))
    if first >= last:
        return first  # nothing near the threshold: the plain cut is at a gap already
    inside = np.clip(np.append(hsv, 0.0), floor, top)  # hsv[r] for r = size counts as below
    cuts = range(first, last + 1)  # cut r keeps hsv[:r]: its gap is hsv[r-1] / hsv[r], clipped
    return max(cuts, key=lambda r: (inside[r - 1] / inside[r], r))  # a tie keeps more states


def _psd_factor(W: np.ndarray) -> np.ndarray:
    """``L`` with ``L L' = W`` for a symmetric positive semidefinite ``W`` (negatives clipped)."""
    w, V = np.linalg.eigh((W + W.T) / 2)
    return V * np.sqrt(np.clip(w, 0.0, None))[None, :]


def unstable_count(sys: StateSpace, axis_tol: float = 1e-9) -> int:
    """Number of poles of the transfer function in the closed unstable region (with multiplicity).

    Continuous: ``Re >= -axis_tol`` (right half plane and the imaginary axis, integrators
    included); discrete: ``|z| >= 1 - axis_tol``. Counted as the McMillan degree of the
    unstable part: poles cancelled by zeros (uncontrollable or unobservable modes) do not count.
    """
    part = split_unstable(sys, axis_tol)[1]
    return minimal(part).n


def split_unstable(sys: StateSpace, axis_tol: float = 1e-9) -> tuple[StateSpace, StateSpace]:
    """``(stable, unstable)`` parts with ``G = G_stable + G_unstable``; D goes to the stable part.

    Ordered real Schur form (unstable eigenvalues first), then the Sylvester equation
    ``A11 X - X A22 + A12 = 0`` decouples the two blocks (Bartels-Stewart; the spectra are
    disjoint). The unstable region is the one of :func:`unstable_count`.
    """
    n = sys.n
    if n == 0:
        return sys, StateSpace(np.zeros((0, 0)), np.zeros((0, sys.B.shape[1])), np.zeros((sys.C.shape[0], 0)),
                               np.zeros_like(sys.D), sys.Ts)
    if sys.Ts is None:
        sort = lambda re, im: re >= -axis_tol  # noqa: E731 - scipy's sort callback takes (re, im)
    else:
        sort = lambda re, im: re * re + im * im >= (1.0 - axis_tol) ** 2  # noqa: E731
    T, Z, k = scipy.linalg.schur(sys.A, output="real", sort=sort)
    A11, A12, A22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = scipy.linalg.solve_sylvester(A11, -A22, -A12) if 0 < k < n else np.zeros((k, n - k))
    # With W = [[I, X], [0, I]]: W^-1 T W = diag(A11, A22).
    B = Z.T @ sys.B
    C = sys.C @ Z
    Bu = B[:k] - X @ B[k:]
    Cu, Cs = C[:, :k], C[:, :k] @ X + C[:, k:]
    unstable = StateSpace(A11, Bu, Cu, np.zeros_like(sys.D), sys.Ts)
    stable = StateSpace(A22, B[k:], Cs, sys.D, sys.Ts)
    return stable, unstable


def hinf_norm_grid(sys: StateSpace, w: np.ndarray) -> float:
    """Largest singular value of the response over a grid (a lower bound of the peak)."""
    G = sys.response(w)
    return float(max(np.linalg.norm(Gk, 2) for Gk in G)) if len(w) else 0.0


def setpoint_loop(plant: StateSpace, controller: StateSpace) -> StateSpace:
    """The closed loop from setpoints ``r`` to outputs ``y`` of ``plant`` with the error-form
    ``controller`` (``u = K (r - y)``, deviation variables), states ``(x, xk)``.

    The plant's feedthrough closes an algebraic loop, solved exactly:
    ``u = F (Ck xk + Dk (r - C x))`` with ``F = (I + Dk D)^-1``.
    """
    A, B, C, D = plant.A, plant.B, plant.C, plant.D
    Ak, Bk, Ck, Dk = controller.A, controller.B, controller.C, controller.D
    F = np.linalg.inv(np.eye(B.shape[1]) + Dk @ D)
    Cx = C - D @ F @ Dk @ C  # y = Cx x + D F Ck xk + D F Dk r
    Acl = np.block([[A - B @ F @ Dk @ C, B @ F @ Ck], [-Bk @ Cx, Ak - Bk @ D @ F @ Ck]])
    Bcl = np.vstack([B @ F @ Dk, Bk @ (np.eye(C.shape[0]) - D @ F @ Dk)])
    Ccl = np.hstack([Cx, D @ F @ Ck])
    return StateSpace(Acl, Bcl, Ccl, D @ F @ Dk, plant.Ts)


def dc_gain(sys: StateSpace) -> np.ndarray:
    """``G(0)`` (continuous) or ``G(1)`` (discrete) of a system with no pole there."""
    if sys.n == 0:
        return sys.D.copy()
    M = -sys.A if sys.Ts is None else np.eye(sys.n) - sys.A
    return sys.C @ np.linalg.solve(M, sys.B) + sys.D


def structural_trim(sys: StateSpace) -> StateSpace:
    """``sys`` without the states that no input reaches or that reach no output through the
    sparsity graph of ``A`` (exact zeros): the transfer function is unchanged, with no rounding.

    Balanced truncation (:func:`minimal`) removes such states only up to the rounding of its
    Schur and Sylvester steps, which can leave near-cancelled modes above its threshold.
    """
    if sys.n == 0:
        return sys
    edges = sys.A != 0  # edges[i, j]: state j drives state i
    reached = _closure(edges, np.any(sys.B != 0, axis=1))
    observed = _closure(edges.T, np.any(sys.C != 0, axis=0))
    keep = np.nonzero(reached & observed)[0]
    return StateSpace(sys.A[np.ix_(keep, keep)], sys.B[keep], sys.C[:, keep], sys.D, sys.Ts)


def _closure(edges: np.ndarray, start: np.ndarray) -> np.ndarray:
    """States reachable from ``start`` along ``edges[i, j]`` (from j to i)."""
    seen = start.copy()
    while True:
        grown = seen | np.any(edges[:, seen], axis=1)
        if np.array_equal(grown, seen):
            return seen
        seen = grown
