"""The multi-boiler header's PI baseline, as a coefficient file bound to multi_boiler.dbc.

Thirteen loops, Ts = 6 s, on the plant of :mod:`simplant.multi_boiler`:

- every boiler (three utility, two CO): feedwater -> drum level, spray -> steam temperature,
  tuned as the single boiler's (``design.plants.boiler_pi``);
- the utility boilers: one header-pressure master PI whose output moves the three firing
  rates by the same amount (equal participation, so equal load shares on identical boilers);
- the CO boilers (``co_loops``), within the burners' 0.25..1 and 0.16 per minute:
  ``"steam_flow"`` (the baseline, ``examples/multi_boiler_pi.json``): firing rate -> own
  steam flow (kpph), holding 375 kpph each; ``"offgas"`` (the classical supervisory scheme,
  ``examples/multi_boiler_pi_offgas.json``): one off-gas master PI on
  ``OffGasSensors.Surplus`` whose output moves both CO firing rates alike, so the CO boilers
  burn what the cokers send (at :data:`OFFGAS_SURPLUS_SETPOINT`) and share it equally, the
  utility boilers' header master taking the rest; ``"none"``
  (``examples/multi_boiler_pi_ub.json``, eleven loops): the ``COFiring`` frame is left to
  another controller (the fuel-economy scenario's MPC, :mod:`design.plants.multi_boiler_mpc`);
  its checks hold the CO firing at the operating point, i.e. what the plant sees while that
  controller is out of service.

One master rather than three PIs on the same header pressure: three integrators fed by one
error leave the differences between them uncontrolled (eigenvalues at 1), and the rounding
of each firing command to its bus resolution would walk them apart. The master's anti-windup
is Hanus conditioning on the least-squares fit of its applied outputs: ``Kaw = (B / D) w' /
(w' w)`` with ``w`` the participation vector, so ``A - Kaw C`` is the single loop's.

Independent check (refuse to emit otherwise): eigenvalues of the ZOH-discretized linearized
plant with this controller inside the unit circle; recorded with each loop opened in turn and
the linear 100 kpph load-step response (peak header deviation, largest move per output
against its rate limit). Tuning: see docs/multi_boiler.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from design.closed_loop import closed_loop_matrix, from_error_form, schur_stable
from design.linearize import linearize
from design.lti_emit import discrete_document
from design.pid import DiscreteLti, PidTuning, pid_section
from simplant.boiler_header import KPPH_TO_KG_S
from simplant.multi_boiler import (
    BOILERS,
    CO_BOILERS,
    CO_FIRING_LIMITS,
    INPUT_NAMES,
    OUTPUT_NAMES,
    UTILITY_BOILERS,
    DISTURBANCES,
    MultiBoilerHeader,
    input_index,
)

DISTURBANCE_NAMES = tuple(s.name for s in DISTURBANCES)

TS = 6.0
BASELINE = {
    "drum_level": PidTuning(Kp=60.0, Ti=500.0),
    "steam_temperature": PidTuning(Kp=0.012, Ti=200.0),
    "header_pressure": PidTuning(Kp=0.4, Ti=500.0),
    "co_steam_flow": PidTuning(Kp=1e-4, Ti=20.0),
    # e = r - surplus; more CO firing lowers the surplus, hence Kp < 0 (docs/fuel_economy.md: the grid).
    "offgas_surplus": PidTuning(Kp=-0.12, Ti=60.0),
}
CO_LOOPS = {"steam_flow": "co_steam_flow", "offgas": "offgas_surplus", "none": None}
# The economic setpoint of the off-gas balance, pu: burn all the off-gas, with a small
# co-firing margin so that noise and small transients flare nothing (co-fired natural gas
# replaces the utility boilers' gas one for one; flared off-gas is lost).
OFFGAS_SURPLUS_SETPOINT = -0.005
LOAD_STEP_KPPH = 100.0
OFFGAS_STEP_PU = -0.1  # the linear off-gas check: a 0.1 pu shortfall
_RESPONSE_SAMPLES = 400  # 40 min of the linear load-step response

# Per boiler input: DBC message of the command, actuator limits and rate per minute. Utility
# boilers as the single boiler (design.plants.boiler_io); CO firing as the issue gives it.
_FEEDWATER = (0.0, 120.0, 50.0)
_SPRAY = (0.0, 6.0, 2.0)
_UB_FIRING = (0.05, 1.0, 0.2)
_CO_FIRING = (CO_FIRING_LIMITS.minimum, CO_FIRING_LIMITS.maximum, CO_FIRING_LIMITS.rate_per_s * 60.0)


@dataclass(frozen=True)
class Loop:
    """One PI loop: controller input ``name`` (a plant output), the DBC signal it reads, the
    factor from the plant output's unit to the signal's, and the controller outputs (plant
    inputs) it moves with equal weight."""

    name: str
    signal: str
    scale: float
    outputs: tuple[int, ...]
    tuning: PidTuning


def _co_kind(co_loops: str) -> str | None:
    if co_loops not in CO_LOOPS:
        raise ValueError(f"co_loops: expected one of {sorted(CO_LOOPS)}, got {co_loops!r}")
    return CO_LOOPS[co_loops]


def loop_kinds(co_loops: str = "steam_flow") -> tuple[str, ...]:
    """The tuning keys a set needs: the three common ones and that of ``co_loops``."""
    own = _co_kind(co_loops)
    return tuple(k for k in BASELINE if k not in CO_LOOPS.values() or k == own)


def loops(tunings: dict[str, PidTuning], co_loops: str = "steam_flow") -> tuple[Loop, ...]:
    """The loops in controller-input order: thirteen with the CO steam-flow loops, twelve with
    the off-gas master, eleven without CO firing loops."""
    kinds = loop_kinds(co_loops)
    unknown = set(tunings) - set(kinds)
    missing = set(kinds) - set(tunings)
    if unknown or missing:
        raise ValueError(f"tunings: unknown {sorted(unknown)}, missing {sorted(missing)}")
    out = [
        Loop("header_pressure", "HeaderSensors.HeaderPressure", 1.0,
             tuple(input_index(b, "firing_rate") for b in UTILITY_BOILERS), tunings["header_pressure"]),
    ]
    for b in BOILERS:
        msg = f"{b.upper()}Sensors"
        out.append(Loop(f"{b}_drum_level", f"{msg}.DrumLevel", 1.0,
                        (input_index(b, "feedwater_flow"),), tunings["drum_level"]))
        out.append(Loop(f"{b}_steam_temperature", f"{msg}.SteamTemp", 1.0,
                        (input_index(b, "spray_flow"),), tunings["steam_temperature"]))
        if b in CO_BOILERS and co_loops == "steam_flow":
            out.append(Loop(f"{b}_steam_flow", f"{msg}.SteamFlow", 1.0 / KPPH_TO_KG_S,
                            (input_index(b, "firing_rate"),), tunings["co_steam_flow"]))
    if co_loops == "offgas":
        out.append(Loop("offgas_surplus", "OffGasSensors.Surplus", 1.0,
                        tuple(input_index(b, "firing_rate") for b in CO_BOILERS), tunings["offgas_surplus"]))
    return tuple(out)


def controller_outputs(co_firing: bool = True) -> tuple[int, ...]:
    """Plant inputs the set drives, in plant-input order: all, or all but the CO firing rates."""
    return tuple(i for i, name in enumerate(INPUT_NAMES)
                 if co_firing or not (name.partition("_")[0] in CO_BOILERS and name.endswith("firing_rate")))


def output_bindings(outputs: tuple[int, ...] | None = None) -> list[dict]:
    """Controller outputs (default: every plant input) in plant-input order, bound to the
    actuator signals."""
    out = []
    for name in (INPUT_NAMES[i] for i in (outputs if outputs is not None else range(len(INPUT_NAMES)))):
        boiler, _, what = name.partition("_")
        if boiler in CO_BOILERS and what == "firing_rate":
            signal = f"COFiring.{boiler.upper()}FiringRate"
        else:
            field = {"feedwater_flow": "FeedwaterFlow", "firing_rate": "FiringRate", "spray_flow": "SprayFlow"}[what]
            signal = f"{boiler.upper()}Actuators.{field}"
        out.append({"name": name, "signal": signal})
    return out


def actuator_limits(Ts: float, outputs: tuple[int, ...] | None = None) -> dict:
    """u_min, u_max and du_max (per sample of ``Ts`` s) in plant-input order (default: every
    plant input)."""
    rows = []
    for name in (INPUT_NAMES[i] for i in (outputs if outputs is not None else range(len(INPUT_NAMES)))):
        boiler, _, what = name.partition("_")
        if what == "firing_rate":
            rows.append(_CO_FIRING if boiler in CO_BOILERS else _UB_FIRING)
        else:
            rows.append(_FEEDWATER if what == "feedwater_flow" else _SPRAY)
    return {
        "u_min": [r[0] for r in rows], "u_max": [r[1] for r in rows],
        "du_max": [r[2] * Ts / 60.0 for r in rows],
    }


def assemble(plant_loops: tuple[Loop, ...], Ts: float) -> DiscreteLti:
    """Stack one PI section per loop (``design.pid.pid_section``); a loop with several
    outputs drives each with the section's output, its anti-windup fitted to all of them."""
    sections = [pid_section(loop.tuning, Ts) for loop in plant_loops]
    n = sum(s.A.shape[0] for s in sections)
    p, m = len(plant_loops), len(INPUT_NAMES)
    A, B, C = np.zeros((n, n)), np.zeros((n, p)), np.zeros((m, n))
    D, Kaw = np.zeros((m, p)), np.zeros((n, m))
    row = 0
    for i, (loop, s) in enumerate(zip(plant_loops, sections)):
        k = s.A.shape[0]
        A[row : row + k, row : row + k] = s.A
        B[row : row + k, i] = s.B[:, 0]
        for j in loop.outputs:
            C[j, row : row + k] = s.C[0]
            D[j, i] = s.D[0, 0]
            Kaw[row : row + k, j] = s.Kaw[:, 0] / len(loop.outputs)
        row += k
    return DiscreteLti(A=A, B=B, C=C, D=D, Kaw=Kaw)


@dataclass(frozen=True)
class DiscretePlant:
    """ZOH model at Ts from plant inputs and the disturbances (header load kg/s, off-gas pu)
    to the controller inputs; ``F``: the disturbances' direct effect on them."""

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    D: np.ndarray
    F: np.ndarray
    linearization_step_error: float


def discrete_plant(model: MultiBoilerHeader, plant_loops: tuple[Loop, ...], Ts: float) -> DiscretePlant:
    lin = linearize(model)
    rows = [OUTPUT_NAMES.index(loop.name) for loop in plant_loops]
    scale = np.array([loop.scale for loop in plant_loops])[:, None]
    C, D, F = scale * lin.C[rows], scale * lin.D[rows], scale * lin.F[rows]
    m = lin.B.shape[1]
    Ad, BEd, Cd, _, _ = cont2discrete(
        (lin.A, np.hstack((lin.B, lin.E)), C, np.hstack((D, np.zeros((len(rows), lin.E.shape[1]))))), Ts, method="zoh"
    )
    return DiscretePlant(Ad, BEd[:, :m], BEd[:, m:], Cd, D, F, lin.jacobian_step_error)


def closed_loop_checks(plant: DiscretePlant, ctrl: DiscreteLti, plant_loops: tuple[Loop, ...], Ts: float) -> dict:
    """Spectral radius of the discrete closed loop; unstable poles with each loop opened; the
    linear response to a LOAD_STEP_KPPH header-load step."""

    def matrix(held=None):
        k = from_error_form(ctrl.A, ctrl.B, ctrl.C, ctrl.D, held)
        return closed_loop_matrix(plant.A, plant.B, plant.C, k, plant.D), k

    M, k = matrix()
    opened = {}
    for loop in plant_loops:
        held = np.zeros(len(INPUT_NAMES), dtype=bool)
        held[list(loop.outputs)] = True
        # The opened loop's integrator (and a level loop's drum-water integrator) stay on the
        # unit circle; only poles outside it count.
        opened[loop.name] = int(np.sum(np.abs(np.linalg.eigvals(matrix(held)[0])) > 1.0 + 1e-7))
    return {
        "closed_loop_spectral_radius": float(np.max(np.abs(np.linalg.eigvals(M)))),
        "unstable_poles_with_loop_opened": opened,
        "linearization_step_error": plant.linearization_step_error,
        "load_step": load_step_response(plant, M, k, plant_loops, Ts),
        "offgas_step": load_step_response(plant, M, k, plant_loops, Ts, disturbance=1, size=OFFGAS_STEP_PU),
    }


def load_step_response(plant: DiscretePlant, M: np.ndarray, k: dict, plant_loops: tuple[Loop, ...], Ts: float,
                       disturbance: int = 0, size: float = LOAD_STEP_KPPH * KPPH_TO_KG_S) -> dict:
    """The linear closed loop for _RESPONSE_SAMPLES samples after a step of ``size`` in
    disturbance ``disturbance`` (default: LOAD_STEP_KPPH of header load; 1: off-gas, pu):
    header deviation (MPa), each loop's IAE (its unit times s) and each output's largest
    move per sample over its rate limit (above 1: the rate limiter would act)."""
    nx, m = plant.A.shape[0], plant.B.shape[1]
    F = np.linalg.inv(np.eye(m) - k["Dk"] @ plant.D)  # u = F (Dk (C x + f) + Ck xk)
    f = plant.F[:, disturbance] * size  # what the disturbance adds to the measurements directly
    u_f = F @ k["Dk"] @ f
    e = np.concatenate((plant.E[:, disturbance] * size + plant.B @ u_f, k["Bk"] @ (f + plant.D @ u_f)))
    z = np.zeros(M.shape[0])
    ys, us = [], [np.zeros(m)]
    for _ in range(_RESPONSE_SAMPLES):
        z = M @ z + e
        x, xk = z[:nx], z[nx:]
        u = F @ (k["Dk"] @ (plant.C @ x + f) + k["Ck"] @ xk)
        ys.append(plant.C @ x + plant.D @ u + f)
        us.append(u)
    y, moves = np.array(ys), np.abs(np.diff(np.array(us), axis=0)).max(axis=0)
    du_max = np.array(actuator_limits(Ts)["du_max"])
    header = y[:, [loop.name for loop in plant_loops].index("header_pressure")]
    return {
        "disturbance": DISTURBANCE_NAMES[disturbance], "size": size,
        "header_peak_deviation_mpa": float(header[np.argmax(np.abs(header))]),
        "header_final_deviation_mpa": float(header[-1]),
        "iae": {loop.name: float(np.sum(np.abs(y[:, i])) * Ts) for i, loop in enumerate(plant_loops)},
        "largest_move_over_rate_limit": {name: float(v / d) for name, v, d in zip(INPUT_NAMES, moves, du_max)},
    }


def build_multi_boiler_pi_document(
    tunings: dict[str, PidTuning] | None = None, Ts: float = TS, co_loops: str = "steam_flow",
) -> dict:
    """The coefficient document (unsealed); ValueError if the linear closed loop is unstable.

    ``co_loops`` (module docstring): ``"none"`` leaves out the CO firing outputs; the checks
    then run with the CO firing held."""
    if tunings is None:
        tunings = {k: BASELINE[k] for k in loop_kinds(co_loops)}
    tunings = dict(tunings)
    model = MultiBoilerHeader()
    plant_loops = loops(tunings, co_loops)
    co_firing = co_loops != "none"
    ctrl = assemble(plant_loops, Ts)  # every plant input; the CO firing rows are zero without its loops
    checks = closed_loop_checks(discrete_plant(model, plant_loops, Ts), ctrl, plant_loops, Ts)
    rho = checks["closed_loop_spectral_radius"]
    if not schur_stable(rho):
        raise ValueError(f"the closed loop is unstable on the linearized plant (spectral radius {rho:.6f}); refusing to emit")
    point = model.operating_point()
    y = np.array(point.y)
    ub = model.utility
    targets = {"header_pressure": ub.header_target_mpa, "drum_level": ub.level_target_m,
               "steam_temperature": ub.steam_temp_target_c, "steam_flow": model.co_steam_flow_kpph,
               "offgas_surplus": OFFGAS_SURPLUS_SETPOINT}
    owned = controller_outputs(co_firing=co_firing)
    fields = {
        "operating_point": {
            "u0": [point.u[i] for i in owned],
            "y0": [float(y[OUTPUT_NAMES.index(loop.name)] * loop.scale) for loop in plant_loops],
            "setpoints": [targets[_kind(loop.name)] for loop in plant_loops],
        },
        "limits": actuator_limits(Ts, owned),
        "bindings": {
            "inputs": [{"name": loop.name, "signal": loop.signal} for loop in plant_loops],
            "outputs": output_bindings(owned),
        },
    }
    design = {
        "loops": {
            name: {"Kp": t.Kp, "Ti": t.Ti if math.isfinite(t.Ti) else "inf", "Td": t.Td, "N": t.N}
            for name, t in tunings.items()
        },
        "header_master_participation": {b: 1.0 for b in UTILITY_BOILERS},
        "co_loops": co_loops,
        "discretization": "backward rectangle integral, backward-difference filtered derivative",
        "checks": checks,
    }
    if co_loops == "offgas":
        design["offgas_master_participation"] = {b: 1.0 for b in CO_BOILERS}
    if not co_firing:
        design["co_firing"] = "not driven by this set: COFiring is left to another controller; the checks hold it"
    rows = list(owned)
    return discrete_document(
        ctrl.A, ctrl.B, ctrl.C[rows], ctrl.D[rows], ctrl.Kaw[:, rows],
        "Hanus conditioning per loop, Kaw = B D^-1; the header master's fitted to its three outputs",
        Ts, fields, plant=model.name, design_method="pid", design=design,
    )


def _kind(name: str) -> str:
    return name if name in ("header_pressure", "offgas_surplus") else name.partition("_")[2]
