"""The closed loop of a linear plant with a linear controller, for the independent checks.

Plant ``(A, B, C, D)``, controller ``xk+ = Ak xk + Bk y``, ``u = Ck xk + Dk y`` (the same
algebra in continuous and in discrete time); states ``(x, xk)``. A plant feedthrough ``D``
closes an algebraic loop, solved exactly.
"""

from __future__ import annotations

import numpy as np

from protocol.closed_loop import closed_loop_matrix  # noqa: F401  (the one definition; design's checks use it)

# A discrete loop counts as asymptotically stable when its spectral radius is below
# 1 - SCHUR_MARGIN. An eigenvalue at exactly 1 (an integrator nothing controls) comes out of
# eigvals as 1 +- 1e-13 or so, on either side depending on the BLAS kernels, so the decision
# needs a margin far above that rounding and far below any designed pole (1 - 1e-6 per sample
# is a time constant of a million samples).
SCHUR_MARGIN = 1e-6


def schur_stable(rho: float) -> bool:
    """True when a discrete loop of spectral radius ``rho`` is stable with the margin."""
    return bool(rho < 1.0 - SCHUR_MARGIN)


def schur_refusal(what: str, rho: float) -> str:
    """The reason a loop of spectral radius ``rho`` is refused, with the margin."""
    return (f"{what} has spectral radius {rho:.15g}, not below 1 - {SCHUR_MARGIN:g} (the stability margin): "
            "not asymptotically stable")


def sampled_feedthrough(A, B, C, D):
    """A sampled plant whose measurement at ``t_k`` sees the input held since ``t_(k-1)``
    (``y(k) = C x(k) + D u(k-1)``), as a plant without feedthrough: the held input is a state.
    This is how a plant on the bus answers (it samples before the new command arrives), and
    what the closed-loop checks must use; without feedthrough the plant is returned as is."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    if not np.any(D):
        return A, B, C, D
    n, m = B.shape
    # x(k+1) = A x(k) + B u(k); the held state h(k+1) = u(k), so y(k) = C x(k) + D h(k).
    Ah = np.block([[A, np.zeros((n, m))], [np.zeros((m, n)), np.zeros((m, m))]])
    Bh = np.vstack([B, np.eye(m)])
    Ch = np.hstack([C, D])
    return Ah, Bh, Ch, np.zeros_like(D)


def from_error_form(A, B, C, D, held=None) -> dict:
    """A coefficient-file controller (input ``e = setpoint - y``) in the ``u = ... y`` form.

    ``held``: outputs whose loop is opened (its command frozen); their rows of C and D are
    zeroed, while the controller's own state keeps integrating its input.
    """
    M = np.eye(C.shape[0]) if held is None else np.diag(~np.asarray(held))
    return {"Ak": A, "Bk": -B, "Ck": M @ C, "Dk": -(M @ D)}
