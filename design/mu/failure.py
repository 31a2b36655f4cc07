"""Loop failure in the linear discrete closed loop: one controller output frozen, then a load step.

Pure numpy on the ZOH-discretized linearization ``x+ = A x + B u + E_d d``,
``y = C x + D u + F_d d`` (deviation variables, ``d`` the measured header load in kg/s) with
a coefficient-file controller in error form (``e = -y`` about the operating point). At
``k = 0`` the plant is at its operating point, output ``held`` freezes at its operating
value (the actuator holds its last command), and the load steps by ``load_step``.

Two stability figures are reported:

- ``spectral_radius``: of the closed loop with the held output's rows of C and D zeroed
  (``design.closed_loop.from_error_form``), leaving out ``drop_states`` (the failed loop's own
  controller states of a decentralized controller: they still integrate their error but act
  on nothing, so they are not part of the loop system);
- ``growth``: the largest plant-output or input deviation over the last quarter of the run
  divided by that over the second quarter (``> 1.5`` means the response keeps growing);
  ``controller_state_growth`` the same for the controller's states (a controller can keep
  its outputs bounded while integrator states ramp in a direction its outputs do not see).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.closed_loop import from_error_form, schur_stable


@dataclass(frozen=True, eq=False)
class FailureRun:
    """Trajectories (``y``, ``u`` deviations per sample) and the stability figures."""

    y: np.ndarray
    u: np.ndarray
    spectral_radius: float
    growth: float
    controller_state_growth: float  # same ratio for the largest controller state (internal drift)

    @property
    def stable_and_bounded(self) -> bool:
        return schur_stable(self.spectral_radius) and self.growth <= 1.5

    def report(self) -> dict:
        return {"spectral_radius": self.spectral_radius, "growth_last_vs_second_quarter": self.growth,
                "stable_and_bounded": self.stable_and_bounded,
                "controller_state_growth_last_vs_second_quarter": self.controller_state_growth,
                "max_abs_y": np.max(np.abs(self.y), axis=0).tolist(),
                "max_abs_u": np.max(np.abs(self.u), axis=0).tolist(),
                "final_y": self.y[-1].tolist(), "final_u": self.u[-1].tolist()}


def frozen_loop_run(plant: dict, controller: dict, held: int | None, load_step: float, steps: int,
                    drop_states: tuple[int, int] | None = None) -> FailureRun:
    """Simulate ``steps`` samples; ``plant``: discrete ``A, B, C, D, E, F``; ``controller``: file form."""
    A, B, C, D, E, F = (np.asarray(plant[k], float) for k in ("A", "B", "C", "D", "E", "F"))
    mask = np.zeros(D.shape[1], bool)
    if held is not None:
        mask[held] = True
    k = from_error_form(*(np.asarray(controller[key], float) for key in ("A", "B", "C", "D")), held=mask)
    Ak, Bk, Ck, Dk = k["Ak"], k["Bk"], k["Ck"], k["Dk"]
    if drop_states is not None:
        keep = np.r_[0:drop_states[0], drop_states[1]:Ak.shape[0]]
        Ak, Bk, Ck = Ak[np.ix_(keep, keep)], Bk[keep], Ck[:, keep]
    n, nk = A.shape[0], Ak.shape[0]
    Fu = np.linalg.inv(np.eye(B.shape[1]) - Dk @ D)  # u = Fu (Dk (C x + F d) + Ck xk)
    # Closed loop z = (x, xk): z+ = M z + N d, y = Py z + Qy d, u = Pu z + Qu d.
    Pu = Fu @ np.hstack([Dk @ C, Ck])
    Qu = Fu @ Dk @ F
    Py = np.hstack([C, np.zeros((C.shape[0], nk))]) + D @ Pu
    Qy = F + D @ Qu
    M = np.vstack([np.hstack([A, np.zeros((n, nk))]) + np.hstack([B @ Pu[:, :n], B @ Pu[:, n:]]),
                   np.hstack([np.zeros((nk, n)), Ak]) + Bk @ Py])
    N = np.vstack([E + B @ Qu, Bk @ Qy])
    d = np.array([load_step])
    z = np.zeros(n + nk)
    ys, us = np.empty((steps, C.shape[0])), np.empty((steps, B.shape[1]))
    xk = np.empty(steps)
    for j in range(steps):
        ys[j], us[j] = Py @ z + Qy @ d, Pu @ z + Qu @ d
        xk[j] = np.max(np.abs(z[n:])) if nk else 0.0
        z = M @ z + N @ d
    q = steps // 4
    signals = np.abs(np.hstack([ys, us]))
    floor = 1e-6 * np.max(signals, axis=0) + 1e-300  # signals that stay at zero do not count
    growth = float(np.max(np.max(signals[3 * q:], axis=0) / np.maximum(np.max(signals[q:2 * q], axis=0), floor)))
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    state_growth = float(np.max(xk[3 * q:]) / max(np.max(xk[q:2 * q]), 1e-300))
    return FailureRun(ys, us, rho, growth, state_growth)
