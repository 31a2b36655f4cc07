"""The fuel-economy scenario's MPC: a Laguerre firing-rate master for the CO boilers.

Arrangement (docs/fuel_economy.md says why): the utility boilers keep their PI header-pressure
master, level and temperature loops (``examples/multi_boiler_pi_ub.json``: the PI baseline
without the CO steam-flow loops); the MPC owns the ``COFiring`` frame (both CO firing rates,
within the burners' 0.25..1 and 0.016 per 6 s sample) and controls

- the off-gas balance ``OffGasSensors.Surplus`` (off-gas available minus the CO boilers'
  fuel, pu) at the economic setpoint :data:`design.plants.multi_boiler_pi.OFFGAS_SURPLUS_SETPOINT`:
  burn all the off-gas the cokers send (flared off-gas is lost; a shortfall is co-fired with
  natural gas, which replaces the utility boilers' gas one for one), so purchased gas is
  least; the header pressure takes the rest through the PI master;
- the CO load split ``OffGasSensors.SteamSplit`` (CO1 - CO2 steam, kpph) at 0: both CO
  boilers share the off-gas equally. Identical CO boilers seen through the balance alone
  would leave the difference of their firing rates to an integrator nothing controls (the
  plant loop check refuses it: spectral radius 1, :func:`single_cv_alternative`).

The economic optimum is known in closed form here (all the off-gas, equal shares), so the
economic layer is the setpoint and the MPC tracks it within its constraints: the burners'
limits and rates (hard), and soft bands on both CO boilers' drum levels and steam
temperatures (:data:`BANDS`, :mod:`design.laguerre.output_constraints`). Those four signals
are measured outputs of the MPC with tracking weight 0: the PI loops regulate them, the MPC
only predicts them and keeps its firing moves from driving them out of their bands.

An MPC on the header pressure next to the PI master leaves the split between them to an
eigenvalue at 1: :func:`shared_header_alternative` designs it and records the combined loop's
spectral radius.

Design model: the linearized plant (``design.linearize``, ZOH at ``Ts``) with the deployed PI
set closed around it, read from its coefficient file (the controller the MPC runs with), from
the two CO firing rates to the two CVs. The Laguerre design (:mod:`design.laguerre`, on scaled
CVs: :mod:`design.laguerre.scaled`) checks the plant loop on that model, i.e. the whole loop:
plant, PI set and unconstrained MPC. Recorded besides: the linear responses of that loop and
of the PI set alone (CO firing held) to a header-load step and an off-gas shortfall.

Sign conventions: deviation variables about the plant's operating point; more CO firing
lowers the off-gas surplus and raises the header pressure, so the PI master lowers the UB
firing. Units: firing rates 1, off-gas pu of one CO boiler's design fuel flow, steam flow
kpph, pressure MPa, load kg/s, ``Ts`` s. The plant's feedthrough closes an algebraic loop with
the PI set, solved exactly as :mod:`design.closed_loop` does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import cont2discrete

from design.laguerre.checks import plant_loop_checks
from design.laguerre.emit import mpc_document
from design.laguerre.estimator import NoiseModel
from design.laguerre.output_constraints import OutputBand, design_bands
from design.laguerre.plant import MpcPlant, select_plant
from design.laguerre.scaled import design_scaled_mpc
from design.laguerre.synthesis import MpcCheckError, MpcDesign, MpcTuning
from design.linearize import linearize
from design.plants.multi_boiler_pi import OFFGAS_STEP_PU, OFFGAS_SURPLUS_SETPOINT
from protocol.coefficients import CoefficientSet, dump_coefficients, load_coefficients, parse_coefficients, seal
from simplant.boiler_header import KPPH_TO_KG_S
from simplant.multi_boiler import (
    CO_BOILERS, CO_FIRING_LIMITS, INPUT_NAMES, OUTPUT_NAMES, MultiBoilerHeader, input_index,
)
from simplant.multi_boiler_node import load_multi_boiler_database

TS = 6.0
MVS = tuple(f"{b}_firing_rate" for b in CO_BOILERS)
MV_SIGNALS = tuple(f"COFiring.{b.upper()}FiringRate" for b in CO_BOILERS)
CVS = ("offgas_surplus", "co_steam_split")
CV_SIGNALS = ("OffGasSensors.Surplus", "OffGasSensors.SteamSplit")
# Measured, predicted, not tracked (q_weight 0): the outputs with bands.
BAND_CVS = tuple(f"{b}_{s}" for s in ("drum_level", "steam_temperature") for b in CO_BOILERS)
BAND_SIGNALS = tuple(f"{b.upper()}Sensors.{s}" for s in ("DrumLevel", "SteamTemp") for b in CO_BOILERS)
# One scaled unit per CV (design.laguerre.scaled): 0.01 pu of off-gas (about 1.5 % of the
# nominal use) counts like 10 kpph of CO1 - CO2 steam (1.3 % of the CO load); for the
# estimator, 1 cm of drum level and 1 degC of steam temperature. Weights and noise variances
# below are per scaled unit.
OUTPUT_SCALE = (100.0, 0.1, 100.0, 100.0, 1.0, 1.0)
# The bands a plant engineer would hold the CO boilers in (docs/fuel_economy.md): drum level
# within 0.1 m of its 1 m setpoint (the level alarms of a drum this size sit at about +-0.15 to
# 0.2 m, so +-0.1 leaves margin for the swell the MPC's own moves cause), steam temperature
# within 5 degC of 500 (superheater metal and the turbine's inlet tolerance; the attemperator
# loop holds it within about 2 degC in steady firing). Weight: QP cost per metre and per degC
# of predicted violation, in the ratio of the bands' widths. 1e6 / 2e4 hold the bands in the
# day scenario to within 0.4 degC and 3 mm (measured, docs/fuel_economy.md) and let a
# predicted violation the MPC cannot avoid yield to the off-gas balance; 100 times more made the violated
# level band take over in the 1-hour day: the MPC raised the firing to meet the early instants
# by the drum's swell, which the level's later fall undid, and ran the CO firing to 1
# (docs/fuel_economy.md).
BANDS = tuple(OutputBand(f"{b}_drum_level", 0.9, 1.1, 1e6) for b in CO_BOILERS) + tuple(
    OutputBand(f"{b}_steam_temperature", 495.0, 505.0, 2e4) for b in CO_BOILERS)
# Samples ahead at which the bands are imposed: densely over the first minute, then sparser
# to 5 minutes, past the level's swell and the temperature's response to a firing move.
BAND_INSTANTS = (1, 2, 3, 4, 6, 8, 10, 13, 16, 20, 25, 30, 40, 50)
# The thesis's a = 0.7 and Np = 100, N = 6 (its N = 50 adds nothing at a = 0.7),
# Q = C'C on the scaled CVs; R = 1e6 per MV (docs/fuel_economy.md: smaller R kicks the firing
# by more than half a COFiring quantum on a one-quantum change of the off-gas measurement);
# an estimator that trusts the model (w_x 1e-4) and takes the off-gas swings as output steps (w_y 1);
# the band outputs (measured to 1 mm and 0.1 degC) followed at once (w_y 1e4: with w_y 1 the
# filter left a 21-hour error mode, spectral radius 0.99992, attributing part of a temperature
# offset to a slow plant mode; at 1e4 the estimator is as fast as the plant's slowest mode).
TUNING = MpcTuning(a=(0.7,), N=(6,), Np=100, R=(1e6,), q_weights=(1.0, 1.0, 0.0, 0.0, 0.0, 0.0),
                   instants=tuple(range(10)),
                   noise=NoiseModel(w_x=1e-4, w_y=(1.0, 1.0, 1e4, 1e4, 1e4, 1e4), v=1.0))
LOAD_STEP_KPPH = 100.0
_RESPONSE_SAMPLES = 600  # 60 min of the linear load-step response
_REPORT_ROWS = ("header_pressure", "ub1_gas_flow")  # besides the CVs, in the linear checks


@dataclass(frozen=True, eq=False)
class PiClosedLoop:
    """The ZOH plant with the PI set closed: ``X+ = A X + B v + E d``, ``z = C X + D v + F d``.

    ``X = [plant states; PI states]``, ``v`` the MVs (CO firing), ``d`` the disturbances
    (header load kg/s, off-gas available pu),
    ``z`` the rows ``outputs`` (plant output names), all deviations about the operating point.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    C: np.ndarray
    D: np.ndarray
    F: np.ndarray
    outputs: tuple[str, ...]
    state_names: tuple[str, ...]
    linearization_step_error: float


def _plant_output(name: str) -> tuple[int, float]:
    """Row in OUTPUT_NAMES of a PI input binding name and the factor to its signal's unit."""
    if name not in OUTPUT_NAMES:
        raise ValueError(f"$.bindings.inputs: {name!r} is not a multi-boiler plant output")
    return OUTPUT_NAMES.index(name), (1.0 / KPPH_TO_KG_S if name.endswith(("steam_flow", "steam_split")) else 1.0)


def pi_closed_loop(pi: CoefficientSet, model: MultiBoilerHeader, Ts: float, mvs: tuple[str, ...] = MVS,
                   outputs: tuple[str, ...] = CVS + BAND_CVS + _REPORT_ROWS) -> PiClosedLoop:
    """Close the PI set ``pi`` (kind ``lti``, error input ``e = r - y``) around the linearized
    plant; the MVs must be plant inputs the PI set does not drive."""
    if pi.kind != "lti":
        raise ValueError(f"$.kind: the PI set must be kind 'lti', got {pi.kind!r}")
    if abs(pi.Ts - Ts) > 1e-12:
        raise ValueError(f"$.Ts: the PI set runs at {pi.Ts} s, the MPC at {Ts} s")
    lin = linearize(model)
    nx, nu, nd = lin.A.shape[0], lin.B.shape[1], lin.E.shape[1]
    Ad, BEd, _, _, _ = cont2discrete((lin.A, np.hstack((lin.B, lin.E)), lin.C, np.zeros((lin.C.shape[0], nu + nd))),
                                     Ts, method="zoh")
    Bd, Ed = BEd[:, :nu], BEd[:, nu:]
    rows, scale = zip(*(_plant_output(b.name) for b in pi.inputs))
    scale = np.array(scale)[:, None]
    Cl, Dl, Fl = scale * lin.C[list(rows)], scale * lin.D[list(rows)], scale * lin.F[list(rows)]
    driven = []
    for b in pi.outputs:
        if b.name not in INPUT_NAMES:
            raise ValueError(f"$.bindings.outputs: {b.name!r} is not a multi-boiler plant input")
        driven.append(INPUT_NAMES.index(b.name))
    for name in mvs:
        if INPUT_NAMES.index(name) in driven:
            raise ValueError(f"mv: {name} is driven by the PI set; the MPC may only own inputs it leaves alone")
    P = np.zeros((nu, len(driven)))
    P[driven, range(len(driven))] = 1.0
    S = np.zeros((nu, len(mvs)))
    S[[INPUT_NAMES.index(n) for n in mvs], range(len(mvs))] = 1.0
    c = pi.controller
    Ac, Bc, Cc, Dc = c.A, c.B, c.C, c.D
    nk = Ac.shape[0]
    # u_pi = Cc xk + Dc e, e = -(Cl x + Dl (P u_pi + S v) + Fl d): solve the algebraic loop.
    G = np.linalg.inv(np.eye(len(driven)) + Dc @ Dl @ P)
    U_X = P @ G @ np.hstack([-Dc @ Cl, Cc])  # u = U_X X + U_v v + U_d d
    U_v = P @ G @ (-Dc @ Dl @ S) + S
    U_d = P @ G @ (-Dc @ Fl)
    A0 = np.block([[Ad, np.zeros((nx, nk))], [-Bc @ Cl, Ac]])
    B0 = np.vstack([Bd, -Bc @ Dl])
    E0 = np.vstack([Ed, -Bc @ Fl])
    zr, zs = zip(*(_plant_output(n) for n in outputs))
    zs = np.array(zs)[:, None]
    Cz, Dz, Fz = zs * lin.C[list(zr)], zs * lin.D[list(zr)], zs * lin.F[list(zr)]
    states = tuple(s.name for s in model.states) + tuple(f"pi_x{i + 1}" for i in range(nk))
    return PiClosedLoop(
        A=A0 + B0 @ U_X, B=B0 @ U_v, E=E0 + B0 @ U_d,
        C=np.hstack([Cz, np.zeros((len(zr), nk))]) + Dz @ U_X, D=Dz @ U_v, F=Fz + Dz @ U_d,
        outputs=tuple(outputs), state_names=states, linearization_step_error=lin.jacobian_step_error,
    )


def mpc_plant(loop: PiClosedLoop, Ts: float) -> MpcPlant:
    """The MPC's design model: MVs to the CVs and the band outputs (the first output rows),
    reduced by structure."""
    q = len(CVS) + len(BAND_CVS)
    return select_plant(
        "multi_boiler+pi", loop.A, loop.B, loop.C[:q], loop.D[:q], loop.state_names,
        MVS, loop.outputs[:q], MVS, loop.outputs[:q], Ts, time="discrete",
    )


def linear_step(loop: PiClosedLoop, design: MpcDesign | None, du_max: float, disturbance: int = 0,
                size: float = LOAD_STEP_KPPH * KPPH_TO_KG_S) -> dict:
    """The linear closed loop after a step of ``size`` in disturbance ``disturbance`` (0: header
    load, kg/s, default LOAD_STEP_KPPH; 1: off-gas, pu): with the unconstrained MPC (as the
    runtime runs it: current estimate, ``du = -K (xa - [0; r])``) or, ``design`` None, with the
    CO firing held (the PI set alone). Deviations of each output row (peak, final), and the CO
    firing's largest move per sample over ``du_max``."""
    nX, m = loop.A.shape[0], loop.B.shape[1]
    X, v = np.zeros(nX), np.zeros(m)
    z_hist, v_hist = [], [v.copy()]
    xp = None
    for _ in range(_RESPONSE_SAMPLES):
        z = loop.C @ X + loop.D @ v + loop.F[:, disturbance] * size  # sampled before the new move
        if design is not None:
            md = design.model
            if xp is None:
                xp = np.zeros(md.n_states)
            y = z[: md.n_outputs]
            xf = xp + design.Kf @ (y - md.C @ xp)
            du = -design.K @ xf  # r = 0: the setpoint is the operating point
            v = v + du
            xp = md.A @ xf + md.B @ du
        X = loop.A @ X + loop.B @ v + loop.E[:, disturbance] * size
        z_hist.append(z)
        v_hist.append(v.copy())
    z, vs = np.array(z_hist), np.array(v_hist)
    out = {"disturbance": ("header_load_kg_s", "offgas_available_pu")[disturbance], "size": size,
           "samples": _RESPONSE_SAMPLES}
    for i, name in enumerate(loop.outputs):
        out[name] = {"peak_deviation": float(z[np.argmax(np.abs(z[:, i])), i]), "final_deviation": float(z[-1, i])}
    out["co_firing_final_deviation"] = [float(x) for x in vs[-1]]
    out["co_firing_largest_move_over_rate_limit"] = float(np.max(np.abs(np.diff(vs, axis=0))) / du_max)
    return out


def fields(model: MultiBoilerHeader, Ts: float) -> dict:
    """Operating point, limits (the burners': 0.25..1, 0.16 per minute) and bindings.

    Setpoints: the economic off-gas balance and an equal CO split, each on its signal's grid;
    the band outputs' are their operating point (unused: tracking weight 0)."""
    point = model.operating_point()
    du = CO_FIRING_LIMITS.rate_per_s * Ts
    y0 = [_plant_output(n)[1] * float(point.y[_plant_output(n)[0]]) for n in CVS + BAND_CVS]
    return {
        "operating_point": {
            "u0": [float(point.u[input_index(b, "firing_rate")]) for b in CO_BOILERS],
            "y0": y0,
            "setpoints": [OFFGAS_SURPLUS_SETPOINT, 0.0] + [round(v, 6) for v in y0[len(CVS):]],
        },
        "limits": {
            "u_min": [CO_FIRING_LIMITS.minimum] * len(MVS), "u_max": [CO_FIRING_LIMITS.maximum] * len(MVS),
            "du_max": [round(du, 12)] * len(MVS),
        },
        "bindings": {
            "inputs": [{"name": n, "signal": s} for n, s in zip(CVS + BAND_CVS, CV_SIGNALS + BAND_SIGNALS)],
            "outputs": [{"name": n, "signal": s} for n, s in zip(MVS, MV_SIGNALS)],
        },
    }


def _first_cvs(tuning: MpcTuning, count: int) -> MpcTuning:
    """``tuning`` for an arrangement with ``count`` CVs: the first weights and noise entries."""
    def first(value):
        return value[:count] if isinstance(value, tuple) else value

    noise = tuning.noise
    return dataclasses.replace(tuning, q_weights=first(tuning.q_weights),
                               noise=NoiseModel(w_x=noise.w_x, w_y=first(noise.w_y), v=first(noise.v)))


def single_cv_alternative(loop: PiClosedLoop, Ts: float = TS, tuning: MpcTuning = TUNING) -> dict:
    """The refused arrangement with the off-gas balance as the only CV: both CO firing rates act on it
    alike, so the difference of the two is an integrator nothing controls. Returns the plant
    loop check's verdict (it must refuse)."""
    plant = select_plant("multi_boiler+pi", loop.A, loop.B, loop.C[:1], loop.D[:1], loop.state_names,
                         MVS, loop.outputs[:1], MVS, loop.outputs[:1], Ts, time="discrete")
    one = _first_cvs(tuning, 1)  # the surplus alone, tracked
    try:
        design = design_scaled_mpc(plant, one, OUTPUT_SCALE[:1])
    except MpcCheckError as exc:
        return {"cvs": list(loop.outputs[:1]), "refused": str(exc),
                "plant_loop_spectral_radius": exc.checks.get("plant_loop_spectral_radius")}
    return {"cvs": list(loop.outputs[:1]), "refused": None,
            "plant_loop_spectral_radius": design.checks["plant_loop_spectral_radius"]}


def shared_header_alternative(pi: CoefficientSet, model: MultiBoilerHeader, Ts: float = TS,
                              tuning: MpcTuning = TUNING) -> dict:
    """The rejected arrangement, as a record: an MPC on (header pressure, CO2 steam) designed
    on the plant with the PI set but without its header master (UB firing held), then run
    with the master. Its own plant loop is stable; the combined loop is not asymptotically
    stable: two integrators on one header pressure (eigenvalue 1, the load split). Returns the
    plant loop check's verdict on the combined loop (it must refuse)."""
    c = pi.controller
    i = [b.name for b in pi.inputs].index("header_pressure")
    B, D = np.array(c.B), np.array(c.D)
    B[:, i] = 0.0
    D[:, i] = 0.0
    without_master = dataclasses.replace(pi, controller=dataclasses.replace(c, B=B, D=D))
    cvs = ("header_pressure", "co2_steam_flow")
    own = pi_closed_loop(without_master, model, Ts, outputs=cvs)
    plant = select_plant("multi_boiler+pi-without-master", own.A, own.B, own.C, own.D, own.state_names,
                         MVS, cvs, MVS, cvs, Ts, time="discrete")
    two = _first_cvs(tuning, 2)
    design = design_scaled_mpc(plant, two, (100.0, 0.01))  # 0.01 MPa, 100 kpph per scaled unit
    full = pi_closed_loop(pi, model, Ts, outputs=cvs)
    combined = select_plant("multi_boiler+pi", full.A, full.B, full.C, full.D, full.state_names,
                            MVS, cvs, MVS, cvs, Ts, time="discrete")
    loop = plant_loop_checks(combined, design.K, design.Kf, design.model.C, design.model.A, design.model.B)
    return {
        "cvs": list(cvs),
        "design_plant_loop_spectral_radius": design.checks["plant_loop_spectral_radius"],
        "combined_loop_spectral_radius": loop["spectral_radius"],
        "refused": loop["refused"],
    }


def build_multi_boiler_mpc_document(pi: CoefficientSet, tuning: MpcTuning = TUNING, Ts: float = TS,
                                    output_scale: tuple[float, ...] = OUTPUT_SCALE) -> dict:
    """The (unsealed) ``laguerre_mpc`` document, designed against the PI set ``pi``; raises
    (``design.laguerre`` errors) when a check fails."""
    model = MultiBoilerHeader()
    loop = pi_closed_loop(pi, model, Ts)
    plant = mpc_plant(loop, Ts)
    design = design_scaled_mpc(plant, tuning, output_scale)
    bands = design_bands(design.model, design.networks, plant.cv_names, BANDS, BAND_INSTANTS, tuning.Np)
    f = fields(model, Ts)
    du_max = f["limits"]["du_max"][0]
    record = {
        "output_bands": "soft bands on both CO drum levels (1 +- 0.1 m) and steam temperatures (500 +- 5 degC), "
                        "measured outputs with tracking weight 0 (docs/fuel_economy.md)",
        "arrangement": "CO firing-rate master: MVs both CO firing rates; CVs the off-gas balance (available "
                       "minus CO fuel, pu) at the economic setpoint and the CO1 - CO2 steam split at 0 (equal "
                       "shares); header pressure left to the PI master (docs/fuel_economy.md)",
        "output_scale": list(output_scale),
        "weights_and_noise": "q_weights, R and the Kalman noise are per scaled CV unit (design.laguerre.scaled)",
        "design_model": "linearized multi_boiler plant, ZOH at Ts, with the PI set closed (from its file)",
        "pi_set": {"source": pi.source, "sha256": pi.sha256},
        "linearization_step_error": loop.linearization_step_error,
        "linear_load_step": {
            "with_mpc": linear_step(loop, design, du_max),
            "pi_alone_co_firing_held": linear_step(loop, None, du_max),
        },
        "linear_offgas_step": {
            "with_mpc": linear_step(loop, design, du_max, 1, OFFGAS_STEP_PU),
            "pi_alone_co_firing_held": linear_step(loop, None, du_max, 1, OFFGAS_STEP_PU),
        },
        "rejected_header_pressure_mpc": shared_header_alternative(pi, model, Ts, tuning),
        "rejected_gas_flow_only_mpc": single_cv_alternative(loop, Ts, tuning),
    }
    return mpc_document(design, Ts, f, record, bands)


def emit(pi_path: str | Path, output: str | Path, tuning: MpcTuning = TUNING) -> str:
    """Design against the PI file ``pi_path``, validate against multi_boiler.dbc, write; sha256."""
    db = load_multi_boiler_database()
    pi = load_coefficients(pi_path, db=db)
    document = build_multi_boiler_mpc_document(pi, tuning)
    parse_coefficients(seal(document), db=db, source=str(output))
    return dump_coefficients(document, output)
