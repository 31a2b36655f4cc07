"""The seam between the supervisor and a controller: one small ABC per controller kind.

A kernel turns measurements ``y`` and setpoints ``r`` (engineering units of the bound
signals, one per input binding) into raw outputs ``u_raw`` (units of the bound actuator
signals, absolute, not deviations). The supervisor limits, overrides or replaces that output
and then tells every kernel, active or on standby, what was actually applied, so each one can
track it. That is what makes switching between kernels bumpless whatever their kind.

Contract, per cycle, for every kernel the supervisor holds:

1. ``repair(poisoned)`` once (restart non-finite internal states, name the outputs hit);
2. ``step(y, r)`` one or more times: it does **not** advance the state, so two calls in the
   same cycle return the same output (the supervisor re-steps after :meth:`align`);
3. ``commit(u_applied)`` exactly once, with the output the plant was sent.

The vectors a kernel is given (``y``, ``r``, ``u_applied``) may be views of the supervisor's
and the executor's own buffers: a kernel reads them during the call, and never writes them
or keeps a reference to them. No method allocates after construction, and none raises in the loop: a kernel reports trouble
through a non-finite output (a NUMERICAL fault) or through :attr:`safe_move` (it fell back to a
preplanned move this cycle, for example an MPC whose QP solver did not converge).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class ControllerKernel(ABC):
    """One coefficient set's controller, as the supervisor drives it."""

    #: Measurements in (input bindings) and actuator outputs (output bindings).
    n_inputs: int
    n_outputs: int
    #: This cycle's kernel fell back to a preplanned safe move (always False for LTI).
    safe_move: bool = False
    #: Solver statistics of the last step (0 for kernels without a solver).
    solver_iterations: int = 0
    solver_status: int = 0
    solve_time_s: float = 0.0

    @abstractmethod
    def step(self, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Raw output for measurements ``y`` and setpoints ``r``; an internal buffer.

        Invalid measurements arrive replaced by their setpoint (zero error).
        """

    @abstractmethod
    def commit(self, u_applied: np.ndarray) -> None:
        """Advance the state with the output actually applied this cycle."""

    @abstractmethod
    def align(self, u_target: np.ndarray, y: np.ndarray, r: np.ndarray) -> float:
        """Move the state so that ``step(y, r)`` returns ``u_target`` as closely as it can.

        Returns the largest remaining ``|u_raw - u_target|`` over the outputs (0 when exact).
        LTI: the smallest (2-norm) state correction. Incremental kinds (MPC) set their previous
        input to ``u_target`` and leave their estimate alone (it estimates the plant, not the
        controller); their residual is the next move, bounded by ``du_max``.
        """

    @abstractmethod
    def repair(self, poisoned_outputs: np.ndarray) -> bool:
        """Restart non-finite internal state; mark the outputs it feeds in ``poisoned_outputs``
        (read only when it returns True); True if any."""

    @abstractmethod
    def reset(self) -> None:
        """Back to the initial state (output ``u0`` at zero error)."""
