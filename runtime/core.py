"""The control update of one cycle, with no I/O: measurements in, applied outputs out.

Per output (loop) the mode is AUTO while every input it depends on is valid, FALLBACK (hold
the last applied output) otherwise or when the controller produced a non-finite value.
A held loop still drives its controller with zero error and its held output through the
anti-windup path, so the controller state tracks the applied output and the return to AUTO
is bumpless. Loop failure handling in full (MANUAL, safe values, fallback controllers,
commands) is the supervisor's job; this is the minimal safe behaviour it builds on.
"""

from __future__ import annotations

import numpy as np

from protocol.coefficients import CoefficientSet
from runtime.limits import OutputLimiter
from runtime.lti import LtiKernel
from runtime.modes import Fault, LoopMode


def input_dependency(coeffs: CoefficientSet) -> np.ndarray:
    """Boolean m x p matrix: output j depends on input i (through D or through the states)."""
    c = coeffs.controller
    n = c.A.shape[0]
    reach = np.abs(c.B) > 0  # states reached from each input
    a = np.abs(c.A) > 0
    for _ in range(n):
        reach = reach | ((a.astype(int) @ reach.astype(int)) > 0)
    through_states = (np.abs(c.C).astype(bool).astype(int) @ reach.astype(int)) > 0 if n else False
    return (np.abs(c.D) > 0) | through_states


class LoopCore:
    """Controller kernel + limits + per-loop modes for one coefficient set."""

    def __init__(self, coeffs: CoefficientSet):
        self.coeffs = coeffs
        self.kernel = LtiKernel(coeffs)
        self.limiter = OutputLimiter(coeffs.u_min, coeffs.u_max, coeffs.du_max)
        self._dep = input_dependency(coeffs)
        m, p = len(coeffs.outputs), len(coeffs.inputs)
        self.setpoints = np.array(coeffs.setpoints)
        self.u = np.array(coeffs.u0)  # applied output, starts at the operating point
        self.modes = np.full(m, LoopMode.AUTO, dtype=np.int8)
        self.faults = np.zeros(m, dtype=np.int16)
        self._e = np.zeros(p)
        self._u_next = np.zeros(m)
        self._held = np.zeros(m, dtype=bool)
        self._bad_in = np.zeros(p, dtype=bool)

    def update(
        self, y: np.ndarray, valid: np.ndarray, integrity_error: np.ndarray, timeout: np.ndarray
    ) -> np.ndarray:
        """One control update; returns the applied outputs (an internal buffer)."""
        np.subtract(self.setpoints, y, out=self._e)
        np.logical_not(valid, out=self._bad_in)
        self._e[self._bad_in] = 0.0
        u_raw = self.kernel.step(self._e)
        self.limiter.apply(u_raw, self.u, out=self._u_next)
        # A loop holds when an input it depends on is invalid or its output is not finite.
        np.any(self._dep & self._bad_in, axis=1, out=self._held)
        nonfinite = ~np.isfinite(u_raw)
        self._held |= nonfinite
        self._u_next[self._held] = self.u[self._held]
        if nonfinite.any():
            # The state may already be poisoned; restart it from zero (u0 at zero error)
            # rather than let NaN propagate through the anti-windup path.
            self.kernel.reset()
        else:
            self.kernel.commit(self._u_next)
        self.u[:] = self._u_next
        self._update_status(timeout, integrity_error, nonfinite)
        return self.u

    def _update_status(self, timeout, integrity_error, nonfinite) -> None:
        self.modes[:] = np.where(self._held, LoopMode.FALLBACK, LoopMode.AUTO)
        t = np.any(self._dep & timeout, axis=1)
        i = np.any(self._dep & integrity_error, axis=1)
        self.faults[:] = (
            np.where(t, int(Fault.SENSOR_TIMEOUT), 0)
            | np.where(i, int(Fault.INTEGRITY), 0)
            | np.where(nonfinite, int(Fault.NUMERICAL), 0)
        )
