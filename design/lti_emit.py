"""A continuous LTI controller, discretized and written as a coefficient file (kind ``lti``).

The syntheses deliver ``xk' = Ak xk + Bk dy``, ``du = Ck xk + Dk dy`` in deviation variables
about the operating point (``dy = y - y0``, ``du = u - u0``). The coefficient file's
controller input is the error ``e = setpoint - y``, which equals ``-dy`` when the setpoints
are the operating point's outputs, so the discrete ``B`` and ``D`` change sign.

Anti-windup gain ``Kaw`` (runtime: ``x+ = A x + B e + Kaw (u_applied - u_raw)``): the Hanus
conditioning gain ``B D^-1`` when ``D`` is square, invertible and ``A - B D^-1 C`` is Schur
stable with margin; otherwise the steady-state gain of a discrete Kalman filter on
``(A, C)`` (``scipy.linalg.solve_discrete_are``, identity weights), which makes ``A - Kaw C``
Schur stable whenever ``(C, A)`` is detectable. Either way the loader re-checks it.
"""

from __future__ import annotations

import datetime as _dt
from importlib import metadata as _metadata
from typing import Sequence

import numpy as np
import scipy.linalg

from design.closed_loop import SCHUR_MARGIN
from design.discretize import discretize, float32_check
from protocol.closed_loop import error_form_loop, peak_gain, spectral_radius
from protocol.coefficients import FORMAT_V1

_SCHUR = 1.0 - SCHUR_MARGIN


class EmitError(ValueError):
    """The controller cannot be written as a safe coefficient file."""


def anti_windup_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, str]:
    """``Kaw`` and the name of the method that produced it (see the module docstring)."""
    n = A.shape[0]
    if n == 0:
        return np.zeros((0, C.shape[0])), "none (static gain)"
    if D.shape[0] == D.shape[1] and np.linalg.matrix_rank(D) == D.shape[0]:
        K = B @ np.linalg.inv(D)
        if np.max(np.abs(np.linalg.eigvals(A - K @ C))) < _SCHUR:
            return K, "Hanus conditioning, Kaw = B D^-1"
    try:
        P = scipy.linalg.solve_discrete_are(A.T, C.T, np.eye(n), np.eye(C.shape[0]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise EmitError(f"no stabilizing anti-windup gain: (C, A) not detectable ({exc})") from exc
    K = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + np.eye(C.shape[0]))
    rho = float(np.max(np.abs(np.linalg.eigvals(A - K @ C))))
    if rho >= _SCHUR:
        raise EmitError(f"no stabilizing anti-windup gain: A - Kaw C has spectral radius {rho:.6g}")
    return K, "steady-state Kalman gain on (A, C), identity weights"


def lti_document(
    controller: dict,
    Ts: float,
    method: str,
    fields: dict,
    plant: str,
    design_method: str,
    design: dict,
    loop_blocks: Sequence[tuple[int, int]] | None = None,
    design_plant: tuple | None = None,
) -> dict:
    """The (unsealed) coefficient document for a continuous controller.

    ``controller``: ``K`` (static, ``du = K dy``) or ``Ak, Bk, Ck, Dk``. ``fields``: the
    plant's operating point, limits and bindings (e.g. ``design.plants.boiler_io.boiler_fields``).
    ``loop_blocks``: half-open state ranges per loop, for the float32 check's per-loop report.
    ``design_plant``: the discrete plant ``(A, B, C, D)`` at ``Ts`` the loop was checked with
    (see :func:`discrete_document`).
    Raises :class:`EmitError` when the float32 realization is not safe.
    """
    if "K" in controller and "Ak" not in controller:
        K = np.asarray(controller["K"], float)
        Ak, Bk, Ck, Dk = np.zeros((0, 0)), np.zeros((0, K.shape[1])), np.zeros((K.shape[0], 0)), K
    else:
        Ak, Bk, Ck, Dk = (np.asarray(controller[k], float) for k in ("Ak", "Bk", "Ck", "Dk"))
    sysd = discretize(Ak, Bk, Ck, Dk, Ts, method) if Ak.shape[0] else None
    A = sysd.A if sysd else Ak
    B = -(sysd.B if sysd else Bk)  # e = -dy
    C = sysd.C if sysd else Ck
    D = -(sysd.D if sysd else Dk)
    Kaw, aw_method = anti_windup_gain(A, B, C, D)
    f32 = None
    if sysd is not None:
        report = float32_check(sysd, blocks=loop_blocks)
        f32 = {
            "ok": report.ok, "reason": report.reason, "rho64": report.rho64, "rho32": report.rho32,
            "failing_loops": list(report.failing_blocks), "step_deviation": report.step_deviation,
        }
        if not report.ok:
            raise EmitError(f"float32 realization unsafe: {report.reason}"
                            + (f" (failing loops {list(report.failing_blocks)})" if report.failing_blocks else ""))
    design = {**design, "discretization": method if sysd else "none (static gain)", "float32": f32}
    return discrete_document(A, B, C, D, Kaw, aw_method, Ts, fields, plant, design_method, design,
                             design_plant=design_plant)


def discrete_document(
    A, B, C, D, Kaw, anti_windup: str, Ts: float, fields: dict, plant: str, design_method: str, design: dict,
    design_plant: tuple | None = None,
) -> dict:
    """The (unsealed) coefficient document of a discrete controller already in the file's
    convention (input ``e = setpoint - y``); ``declared_stable`` when its spectral radius is
    below 1 - 1e-6. Every emitter in design/ ends here.

    ``design_plant``: the discrete plant ``(A, B, C, D)`` at ``Ts`` (deviation variables, the
    controller's outputs in, its measurements out) the design checked the loop with; written
    with its bounds (:func:`design_plant_block`) so the loader re-checks the closed loop."""
    A = np.asarray(A, float)
    rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.shape[0] else 0.0
    extra = {} if design_plant is None else {"design_plant": design_plant_block(design_plant, A, B, C, D)}
    return {
        "format": FORMAT_V1,
        "kind": "lti",
        "Ts": Ts,
        "controller": {
            "A": A.tolist(), "B": np.asarray(B).tolist(), "C": np.asarray(C).tolist(),
            "D": np.asarray(D).tolist(), "Kaw": np.asarray(Kaw).tolist(),
            "declared_stable": bool(rho < _SCHUR),
        },
        **fields,
        "metadata": {
            "plant": plant,
            "method": design_method,
            "design": {**design, "anti_windup": anti_windup, "controller_spectral_radius": rho},
            "created": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "tool_version": _tool_version(),
        },
        **extra,
    }


# Headroom of the declared bounds over what the design achieved: the loader's figures differ
# from the design's only by rounding, so halfway to the unit circle and twice the gain refuse
# a changed controller (the attack: D scaled by 1e6), never a re-computed one.
GAIN_HEADROOM = 2.0


def with_design_plant(document: dict, design_plant: tuple) -> dict:
    """``document`` with its ``design_plant`` field set from its own controller (an emitter
    that checks the discrete loop after :func:`lti_document` adds the plant it checked with)."""
    c = document["controller"]
    matrices = (np.asarray(c[key], float) for key in ("A", "B", "C", "D"))
    return {**document, "design_plant": design_plant_block(design_plant, *matrices)}


def design_plant_block(design_plant: tuple, A, B, C, D) -> dict:
    """The file's ``design_plant`` field: the plant and the bounds the loader holds the closed
    loop to (spectral radius halfway between the design's and 1, :data:`GAIN_HEADROOM` times
    the controller's peak gain). Raises :class:`EmitError` for a loop that is not stable."""
    Ap, Bp, Cp, Dp = (np.atleast_2d(np.asarray(M, float)) for M in design_plant)
    rho = spectral_radius(error_form_loop((Ap, Bp, Cp, Dp), *(np.asarray(M, float) for M in (A, B, C, D))))
    if not rho < _SCHUR:
        raise EmitError(f"the closed loop with the design plant has spectral radius {rho:.6g}: not stable")
    return {
        "A": Ap.tolist(), "B": Bp.tolist(), "C": Cp.tolist(), "D": Dp.tolist(),
        "max_spectral_radius": rho + 0.5 * (1.0 - rho),
        "max_gain": GAIN_HEADROOM * max(peak_gain(A, B, C, D), np.finfo(float).tiny),
    }


def _tool_version() -> str:
    try:
        return _metadata.version("fieldloop")
    except _metadata.PackageNotFoundError:
        return "0+unknown"
