"""The thesis's own controllers for the boiler-header plant (its chapters 3 and 4), as state space.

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


# Chapter 4, the z-domain decentralized controller (Ts = 6 s), as printed, taken as
# u_i = K_ii(z) e_i with e = setpoint - y: numerator and denominator in descending powers of z.
CH4_TS = 6.0
CH4_Z_DOMAIN = (
    ((60.64, -41.41, -91.75, 72.96), (1.0, -1.875, 0.8786, 0.0)),
    ((0.0003238, -0.0009514, 0.0009314, -0.0003039), (1.0, -2.97, 2.941, -0.9708)),
    ((-0.02555, -0.006817, -0.01441, 2.1e-4), (1.0, -0.008143, 0.001135, 0.0)),
)


def ch4_z_domain() -> dict:
    """``A, B, C, D`` (error form) of the printed K(z) = diag(K11, K22, K33).

    Each printed transfer function is realized once by scipy's ``tf2ss`` and the three are
    stacked block-diagonally. The printed polynomials are the source here, not a design choice:
    this controller exists to be checked (its K22 has poles at |z| = 1.018 from four-digit
    rounding), and is never emitted as declared stable.
    """
    from scipy.linalg import block_diag
    from scipy.signal import tf2ss

    blocks = [tf2ss(num, den) for num, den in CH4_Z_DOMAIN]
    A = block_diag(*[b[0] for b in blocks])
    B = block_diag(*[b[1] for b in blocks])
    C = block_diag(*[b[2] for b in blocks])
    D = np.diag([float(b[3][0, 0]) for b in blocks])
    return {"A": A, "B": B, "C": C, "D": D}
