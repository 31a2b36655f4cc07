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

from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from design.plants.boiler_io import LOOPS, boiler_fields
from design.closed_loop import closed_loop_matrix, from_error_form, schur_stable
from design.linearize import linearize
from design.lti_emit import discrete_document
from design.pid import PidTuning, decentralized_pid
from simplant.boiler_header import BoilerHeader

BASELINE = {
    "drum_level": PidTuning(Kp=60.0, Ti=500.0),
    "header_pressure": PidTuning(Kp=6.0, Ti=60.0),
    "steam_temperature": PidTuning(Kp=0.012, Ti=200.0),
}


def build_boiler_pid_document(tunings: dict[str, PidTuning], Ts: float) -> dict:
    """The coefficient document (unsealed) for the given per-loop tunings at period ``Ts``."""
    model = BoilerHeader()
    ctrl = decentralized_pid([tunings[name] for name in LOOPS], Ts)
    plant = sampled_plant(model, Ts)
    checks = closed_loop_checks(plant, ctrl)
    if not schur_stable(checks["closed_loop_spectral_radius"]):
        raise ValueError(
            f"the closed loop is unstable on the linearized plant "
            f"(spectral radius {checks['closed_loop_spectral_radius']:.6f}); refusing to emit"
        )
    design = {
        "loops": {name: {"Kp": t.Kp, "Ti": _json_float(t.Ti), "Td": t.Td, "N": t.N} for name, t in tunings.items()},
        "discretization": "backward rectangle integral, backward-difference filtered derivative",
        "checks": checks,
    }
    return discrete_document(
        ctrl.A, ctrl.B, ctrl.C, ctrl.D, ctrl.Kaw, "Hanus conditioning, Kaw = B D^-1 per loop", Ts,
        boiler_fields(model, Ts), plant=model.name, design_method="pid", design=design,
        design_plant=plant.matrices,
    )


@dataclass(frozen=True)
class SampledPlant:
    """The plant linearized at its operating point, ZOH-sampled at the controller's period."""

    matrices: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # discrete A, B, C, D
    linearization_step_error: float


def sampled_plant(model: BoilerHeader, Ts: float) -> SampledPlant:
    lin = linearize(model)
    Ad, Bd, Cd, Dd, _ = cont2discrete((lin.A, lin.B, lin.C, lin.D), Ts, method="zoh")
    return SampledPlant((Ad, Bd, Cd, Dd), lin.jacobian_step_error)


def closed_loop_checks(plant: SampledPlant, ctrl) -> dict:
    """Spectral radius of the discrete closed loop, all loops and each loop opened."""
    Ad, Bd, Cd, Dd = plant.matrices

    def eigenvalues(held):
        k = from_error_form(ctrl.A, ctrl.B, ctrl.C, ctrl.D, held)
        return np.linalg.eigvals(closed_loop_matrix(Ad, Bd, Cd, k, Dd))

    opened = {}
    for i, name in enumerate(LOOPS):
        held = np.zeros(len(LOOPS), dtype=bool)
        held[i] = True
        # The opened loop's integrator and the level integrator sit on the unit circle.
        opened[name] = int(np.sum(np.abs(eigenvalues(held)) > 1.0 + 1e-7))
    return {
        "closed_loop_spectral_radius": float(np.max(np.abs(eigenvalues(None)))),
        "unstable_poles_with_loop_opened": opened,
        "linearization_step_error": plant.linearization_step_error,
    }


def _json_float(value: float):
    return value if np.isfinite(value) else "inf"
