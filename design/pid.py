"""Discrete PI/PID loops realized as one block-diagonal state-space controller.

Each loop is ``u = Kp (e + (Ts/Ti) sum e + Td D[e])`` with ``e = setpoint - y``:
the integral by the backward rectangle rule (the current error counts), the derivative as a
backward difference through a first-order filter of time constant ``Td / N``. Every term is a
first-order section, so the realization is parallel form: no polynomial in z is ever formed.
Anti-windup: Hanus conditioning ``Kaw = B D^-1`` per loop (the runtime applies it), which
keeps the state what it would be had the loop produced the applied, clamped output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PidTuning:
    """One loop's tuning. Units: Kp in output units per input unit; Ti, Td in s.

    ``Ti = inf`` removes the integral, ``Td = 0`` the derivative. ``N`` bounds the derivative
    gain at high frequency (filter time constant ``Td / N``).
    """

    Kp: float
    Ti: float = math.inf
    Td: float = 0.0
    N: float = 10.0

    def __post_init__(self):
        for name in ("Kp", "Ti", "Td", "N"):
            value = getattr(self, name)
            if math.isnan(value):
                raise ValueError(f"{name} is NaN")
        if self.Kp == 0 or not math.isfinite(self.Kp):
            raise ValueError(f"Kp must be finite and non-zero (its sign sets the loop's action), got {self.Kp}")
        if not self.Ti > 0:
            raise ValueError(f"Ti must be > 0 s (inf for no integral), got {self.Ti}")
        if self.Td < 0 or not math.isfinite(self.Td):
            raise ValueError(f"Td must be finite and >= 0 s, got {self.Td}")
        if not self.N > 0:
            raise ValueError(f"N must be > 0, got {self.N}")


@dataclass(frozen=True)
class DiscreteLti:
    """x(k+1) = A x + B e + Kaw (u_applied - u_raw); u_raw = C x + D e (deviation)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Kaw: np.ndarray


def pid_section(t: PidTuning, Ts: float) -> DiscreteLti:
    """One SISO loop: 0, 1 or 2 states (integrator, derivative filter)."""
    if not Ts > 0:
        raise ValueError(f"Ts must be > 0 s, got {Ts}")
    a_diag, b_col, c_row = [], [], []
    d = t.Kp
    if math.isfinite(t.Ti):
        ki = t.Kp * Ts / t.Ti
        a_diag.append(1.0)
        b_col.append(1.0)
        c_row.append(ki)
        d += ki
    if t.Td > 0:
        tf = t.Td / t.N
        pole = tf / (tf + Ts)
        kd = t.Kp * t.Td / (tf + Ts)
        a_diag.append(pole)
        b_col.append(1.0)
        c_row.append(kd * (pole - 1.0))
        d += kd
    n = len(a_diag)
    A = np.diag(a_diag) if n else np.zeros((0, 0))
    B = np.array(b_col).reshape(n, 1)
    C = np.array(c_row).reshape(1, n)
    D = np.array([[d]])
    Kaw = B / d
    if n and np.max(np.abs(np.linalg.eigvals(A - Kaw @ C))) >= 1.0:
        # Hanus conditioning is unstable here (a strong derivative); fall back to tracking
        # on the integrator alone with Astrom's tracking time Tt = sqrt(Ti Td).
        Kaw = np.zeros((n, 1))
        if math.isfinite(t.Ti):
            tt = math.sqrt(t.Ti * t.Td)
            Kaw[0, 0] = t.Ti / (tt * t.Kp)
    return DiscreteLti(A=A, B=B, C=C, D=D, Kaw=Kaw)


def decentralized_pid(tunings: list[PidTuning], Ts: float) -> DiscreteLti:
    """Loop i maps input i to output i; the sections are stacked block-diagonally."""
    sections = [pid_section(t, Ts) for t in tunings]
    n = sum(s.A.shape[0] for s in sections)
    m = len(sections)
    A, B, C = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, n))
    D, Kaw = np.zeros((m, m)), np.zeros((n, m))
    row = 0
    for i, s in enumerate(sections):
        k = s.A.shape[0]
        A[row : row + k, row : row + k] = s.A
        B[row : row + k, i : i + 1] = s.B
        C[i : i + 1, row : row + k] = s.C
        Kaw[row : row + k, i : i + 1] = s.Kaw
        D[i, i] = s.D[0, 0]
        row += k
    return DiscreteLti(A=A, B=B, C=C, D=D, Kaw=Kaw)
