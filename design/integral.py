"""Integral action for any LMI output-feedback design, by augmentation.

One integrator per plant output, ``z_i' = y_i - r_i``, is added to the plant and measured by
the controller itself (measurements ``(dy, z)``), so the synthesized controller has integral
action by construction: the closed loop, if stable, tracks constant setpoints without offset.
Integrator ``i`` joins the subsystem that owns output ``i``, and a controller input that may
see ``y_j`` may see ``z_j`` (the structure mask is repeated), so the design's information
structure is the plant's.

After the synthesis, the controller ``u = K(s) [dy; z]`` and the integrators are one controller
with the plant-output deviation ``dy`` as its input (``e = -dy`` in the coefficient file)::

    [xk; z]' = [[Ak, Bkz], [0, 0]] [xk; z] + [[Bky], [I]] dy
    u        = [Ck, Dkz] [xk; z] + Dky dy
"""

from __future__ import annotations

import numpy as np

from design.lmi.common import SynthesisError
from design.plant_model import LinearPlant, Subsystem, make_plant


def augmented(A, B, C, D) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C, D)`` with one integrator per output, ``z' = dy``, and measurements ``(dy, z)``."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    n, p = A.shape[0], C.shape[0]
    return (np.block([[A, np.zeros((n, p))], [C, np.zeros((p, p))]]), np.vstack([B, D]),
            np.block([[C, np.zeros((p, p))], [np.zeros((p, n)), np.eye(p)]]), np.vstack([D, np.zeros((p, B.shape[1]))]))


def with_integrators(plant: LinearPlant) -> LinearPlant:
    """``plant`` (continuous) with one measured integrator per output (module docstring).
    Raises SynthesisError for a discrete plant (the LMI methods are continuous-time) and when
    integrators cannot all be driven to zero: fewer inputs than outputs, or a transmission
    zero at s = 0 (``[[A, B], [C, D]]`` short of rank n + p)."""
    if plant.time != "continuous":
        raise SynthesisError("time: integral action by augmentation is for continuous plants (the LMI methods "
                             "are continuous-time); design a discrete plant with design pid or mpc")
    A, B, C, D = plant.A_nominal, plant.B, plant.C, plant.D
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if np.linalg.matrix_rank(np.block([[A, B], [C, D]])) < n + p:
        raise SynthesisError(f"integral action: the {p} outputs cannot all be held at their setpoints by the {m} "
                             "inputs (fewer inputs, or a zero at s = 0: [[A, B], [C, D]] has rank below n + p)")
    Aa, Ba, Ca, Da = augmented(A, B, C, D)
    subsystems = tuple(
        Subsystem(tuple(s.states) + tuple(n + i for i in s.outputs), tuple(s.inputs),
                  tuple(s.outputs) + tuple(p + i for i in s.outputs))
        for s in plant.subsystems
    )
    structure = None if plant.structure is None else np.hstack([plant.structure, plant.structure])
    return make_plant(
        f"{plant.name}+integrators", Aa, Ba, Ca, Da, subsystems=subsystems, structure=structure,
        state_names=tuple(plant.state_names) + tuple(f"int_{y}" for y in plant.output_names),
        input_names=plant.input_names,
        output_names=tuple(plant.output_names) + tuple(f"int_{y}" for y in plant.output_names),
    )


def integral_controller(controller: dict, p: int) -> dict:
    """The synthesized ``Ak, Bk, Ck, Dk`` (measurements ``(dy, z)``, ``p`` outputs) with its
    integrators, as ``Ak, Bk, Ck, Dk`` from ``dy`` (module docstring)."""
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(controller[k], float)) for k in ("Ak", "Bk", "Ck", "Dk"))
    nk, m = Ak.shape[0], Ck.shape[0]
    Bky, Bkz = Bk[:, :p], Bk[:, p:]
    Dky, Dkz = Dk[:, :p], Dk[:, p:]
    return {
        "Ak": np.block([[Ak, Bkz], [np.zeros((p, nk)), np.zeros((p, p))]]),
        "Bk": np.vstack([Bky, np.eye(p)]),
        "Ck": np.hstack([Ck, Dkz]).reshape(m, nk + p),
        "Dk": Dky,
    }
