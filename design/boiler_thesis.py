"""The thesis's own controllers for the boiler-header plant (digest 3c), as state space.

Chapter 3, partial overlapping (continuous, s-domain, ``u = K(s) dy`` in deviation variables,
loop order u1 feedwater, u2 firing rate, u3 spray against level, header pressure, steam
temperature; the sign is the one under which the linearized plant's closed loop is closest to
stable, see docs/lmi.md):

    K11 = (-11.97 s - 13.05) / (s + 1.134)    K22 = (61.08 s + 74.81) / (s + 1.227)
    K23 = (-113.5 s - 139.3) / (s + 1.227)    K33 = (-3.797 s - 6.506) / (s + 1.227)

Each entry is a first-order section ``(b1 s + b0)/(s + a) = b1 + (b0 - a b1)/(s + a)``,
realized with one state of its own (parallel form), so no polynomial is formed.
"""

from __future__ import annotations

import numpy as np

# (output i, measurement j, b1, b0, a) per nonzero entry K_ij
CH3_PARTIAL_OVERLAPPING = (
    (0, 0, -11.97, -13.05, 1.134),
    (1, 1, 61.08, 74.81, 1.227),
    (1, 2, -113.5, -139.3, 1.227),
    (2, 2, -3.797, -6.506, 1.227),
)


def first_order_sections(entries, m: int = 3, p: int = 3) -> dict:
    """``Ak, Bk, Ck, Dk`` of a matrix of first-order sections, one state per entry."""
    n = len(entries)
    Ak, Bk, Ck, Dk = np.zeros((n, n)), np.zeros((n, p)), np.zeros((m, n)), np.zeros((m, p))
    for k, (i, j, b1, b0, a) in enumerate(entries):
        Ak[k, k] = -a
        Bk[k, j] = 1.0
        Ck[i, k] = b0 - a * b1
        Dk[i, j] += b1
    return {"Ak": Ak, "Bk": Bk, "Ck": Ck, "Dk": Dk}


def ch3_partial_overlapping() -> dict:
    return first_order_sections(CH3_PARTIAL_OVERLAPPING)
