"""The boiler-header plant's "existing PI controllers" baseline, as a coefficient file.

Pairing (thesis chapters 3-4): feedwater -> drum level, firing rate -> header pressure,
spray -> steam temperature. Tuning (Ts = 6 s), chosen on the linearized plant by a grid over
(Kp, Ti) per loop that minimized the closed-loop spectral radius among designs whose 30 kpph
load response kept every move far inside the rate limits, then checked on the nonlinear
plant (``fieldloop hil``):

============ ====================== ======== ==========================================
loop         Kp                     Ti, s    note
============ ====================== ======== ==========================================
drum level   60 (kg/s)/m            500      integrating plant; slow reset, firm P
header       6 (1)/MPa              60       the fastest loop; firing is rate limited
steam temp   0.012 (kg/s)/degC      200      positive gain: the printed model's spray heats
============ ====================== ======== ==========================================

The design check, independent of the tuning: the eigenvalues of the discrete closed loop
(ZOH plant linearized at the operating point, with this controller) must lie inside the unit
circle; the same is checked with each loop opened in turn (loop failure), where the opened
loop's own integrator and the plant's level integrator stay on the unit circle.
"""

from __future__ import annotations

import datetime as _dt
from importlib import metadata as _metadata

import numpy as np
from scipy.signal import cont2discrete

from design.boiler_io import LOOPS, boiler_fields
from design.linearize import linearize
from design.pid import PidTuning, decentralized_pid
from protocol.coefficients import FORMAT_V1
from simplant.boiler_header import BoilerHeader

BASELINE = {
    "drum_level": PidTuning(Kp=60.0, Ti=500.0),
    "header_pressure": PidTuning(Kp=6.0, Ti=60.0),
    "steam_temperature": PidTuning(Kp=0.012, Ti=200.0),
}
_UNIT_CIRCLE = 1.0 - 1e-9


def build_boiler_pid_document(tunings: dict[str, PidTuning], Ts: float) -> dict:
    """The coefficient document (unsealed) for the given per-loop tunings at period ``Ts``."""
    model = BoilerHeader()
    ctrl = decentralized_pid([tunings[name] for name in LOOPS], Ts)
    checks = closed_loop_checks(model, ctrl, Ts)
    if checks["closed_loop_spectral_radius"] >= _UNIT_CIRCLE:
        raise ValueError(
            f"the closed loop is unstable on the linearized plant "
            f"(spectral radius {checks['closed_loop_spectral_radius']:.6f}); refusing to emit"
        )
    return {
        "format": FORMAT_V1,
        "kind": "lti",
        "Ts": Ts,
        "controller": {
            "A": ctrl.A.tolist(), "B": ctrl.B.tolist(), "C": ctrl.C.tolist(), "D": ctrl.D.tolist(),
            "Kaw": ctrl.Kaw.tolist(), "declared_stable": False,
        },
        **boiler_fields(model, Ts),
        "metadata": {
            "plant": model.name,
            "method": "pid",
            "design": {
                "loops": {
                    name: {"Kp": t.Kp, "Ti": _json_float(t.Ti), "Td": t.Td, "N": t.N}
                    for name, t in tunings.items()
                },
                "discretization": "backward rectangle integral, backward-difference filtered derivative",
                "anti_windup": "Hanus conditioning, Kaw = B D^-1 per loop",
                "checks": checks,
            },
            "created": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "tool_version": _tool_version(),
        },
    }


def closed_loop_checks(model: BoilerHeader, ctrl, Ts: float) -> dict:
    """Spectral radius of the discrete closed loop, all loops and each loop opened."""
    lin = linearize(model)
    Ad, Bd, Cd, Dd, _ = cont2discrete((lin.A, lin.B, lin.C, lin.D), Ts, method="zoh")
    all_loops = _closed_loop_radius(Ad, Bd, Cd, Dd, ctrl, np.ones(len(LOOPS)))
    opened = {}
    for i, name in enumerate(LOOPS):
        mask = np.ones(len(LOOPS))
        mask[i] = 0.0
        opened[name] = _unstable_count(Ad, Bd, Cd, Dd, ctrl, mask)
    return {
        "closed_loop_spectral_radius": all_loops,
        "unstable_poles_with_loop_opened": opened,
        "linearization_step_error": lin.jacobian_step_error,
    }


def _closed_loop_matrix(Ad, Bd, Cd, Dd, ctrl, mask) -> np.ndarray:
    # e = -y (setpoint fixed), u = M (C x_c + D e) with M masking opened loops (output held).
    M = np.diag(mask)
    Dc, Cc = M @ ctrl.D, M @ ctrl.C
    if np.any(np.abs(Dd) > 0):
        # Algebraic loop through the plant's small feedthrough: u = -Dc (Cd x + Dd u) + Cc xc.
        F = np.linalg.inv(np.eye(Dd.shape[1]) + Dc @ Dd)
    else:
        F = np.eye(Dd.shape[1])
    # u = F (-Dc Cd x + Cc xc); y = Cd x + Dd u
    Ku_x, Ku_c = -F @ Dc @ Cd, F @ Cc
    Ky_x, Ky_c = Cd + Dd @ Ku_x, Dd @ Ku_c
    top = np.hstack((Ad + Bd @ Ku_x, Bd @ Ku_c))
    # Controller state: x_c+ = A_c x_c + B_c e with e = -y.
    bottom = np.hstack((-ctrl.B @ Ky_x, ctrl.A - ctrl.B @ Ky_c))
    return np.vstack((top, bottom))


def _closed_loop_radius(Ad, Bd, Cd, Dd, ctrl, mask) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(_closed_loop_matrix(Ad, Bd, Cd, Dd, ctrl, mask)))))


def _unstable_count(Ad, Bd, Cd, Dd, ctrl, mask) -> int:
    eig = np.linalg.eigvals(_closed_loop_matrix(Ad, Bd, Cd, Dd, ctrl, mask))
    return int(np.sum(np.abs(eig) > 1.0 + 1e-7))


def _json_float(value: float):
    return value if np.isfinite(value) else "inf"


def _tool_version() -> str:
    try:
        return _metadata.version("fieldloop")
    except _metadata.PackageNotFoundError:
        return "0+unknown"
