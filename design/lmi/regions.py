"""LMI pole regions (Chilali and Gahinet, 1996) in the thesis's notation D(a_min, zeta, w_nmax).

For a closed-loop matrix ``Acl`` and a Lyapunov matrix ``P > 0`` with ``M = Acl P`` (the
congruence form every synthesis here uses), the eigenvalues of ``Acl`` lie in

- the half plane Re(s) < -a_min          if  M + M' + 2 a_min P < 0,
- the disc |s| < w_nmax                   if  [[-w P, M], [M', -w P]] < 0,
- the sector |arg(-s)| < theta            if  [[sin(th)(M + M'), cos(th)(M - M')],
                                               [cos(th)(M' - M), sin(th)(M + M')]] < 0,

with ``zeta = cos(theta)`` the minimum damping ratio. Continuous time, s in 1/s.

Block-scaled form (:func:`region_constraints` with ``scales``): when the closed loop is block
upper triangular without the interconnection (observer-based control: controller block,
observer-error blocks), ``P = diag(P_1, ..., P_k)`` and the decay and disc rates may differ
per block, ``M + M' + 2 diag(a_1 P_1, ..., a_k P_k) < 0``; each diagonal block of the LMI is
then the region condition for that block's eigenvalues, and the whole LMI is a single
(sufficient) certificate for all of them. This is the form of thesis Theorem 2.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cvxpy as cp
import numpy as np


@dataclass(frozen=True)
class PoleRegion:
    """D(a_min, zeta, w_nmax): decay a_min (1/s), damping ratio zeta, natural frequency w_nmax (rad/s).

    Any of the three may be None (no constraint of that kind).
    """

    a_min: float | None = None
    zeta: float | None = None
    w_nmax: float | None = None

    def __post_init__(self):
        if self.a_min is not None and not (math.isfinite(self.a_min) and self.a_min >= 0):
            raise ValueError(f"a_min must be finite and >= 0 (1/s), got {self.a_min}")
        if self.zeta is not None and not (0.0 < self.zeta < 1.0):
            raise ValueError(f"zeta must lie in (0, 1), got {self.zeta}")
        if self.w_nmax is not None and not (math.isfinite(self.w_nmax) and self.w_nmax > 0):
            raise ValueError(f"w_nmax must be finite and > 0 (rad/s), got {self.w_nmax}")
        if self.a_min is not None and self.w_nmax is not None and self.a_min >= self.w_nmax:
            raise ValueError(f"empty region: a_min {self.a_min} >= w_nmax {self.w_nmax}")

    @classmethod
    def parse(cls, text: str) -> "PoleRegion":
        """``"a_min,zeta,w_nmax"``; an empty field or ``-`` means no constraint of that kind."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 3:
            raise ValueError(f"region must be 'a_min,zeta,w_nmax', got {text!r}")
        values = [None if p in ("", "-") else float(p) for p in parts]
        return cls(*values)

    @classmethod
    def from_angle(cls, a_min=None, w_nmax=None, theta=None) -> "PoleRegion":
        """The thesis's (a_min, w_n, theta) form: zeta = cos(theta)."""
        return cls(a_min=a_min, zeta=None if theta is None else math.cos(theta), w_nmax=w_nmax)

    @property
    def theta(self) -> float | None:
        return None if self.zeta is None else math.acos(self.zeta)

    def contains(self, eigenvalues: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Per eigenvalue: inside the region (numpy check, independent of any LMI)."""
        s = np.asarray(eigenvalues, dtype=complex)
        ok = np.ones(s.shape, dtype=bool)
        if self.a_min is not None:
            ok &= s.real <= -self.a_min + tol
        if self.w_nmax is not None:
            ok &= np.abs(s) <= self.w_nmax + tol
        if self.zeta is not None:
            th = self.theta
            ok &= (s.real < 0) & (np.abs(s.imag) <= np.tan(th) * -s.real + tol)
        return ok

    def as_dict(self) -> dict:
        return {"a_min": self.a_min, "zeta": self.zeta, "w_nmax": self.w_nmax}


def characteristic_matrices(region: PoleRegion) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(L, M)`` per constraint of ``region``: ``{s : L + M s + M' conj(s) < 0}`` (Chilali-Gahinet).

    Decay ``L = [2 a_min]``, ``M = [1]``; disc ``L = -w_nmax I_2``, ``M = [[0, 1], [0, 0]]``;
    sector ``L = 0``, ``M = [[sin th, cos th], [-cos th, sin th]]``. ``Acl`` has its eigenvalues in
    the region iff some ``P > 0`` gives ``kron(L, P) + kron(M, Acl P) + kron(M', P Acl') < 0``
    for every pair (the forms of the module docstring; for ``Acl'`` with ``X`` in place of ``P``
    the same pairs give the ``X``-forms Algorithm OC uses).
    """
    pairs = []
    if region.a_min is not None:
        pairs.append((np.array([[2.0 * region.a_min]]), np.array([[1.0]])))
    if region.w_nmax is not None:
        pairs.append((-region.w_nmax * np.eye(2), np.array([[0.0, 1.0], [0.0, 0.0]])))
    if region.zeta is not None:
        s, c = math.sin(region.theta), math.cos(region.theta)
        pairs.append((np.zeros((2, 2)), np.array([[s, c], [-c, s]])))
    return pairs


def _sym(x):
    return (x + x.T) / 2


def region_constraints(
    M, P, blocks: list[tuple[int, PoleRegion]] | PoleRegion, eps: float = 1e-7
) -> list:
    """cvxpy constraints placing eig(Acl) in the region(s), with ``M = Acl P``.

    ``blocks`` is one region for the whole matrix, or a list of ``(size, region)`` for the
    block-scaled form (``P`` block diagonal with those block sizes). The sector uses the
    smallest half-angle of the blocks (it cannot be scaled per block).
    """
    k = M.shape[0]
    if isinstance(blocks, PoleRegion):
        blocks = [(k, blocks)]
    if sum(size for size, _ in blocks) != k:
        raise ValueError("region block sizes do not add up to the matrix size")
    cons = []
    eye = np.eye(k)
    decay = [r.a_min for _, r in blocks]
    if any(a is not None for a in decay):
        cons.append(_sym(M + M.T + 2 * _scaled(P, blocks, [a or 0.0 for a in decay])) << -eps * eye)
    radii = [r.w_nmax for _, r in blocks]
    if any(w is not None for w in radii):
        if any(w is None for w in radii):
            raise ValueError("a disc region must be given for every block or none")
        RP = _scaled(P, blocks, radii)
        cons.append(_sym(cp.bmat([[-RP, M], [M.T, -RP]])) << -eps * np.eye(2 * k))
    thetas = [r.theta for _, r in blocks if r.theta is not None]
    if thetas:
        th = min(thetas)
        s, c = math.sin(th), math.cos(th)
        S = M + M.T
        cons.append(_sym(cp.bmat([[s * S, c * (M - M.T)], [c * (M.T - M), s * S]])) << -eps * np.eye(2 * k))
    return cons


def _scaled(P, blocks, factors):
    """diag(f_1 I, ..., f_k I) @ P, symmetric because P is block diagonal by ``blocks``."""
    if len(set(factors)) == 1:
        return factors[0] * P
    d = np.concatenate([np.full(size, f) for (size, _), f in zip(blocks, factors)])
    return np.diag(d) @ P


def region_residual(Acl: np.ndarray, P: np.ndarray, blocks, ) -> float:
    """Largest eigenvalue of the region LMIs in numpy (negative: certified)."""
    k = Acl.shape[0]
    if isinstance(blocks, PoleRegion):
        blocks = [(k, blocks)]
    M = Acl @ P
    worst = -np.inf
    decay = [r.a_min for _, r in blocks]
    if any(a is not None for a in decay):
        D = np.diag(np.concatenate([np.full(s, a or 0.0) for (s, _), a in zip(blocks, decay)]))
        worst = max(worst, np.linalg.eigvalsh(_np_sym(M + M.T + 2 * D @ P)).max())
    radii = [r.w_nmax for _, r in blocks]
    if all(w is not None for w in radii):
        R = np.diag(np.concatenate([np.full(s, w) for (s, _), w in zip(blocks, radii)]))
        worst = max(worst, np.linalg.eigvalsh(_np_sym(np.block([[-R @ P, M], [M.T, -R @ P]]))).max())
    thetas = [r.theta for _, r in blocks if r.theta is not None]
    if thetas:
        th = min(thetas)
        S = M + M.T
        L = np.block([[math.sin(th) * S, math.cos(th) * (M - M.T)], [math.cos(th) * (M.T - M), math.sin(th) * S]])
        worst = max(worst, np.linalg.eigvalsh(_np_sym(L)).max())
    return float(worst)


def _np_sym(x: np.ndarray) -> np.ndarray:
    return (x + x.T) / 2
