"""Discrete Laguerre networks (after L. Wang 2004): the basis of the input moves.

With pole ``a`` (``0 <= a < 1``), ``beta = 1 - a^2`` and ``N`` terms, the network's vector
``L(k) = [l_1(k), ..., l_N(k)]'`` obeys ``L(k+1) = Al L(k)`` from
``L(0) = sqrt(beta) [1, -a, a^2, ..., (-a)^(N-1)]'``, where ``Al`` is lower-triangular
Toeplitz with ``a`` on the diagonal and ``(-a)^(i-j-1) beta`` at row ``i > j``. In z,
``l_i(z) = sqrt(beta) / (1 - a z^-1) ((z^-1 - a) / (1 - a z^-1))^(i-1)``.

The functions are orthonormal over ``k = 0..inf``: ``sum_k L(k) L(k)' = I``. Because
``L(k) = Al^k L(0)``, that sum is the solution of ``P = Al P Al' + L(0) L(0)'``, so
orthonormality is the exact algebraic identity ``Al Al' + L(0) L(0)' = I``
(:meth:`LaguerreNetwork.orthonormality_residual`). ``a = 0`` gives unit pulses
(``l_i(k) = 1`` at ``k = i - 1``): the classic MPC with ``N`` free moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.errors import ConfigurationError

N_MAX = 64  # terms per input; Wang's practice is 3..10, the thesis's N = 50 adds nothing


class LaguerreError(ConfigurationError):
    """A Laguerre parameter was rejected; ``field`` names it (``a``, ``N``, ``steps``)."""


@dataclass(frozen=True)
class LaguerreNetwork:
    """One input's network: pole ``a`` in [0, 1), ``N`` terms (1..64)."""

    a: float
    N: int

    def __post_init__(self):
        if isinstance(self.a, bool) or not isinstance(self.a, (int, float)) or not math.isfinite(self.a):
            raise LaguerreError("a", f"must be a finite number, got {self.a!r}")
        if not 0.0 <= self.a < 1.0:
            raise LaguerreError("a", f"pole must satisfy 0 <= a < 1, got {self.a!r}")
        if isinstance(self.N, bool) or not isinstance(self.N, (int, np.integer)) or not 1 <= self.N <= N_MAX:
            raise LaguerreError("N", f"number of terms must be an integer in 1..{N_MAX}, got {self.N!r}")
        object.__setattr__(self, "a", float(self.a))
        object.__setattr__(self, "N", int(self.N))

    @property
    def beta(self) -> float:
        return 1.0 - self.a * self.a

    @property
    def Al(self) -> np.ndarray:
        """The N x N state matrix of the network, ``L(k+1) = Al L(k)``."""
        a, N = self.a, self.N
        out = np.zeros((N, N))
        for i in range(N):
            out[i, i] = a
            for j in range(i):
                out[i, j] = (-a) ** (i - j - 1) * self.beta
        return out

    @property
    def L0(self) -> np.ndarray:
        """``L(0) = sqrt(beta) [1, -a, ..., (-a)^(N-1)]'`` (N entries)."""
        return math.sqrt(self.beta) * (-self.a) ** np.arange(self.N)

    def functions(self, steps: int) -> np.ndarray:
        """``steps x N``: row k is ``L(k)'``, k = 0..steps-1."""
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise LaguerreError("steps", f"must be an integer >= 1, got {steps!r}")
        Al = self.Al
        out = np.empty((int(steps), self.N))
        out[0] = self.L0
        for k in range(1, int(steps)):
            out[k] = Al @ out[k - 1]
        return out

    def cumulative(self, steps: int) -> np.ndarray:
        """``steps x N``: row m is ``sum_{i=0}^{m} L(i)'`` (the input change after m+1 moves)."""
        return np.cumsum(self.functions(steps), axis=0)

    def orthonormality_residual(self) -> float:
        """``max |Al Al' + L(0) L(0)' - I|``: 0 up to round-off for an orthonormal network."""
        Al, L0 = self.Al, self.L0
        return float(np.max(np.abs(Al @ Al.T + np.outer(L0, L0) - np.eye(self.N))))

    def truncation_residual(self, steps: int) -> float:
        """``max |sum_{k<steps} L(k) L(k)' - I|``: how much of the basis has not decayed by ``steps``."""
        L = self.functions(steps)
        return float(np.max(np.abs(L.T @ L - np.eye(self.N))))
