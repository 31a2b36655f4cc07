"""Discretization of continuous state-space models, and the float32 realization check.

Everything stays in state space: ``x(k+1) = A x(k) + B u(k)``, ``y(k) = C x(k) + D u(k)``
with sample period ``Ts`` in s. No transfer-function polynomial is ever formed, because the
roots of a polynomial with clustered roots move far under coefficient rounding (the
thesis's chapter-4 K22) while a state-space realization's eigenvalues move by about the rounding itself.

Methods (``method`` strings):

- ``"zoh"``: zero-order hold, exact for piecewise-constant inputs (plants).
- ``"tustin"``: bilinear, ``s = (2/Ts) (z - 1)/(z + 1)`` (controllers).
- ``"tustin-prewarp:W"``: bilinear prewarped at ``W`` rad/s, ``0 < W < pi/Ts``,
  ``s = (W / tan(W Ts/2)) (z - 1)/(z + 1)``, so the discrete frequency response at
  ``z = exp(j W Ts)`` equals the continuous one at ``s = j W`` exactly. Computed as the plain
  bilinear map with the equivalent period ``2 tan(W Ts/2) / W``.
- ``"direct"``: only for a :class:`DiscreteSystem` designed in discrete time.

``balance=True`` applies the diagonal similarity of ``scipy.linalg.matrix_balance`` to the
discrete A (``A -> T^-1 A T``, ``B -> T^-1 B``, ``C -> C T``): the transfer function is
unchanged, the entries' magnitudes are evened out, and because the scaling is by powers of
two and never permutes, it adds no rounding and keeps a block-diagonal (decentralized)
controller block-diagonal with its states in place.

**float32 rule** (:func:`float32_check`). The runtime may hold the coefficients in float32.
The check rounds A to float32, takes its eigenvalues in float64, and pairs each with its
float64 eigenvalue (minimum total distance). An eigenvalue of the float64 A within 1e-9 of the
unit circle is an *integrator* (below float32's resolution, u32 = 2^-24 = 6e-8, it cannot be
told from one). The realization (or one block of it) is ``ok`` when

1. every float64 eigenvalue is an integrator or lies inside ``|z| < 1 - margin``, and
2. every float32 eigenvalue paired with an integrator has ``|z| <= 1 + 4 u32 ||A||_F``
   (``||A||_F`` at least 1): the first-order move of an eigenvalue of a perfectly
   conditioned (normal) matrix under float32 rounding of its entries. A larger outward move
   means the realization amplifies rounding, and is reported. Every other float32 eigenvalue
   must satisfy ``|z| < 1 - margin``.

Without integrators this is "float32 spectral radius < 1 - margin", with the float64 design
itself held to the same margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.linalg
from scipy.optimize import linear_sum_assignment
from scipy.signal import cont2discrete

from protocol.errors import ConfigurationError

U32 = 2.0**-24  # float32 unit roundoff
INTEGRATOR_TOL = 1e-9  # |1 - |z|| below which a float64 eigenvalue counts as an integrator
PREWARP = "tustin-prewarp:"


class DiscretizeError(ConfigurationError):
    """An argument was rejected; ``field`` (also ``path``) names it (``$.Ts``, ``$.method``, ``$.blocks[1]``)."""

    @property
    def path(self) -> str:
        """The JSON path, ``field`` under its historical name."""
        return self.field


@dataclass(frozen=True, eq=False)  # eq=False: arrays have no single truth value
class DiscreteSystem:
    """``x(k+1) = A x + B u``, ``y = C x + D u``; ``Ts`` in s; ``method`` as in the module doc.

    Arrays are read-only float64 copies. Zero states are allowed (a static gain).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float
    method: str

    def __post_init__(self):
        arrays = _check_state_space(self.A, self.B, self.C, self.D)
        for name, M in zip("ABCD", arrays):
            object.__setattr__(self, name, _frozen(M))
        object.__setattr__(self, "Ts", _check_ts(self.Ts))
        _parse_method(self.method, self.Ts, allow_direct=True)


@dataclass(frozen=True)
class BlockCheck:
    """The float32 rule on one diagonal block, states ``start <= k < stop``."""

    states: tuple[int, int]
    rho64: float
    rho32: float
    integrators: int
    ok: bool
    reason: str  # "" when ok, else the worst failure


@dataclass(frozen=True)
class Float32Report:
    """Result of :func:`float32_check`. Radii are of A in float64 and rounded to float32.

    ``max_eig_shift`` is the largest distance between paired eigenvalues. ``step_deviation``
    is the largest ``max_k |y32(k) - y64(k)| / max_k |y64(k)|`` over the step responses from
    each input to each output (channels with zero response skipped; inf if float32 overflows).
    """

    rho64: float
    rho32: float
    integrators: int
    max_eig_shift: float
    ok: bool
    reason: str
    margin: float
    blocks: tuple[BlockCheck, ...]
    step_deviation: float
    n_samples: int

    @property
    def failing_blocks(self) -> tuple[int, ...]:
        """Indices (into ``blocks``) of the blocks, i.e. loops, that fail."""
        return tuple(i for i, b in enumerate(self.blocks) if not b.ok)


# --- discretization ------------------------------------------------------------------------


def discretize(A: Any, B: Any, C: Any, D: Any, Ts: float, method: str, balance: bool = True) -> DiscreteSystem:
    """Discretize the continuous ``(A, B, C, D)`` with period ``Ts`` (s) by ``method``."""
    A, B, C, D = _check_state_space(A, B, C, D)
    Ts = _check_ts(Ts)
    kind, W = _parse_method(method, Ts, allow_direct=False)
    n = A.shape[0]
    if n == 0:  # a static gain has nothing to discretize
        return DiscreteSystem(A, B, C, D, Ts, method)
    if kind == "zoh":
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), Ts, method="zoh")
    else:
        # Prewarping is the bilinear map with the period that makes tan(W Ts/2) exact at W.
        dt = Ts if W is None else 2.0 * math.tan(W * Ts / 2.0) / W
        pencil = np.eye(n) - (dt / 2.0) * A
        if np.linalg.cond(pencil) > 1.0 / np.finfo(float).eps:
            raise DiscretizeError("$.A", f"has an eigenvalue at 2/T = {2.0 / dt:g} rad/s: the bilinear map is singular")
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), dt, method="bilinear")
    if balance:
        Ad, Bd, Cd = _balance(Ad, Bd, Cd)
    return DiscreteSystem(Ad, Bd, Cd, Dd, Ts, method)


def _balance(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Diagonal power-of-two similarity ``T^-1 A T`` without permutation (states stay put)."""
    Ab, (scale, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return Ab, B / scale[:, None], C * scale[None, :]


def _parse_method(method: Any, Ts: float, allow_direct: bool) -> tuple[str, float | None]:
    if not isinstance(method, str):
        raise DiscretizeError("$.method", f"must be a string, got {type(method).__name__}")
    if method in ("zoh", "tustin") or (allow_direct and method == "direct"):
        return method, None
    if method.startswith(PREWARP):
        try:
            W = float(method[len(PREWARP):])
        except ValueError:
            raise DiscretizeError("$.method", f"prewarp frequency in {method!r} is not a number") from None
        if not 0.0 < W < math.pi / Ts:  # also rejects NaN
            raise DiscretizeError(
                "$.method", f"prewarp frequency must satisfy 0 < W < pi/Ts = {math.pi / Ts:g} rad/s, got {W!r}"
            )
        return "tustin", W
    known = "'zoh', 'tustin', 'tustin-prewarp:W'" + (", 'direct'" if allow_direct else "")
    raise DiscretizeError("$.method", f"unknown method {method!r}; known: {known}")


def _check_ts(Ts: Any) -> float:
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float)) or not math.isfinite(Ts) or Ts <= 0:
        raise DiscretizeError("$.Ts", f"sample period must be a finite number > 0 s, got {Ts!r}")
    return float(Ts)


def _check_state_space(A: Any, B: Any, C: Any, D: Any) -> tuple[np.ndarray, ...]:
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    for name, M in zip("ABCD", (A, B, C, D)):
        if M.ndim != 2:
            raise DiscretizeError(f"$.{name}", f"must be a matrix, got {M.ndim} dimensions")
        if not np.all(np.isfinite(M)):
            raise DiscretizeError(f"$.{name}", "has non-finite entries")
    n = A.shape[0]
    if A.shape != (n, n):
        raise DiscretizeError("$.A", f"must be square, got {A.shape[0]} x {A.shape[1]}")
    if B.shape[0] != n:
        raise DiscretizeError("$.B", f"expected {n} rows (one per state), got {B.shape[0]}")
    if C.shape[1] != n:
        raise DiscretizeError("$.C", f"expected {n} columns (one per state), got {C.shape[1]}")
    if D.shape != (C.shape[0], B.shape[1]):
        raise DiscretizeError("$.D", f"expected {C.shape[0]} x {B.shape[1]}, got {D.shape[0]} x {D.shape[1]}")
    return A, B, C, D


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# --- float32 check -------------------------------------------------------------------------


def float32_check(
    system: DiscreteSystem,
    margin: float = 1e-3,
    blocks: Sequence[tuple[int, int]] | None = None,
    n_samples: int = 1000,
) -> Float32Report:
    """Check that ``system`` survives float32 coefficients (rule in the module docstring).

    ``blocks`` are the loops' state ranges ``(start, stop)``, half-open like slices, of a
    block-diagonal controller; each is checked alone. ``n_samples`` is the length of the step
    responses compared in float64 and in float32 arithmetic.
    """
    if not isinstance(system, DiscreteSystem):
        raise DiscretizeError("$", f"expected a DiscreteSystem, got {type(system).__name__}")
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin < 1.0:
        raise DiscretizeError("$.margin", f"must satisfy 0 <= margin < 1, got {margin!r}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
        raise DiscretizeError("$.n_samples", f"must be an integer >= 1, got {n_samples!r}")
    ranges = _check_blocks(system.A, blocks or ())
    whole = _spectrum(system.A, margin)
    return Float32Report(
        rho64=whole.rho64, rho32=whole.rho32, integrators=whole.integrators,
        max_eig_shift=_max_shift(system.A), ok=whole.ok, reason=whole.reason, margin=float(margin),
        blocks=tuple(_block_check(system.A, r, margin) for r in ranges),
        step_deviation=_step_deviation(system, n_samples), n_samples=n_samples,
    )


def _check_blocks(A: np.ndarray, blocks: Sequence[Any]) -> tuple[tuple[int, int], ...]:
    n = A.shape[0]
    out: list[tuple[int, int]] = []
    for i, block in enumerate(blocks):
        path = f"$.blocks[{i}]"
        try:
            start, stop = block
        except (TypeError, ValueError):
            raise DiscretizeError(path, f"must be a (start, stop) pair, got {block!r}") from None
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (start, stop)):
            raise DiscretizeError(path, f"start and stop must be integers, got {block!r}")
        if not 0 <= start < stop <= n:
            raise DiscretizeError(path, f"must satisfy 0 <= start < stop <= {n}, got ({start}, {stop})")
        for j, (s, e) in enumerate(out):
            if start < e and s < stop:
                raise DiscretizeError(path, f"overlaps blocks[{j}] = ({s}, {e})")
        inside = np.zeros(n, dtype=bool)
        inside[start:stop] = True
        # Only an uncoupled block's eigenvalues are eigenvalues of A (and a loop of its own).
        if np.any(A[np.ix_(inside, ~inside)]) or np.any(A[np.ix_(~inside, inside)]):
            raise DiscretizeError(path, f"A couples states {start}..{stop - 1} to other states: not a diagonal block")
        out.append((int(start), int(stop)))
    return tuple(out)


@dataclass(frozen=True)
class _Spectrum:
    rho64: float
    rho32: float
    integrators: int
    ok: bool
    reason: str


def _paired_eigenvalues(A64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues of A and of A rounded to float32 (computed in float64), paired up."""
    A32 = A64.astype(np.float32).astype(np.float64)
    l64, l32 = np.linalg.eigvals(A64), np.linalg.eigvals(A32)
    _, cols = linear_sum_assignment(np.abs(l64[:, None] - l32[None, :]))
    return l64, l32[cols]


def _max_shift(A: np.ndarray) -> float:
    if A.shape[0] == 0:
        return 0.0
    l64, l32 = _paired_eigenvalues(A)
    return float(np.max(np.abs(l32 - l64)))


def _spectrum(A: np.ndarray, margin: float) -> _Spectrum:
    if A.shape[0] == 0:
        return _Spectrum(0.0, 0.0, 0, True, "")
    l64, l32 = _paired_eigenvalues(A)
    r64, r32 = np.abs(l64), np.abs(l32)
    integrator = np.abs(r64 - 1.0) <= INTEGRATOR_TOL
    bound = 1.0 + 4.0 * U32 * max(1.0, float(np.linalg.norm(A)))
    inside = 1.0 - margin
    failures = []
    for k in np.argsort(-np.maximum(r64, r32)):  # worst first
        if integrator[k]:
            if r32[k] > bound:
                failures.append(
                    f"float32 moves the integrator at {_z(l64[k])} to |z| = {r32[k]:.9g}, "
                    f"beyond the rounding bound {bound:.9g}"
                )
        elif r64[k] >= inside:
            failures.append(f"eigenvalue {_z(l64[k])} has |z| = {r64[k]:.6g} >= 1 - margin = {inside:g} in float64")
        elif r32[k] >= inside:
            failures.append(
                f"float32 moves eigenvalue {_z(l64[k])} (|z| = {r64[k]:.6g}) to |z| = {r32[k]:.6g} "
                f">= 1 - margin = {inside:g}"
            )
    return _Spectrum(
        rho64=float(r64.max()), rho32=float(r32.max()), integrators=int(integrator.sum()),
        ok=not failures, reason=failures[0] if failures else "",
    )


def _z(z: complex) -> str:
    return f"{z.real:.6g}{z.imag:+.6g}j" if z.imag else f"{z.real:.6g}"


def _block_check(A: np.ndarray, states: tuple[int, int], margin: float) -> BlockCheck:
    start, stop = states
    s = _spectrum(A[start:stop, start:stop], margin)
    return BlockCheck(states, s.rho64, s.rho32, s.integrators, s.ok, s.reason)


def _step_responses(system: DiscreteSystem, n_samples: int, dtype: type) -> np.ndarray:
    """``Y[k, i, j]``: output i at sample k after a unit step on input j, in ``dtype`` arithmetic."""
    A, B, C, D = (M.astype(dtype) for M in (system.A, system.B, system.C, system.D))
    X = np.zeros(B.shape, dtype=dtype)  # one column per input: all step responses at once
    Y = np.empty((n_samples, C.shape[0], B.shape[1]), dtype=dtype)
    for k in range(n_samples):
        Y[k] = C @ X + D
        X = A @ X + B
    return Y


def _step_deviation(system: DiscreteSystem, n_samples: int) -> float:
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable system may overflow float32
        y64 = _step_responses(system, n_samples, np.float64)
        y32 = _step_responses(system, n_samples, np.float32).astype(np.float64)
        peak = np.max(np.abs(y64), axis=0)
        error = np.max(np.abs(y32 - y64), axis=0)
    if not np.all(np.isfinite(error)):
        return math.inf
    live = peak > 0
    return float(np.max(error[live] / peak[live])) if np.any(live) else 0.0
