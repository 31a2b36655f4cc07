"""SIMC PI tuning of paired loops from each paired element's step response (Skogestad, "Simple
analytic rules for model reduction and PID controller tuning", J. Process Control 13, 2003).

Per loop (plant output ``i`` paired with input ``j``): the element's unit step response, from
the linear model sampled finely (continuous) or at its own samples (discrete, its whole-sample
delays included), gives a first-order-plus-dead-time model by the two-point method
(Sundaresan and Krishnaswamy 1977): with ``t35``, ``t85`` the times to 35.3 % and 85.3 % of
the final value, ``tau = 0.67 (t85 - t35)``, ``theta = 1.3 t35 - 0.29 t85``. A controller
sampled at ``Ts`` adds half a period of delay (the SIMC half rule for the hold). SIMC then sets,
with the closed-loop time constant ``tau_c``::

    Kc = tau / (k (tau_c + theta)),   Ti = min(tau, 4 (tau_c + theta))

``tau_c = theta`` is SIMC's tight setting; ``tau_c`` is never below ``Ts``. Decentralized loops
interact, so the loops are tuned together: ``tau_c = f theta`` with ``f`` the first of
:data:`DETUNING` for which the whole discrete closed loop (every loop closed on the full
plant) is stable with the margin of :data:`design.closed_loop.SCHUR_MARGIN`.

Units: time in s, gains in plant output units per input unit; ``Kc`` in input units per output
unit, with the sign that makes the loop negative feedback on ``e = setpoint - y``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from design.closed_loop import closed_loop_matrix, from_error_form, sampled_feedthrough, schur_stable
from design.pid import PidTuning, decentralized_pid
from protocol.errors import ConfigurationError
from protocol.plant_file import realize_delays
from simplant.linear_plant import zoh

DETUNING = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0)
POINTS_PER_SAMPLE = 20  # resolution of a continuous step response per controller period


class SimcError(ConfigurationError):
    """A loop cannot be tuned by SIMC; ``field`` names the loop (``pair[k]``) or the option."""


@dataclass(frozen=True)
class Fopdt:
    """First order plus dead time: gain ``k`` (output per input unit), ``tau`` and ``theta`` s."""

    k: float
    tau: float
    theta: float


@dataclass(frozen=True)
class SimcLoop:
    """One tuned loop: plant output ``output`` paired with input ``input`` (0-based)."""

    output: int
    input: int
    model: Fopdt | None  # None: a loop the user tuned (no model fitted)
    tau_c: float | None
    tuning: PidTuning


@dataclass(frozen=True)
class SimcDesign:
    """The loops, the detuning factor that made the whole loop stable and its spectral radius."""

    loops: tuple[SimcLoop, ...]
    detuning: float
    closed_loop_spectral_radius: float


def tune(A, B, C, D, time: str, Ts: float, pairs: Sequence[tuple[int, int]],
         input_delays: Sequence[int] = (), output_delays: Sequence[int] = (),
         fixed: Mapping[int, PidTuning] | None = None) -> SimcDesign:
    """SIMC PI per pair ``(output, input)`` of the linear plant (module docstring); delays in
    samples (discrete plants only). ``fixed``: tunings by pair index that are kept as given
    (no model is fitted for them; they take part in the whole-loop check). Raises SimcError
    when an element has no usable step response or no detuning stabilizes the whole loop."""
    if not (isinstance(Ts, (int, float)) and math.isfinite(Ts) and Ts > 0):
        raise SimcError("Ts", f"must be a finite number > 0 s, got {Ts!r}")
    fixed = dict(fixed or {})
    Ad, Bd, Cd, Dd = discrete_plant(A, B, C, D, time, Ts, input_delays, output_delays)
    models = [None if k in fixed else element_model(A, B, C, D, time, Ts, i, j, input_delays, output_delays,
                                                    f"pair[{k}]")
              for k, (i, j) in enumerate(pairs)]
    rho = math.inf
    for f in DETUNING:
        loops = tuple(SimcLoop(i, j, None, None, fixed[k]) if m is None else simc_rule(i, j, m, f, Ts)
                      for k, ((i, j), m) in enumerate(zip(pairs, models)))
        rho = closed_loop_radius(Ad, Bd, Cd, Dd, loops, Ts)
        if schur_stable(rho):
            return SimcDesign(loops, f, rho)
        if all(m is None for m in models):
            break  # nothing to detune
    raise SimcError("pair", f"no detuning up to tau_c = {DETUNING[-1]:g} theta stabilizes the loops together "
                            f"(spectral radius {rho:.6g}): the pairing, the given tunings or decentralized PI "
                            "do not suit this plant")


def discrete_plant(A, B, C, D, time: str, Ts: float, input_delays=(), output_delays=()):
    """The plant as the controller sees it at ``Ts``: ZOH of a continuous plant, or the discrete
    plant with its delays as states (:func:`protocol.plant_file.realize_delays`), its
    feedthrough through the held input (:func:`design.closed_loop.sampled_feedthrough`)."""
    if time == "continuous":
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), Ts, method="zoh")
    else:
        Ad, Bd, Cd, Dd = realize_delays(A, B, C, D, _delays(input_delays, B, 1), _delays(output_delays, C, 0))
    return sampled_feedthrough(Ad, Bd, Cd, Dd)


def element_model(A, B, C, D, time: str, Ts: float, i: int, j: int, input_delays=(), output_delays=(),
                  field: str = "pair") -> Fopdt:
    """The FOPDT model of output ``i`` from input ``j`` (module docstring), the half-period
    hold delay included."""
    t, y = step_response(A, B, C, D, time, Ts, i, j, input_delays, output_delays)
    tail = y[int(0.9 * len(y)):]
    if not np.all(np.isfinite(y)) or np.ptp(tail) > 1e-3 * max(float(np.max(np.abs(y))), 1e-300):
        raise SimcError(field, f"the step response of output {i + 1} to input {j + 1} does not settle "
                               "(an integrating or unstable element: SIMC's first-order rules do not apply)")
    final = float(steady_state_gain(A, B, C, D, time)[i, j])
    if not abs(final) > 1e-9 * max(float(np.max(np.abs(y))), 1e-300):
        raise SimcError(field, f"output {i + 1} does not respond to input {j + 1} in steady state")
    t35, t85 = _crossing(t, y / final, 0.353), _crossing(t, y / final, 0.853)
    if t35 is None or t85 is None:
        raise SimcError(field, f"the step response of output {i + 1} to input {j + 1} does not reach 85 % of "
                               "its final value within the simulated horizon")
    tau = max(0.67 * (t85 - t35), 1e-9)
    theta = max(1.3 * t35 - 0.29 * t85, 0.0)
    return Fopdt(k=float(final), tau=float(tau), theta=float(theta + 0.5 * Ts))


def step_response(A, B, C, D, time: str, Ts: float, i: int, j: int, input_delays=(), output_delays=()):
    """``(t, y)``: output ``i``'s response to a unit step on input ``j`` at t = 0, long enough
    to settle (ten slowest time constants, at least 50 periods); continuous plants at
    ``Ts / POINTS_PER_SAMPLE``, discrete ones at their samples."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    if time == "continuous":
        slow = _slowest_continuous(A)
        dt = Ts / POINTS_PER_SAMPLE
        steps = int(min(max(10.0 * slow, 50 * Ts) / dt, 200_000))
        Ad, Bj = zoh(A, B[:, j:j + 1], dt)
        Bd = Bj[:, 0]
        Cd, Dd = C[i], D[i, j]
    else:
        Ad, Bfull, Cfull, Dfull = realize_delays(A, B, C, D, _delays(input_delays, B, 1), _delays(output_delays, C, 0))
        dt, Bd, Cd, Dd = Ts, Bfull[:, j], Cfull[i], Dfull[i, j]
        # Delay states have their poles at 0: each adds up to one sample of dead time.
        lags = int(np.sum(np.abs(np.linalg.eigvals(Ad)) < 1e-12)) if Ad.size else 0
        steps = int(min(max(10.0 * _slowest_discrete(Ad), 50) + lags, 200_000))
    x = np.zeros(Ad.shape[0])
    y = np.empty(steps + 1)
    for k in range(steps + 1):
        y[k] = Cd @ x + Dd
        x = Ad @ x + Bd
    return np.arange(steps + 1) * dt, y


def simc_rule(i: int, j: int, m: Fopdt, f: float, Ts: float) -> SimcLoop:
    """SIMC's PI for the model ``m`` with ``tau_c = f theta`` (never below ``Ts``)."""
    tau_c = max(f * m.theta, Ts)
    kc = m.tau / (m.k * (tau_c + m.theta))
    ti = min(m.tau, 4.0 * (tau_c + m.theta))
    return SimcLoop(output=i, input=j, model=m, tau_c=tau_c, tuning=PidTuning(Kp=kc, Ti=ti))


def closed_loop_radius(Ad, Bd, Cd, Dd, loops: Sequence[SimcLoop], Ts: float) -> float:
    """The whole discrete loop: controller input k is plant output ``loops[k].output`` (error
    form), controller output k drives plant input ``loops[k].input``."""
    ctrl = decentralized_pid([l.tuning for l in loops], Ts)
    rows = [l.output for l in loops]
    cols = [l.input for l in loops]
    Bp, Cp, Dp = Bd[:, cols], Cd[rows], Dd[np.ix_(rows, cols)]
    M = closed_loop_matrix(Ad, Bp, Cp, from_error_form(ctrl.A, ctrl.B, ctrl.C, ctrl.D), Dp)
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def steady_state_gain(A, B, C, D, time: str) -> np.ndarray:
    """``D - C A^-1 B`` (continuous) or ``D + C (I - A)^-1 B`` (discrete): the gains of a stable
    plant (whole-sample delays do not change them)."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    if A.size == 0:
        return D
    M = -A if time == "continuous" else np.eye(A.shape[0]) - A
    return C @ np.linalg.solve(M, B) + D


def _delays(delays, M: np.ndarray, axis: int) -> list[int]:
    """Per-channel delays, zeros when none are given."""
    return list(delays) if len(delays) else [0] * np.atleast_2d(np.asarray(M)).shape[axis]


def _crossing(t: np.ndarray, r: np.ndarray, level: float) -> float | None:
    """First time the normalized response ``r`` reaches ``level`` (linear interpolation); None
    when it never does."""
    reached = r >= level
    if not reached.any():
        return None
    k = int(np.argmax(reached))
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - r[k - 1]) * (t[k] - t[k - 1]) / (r[k] - r[k - 1]))


def _slowest_continuous(A: np.ndarray) -> float:
    re = -np.linalg.eigvals(A).real
    re = re[re > 1e-12]
    return float(1.0 / re.min()) if re.size else 0.0


def _slowest_discrete(A: np.ndarray) -> float:
    mag = np.abs(np.linalg.eigvals(A)) if A.size else np.zeros(0)
    mag = mag[(mag > 1e-12) & (mag < 1.0)]
    return float(-1.0 / np.log(mag.max())) if mag.size else 0.0
