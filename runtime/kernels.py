"""The kernel for a validated coefficient set, by its kind (the factory apart from the ABC in
:mod:`runtime.kernel`, which the kernels themselves import)."""

from __future__ import annotations

from protocol.coefficients import CoefficientSet
from runtime.kernel import ControllerKernel
from runtime.lti import LtiKernel
from runtime.mpc import MpcKernel
from runtime.qp import QpConfig


def make_kernel(coeffs: CoefficientSet, qp: QpConfig | None = None) -> ControllerKernel:
    """``lti`` -> LtiKernel, ``laguerre_mpc`` -> MpcKernel (``qp``: its QP configuration; None:
    DAQP with a 1 ms budget and the clamped fallback)."""
    if coeffs.kind == "lti":
        return LtiKernel(coeffs)
    if coeffs.kind == "laguerre_mpc":
        return MpcKernel(coeffs, qp)
    raise ValueError(f"no runtime kernel for coefficient kind {coeffs.kind!r}")
