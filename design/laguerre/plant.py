"""The discrete plant an MPC is designed on: chosen inputs and outputs, reduced by structure.

``x(k+1) = A x(k) + B u(k)``, ``y(k) = C x(k) + D u(k)``: deviation variables about the
operating point, in the units of the named signals; ``Ts`` in s. ``u`` are the MPC's
manipulated variables (MVs), ``y`` its controlled outputs (CVs), a subset of the plant's.

**Structural reduction.** Before discretizing, states that no chosen input reaches or that
reach no chosen output through the zero pattern of ``(A, B, C)`` are dropped. That is the
exact Kalman decomposition for generic entries, done on exact zeros (no rank decisions): the
transfer function from the MVs to the CVs is unchanged, and modes the MPC can neither move
nor see (for the boiler's firing rate -> header pressure: the drum inventory integrator and
the steam-temperature chain) cannot make its estimator undetectable. Inputs that are not
MVs are held at their operating point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from design.discretize import discretize
from design.plant_model import LinearPlant
from protocol.errors import ConfigurationError


class MpcPlantError(ConfigurationError):
    """A plant or channel choice was rejected; ``field`` names the option (``mv``, ``cv``, ``Ts``)."""


@dataclass(frozen=True, eq=False)  # eq=False: arrays have no single truth value
class MpcPlant:
    """A discrete plant for MPC design (module docstring); arrays read-only."""

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float
    state_names: tuple[str, ...]
    mv_names: tuple[str, ...]
    cv_names: tuple[str, ...]
    dropped_states: tuple[str, ...]  # removed by the structural reduction
    discretization: str  # "zoh" from continuous time, "given" for a discrete plant

    def __post_init__(self):
        for field in "ABCD":
            a = np.array(getattr(self, field), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, field, a)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


def structural_reduction(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Indices of the states reachable from ``B``'s inputs and observable from ``C``'s outputs.

    State ``i`` reaches state ``j`` when ``A[j, i] != 0``; reachability and observability
    are propagated over that graph (exact zeros only).
    """
    edges = A != 0  # edges[j, i]: i feeds j
    reach = np.any(B != 0, axis=1)
    seen = np.any(C != 0, axis=0)
    for _ in range(A.shape[0]):
        reach = reach | np.any(edges[:, reach], axis=1)
        seen = seen | np.any(edges[seen, :], axis=0)
    return np.flatnonzero(reach & seen)


def _indices(names: Sequence[str], available: Sequence[str], field: str) -> list[int]:
    if not names:
        raise MpcPlantError(field, "choose at least one")
    out = []
    for name in names:
        if name not in available:
            raise MpcPlantError(field, f"unknown signal {name!r}; the plant has {', '.join(available)}")
        if available.index(name) in out:
            raise MpcPlantError(field, f"{name!r} chosen twice")
        out.append(available.index(name))
    return out


def select_plant(
    name: str,
    A, B, C, D,
    state_names: Sequence[str],
    input_names: Sequence[str],
    output_names: Sequence[str],
    mvs: Sequence[str],
    cvs: Sequence[str],
    Ts: float,
    time: str = "continuous",
) -> MpcPlant:
    """Pick MVs and CVs, reduce by structure, and discretize by ZOH (continuous ``time``).

    A ``"discrete"`` model is taken as it is (its period must be ``Ts``; the caller checks).
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    iu = _indices(list(mvs), list(input_names), "mv")
    iy = _indices(list(cvs), list(output_names), "cv")
    B, C, D = B[:, iu], C[iy, :], D[np.ix_(iy, iu)]
    keep = structural_reduction(A, B, C)
    if keep.size == 0:
        raise MpcPlantError("cv", f"no chosen output {list(cvs)} is reached by any chosen input {list(mvs)}")
    dropped = tuple(state_names[i] for i in range(A.shape[0]) if i not in set(keep.tolist()))
    A, B, C = A[np.ix_(keep, keep)], B[keep, :], C[:, keep]
    if time == "continuous":
        sysd = discretize(A, B, C, D, Ts, "zoh", balance=True)
        A, B, C, D, how = sysd.A, sysd.B, sysd.C, sysd.D, "zoh"
    else:
        how = "given"
    return MpcPlant(
        name=name, A=A, B=B, C=C, D=D, Ts=float(Ts),
        state_names=tuple(state_names[i] for i in keep), mv_names=tuple(mvs), cv_names=tuple(cvs),
        dropped_states=dropped, discretization=how,
    )


def from_linear_plant(plant: LinearPlant, mvs: Sequence[str] | None, cvs: Sequence[str] | None, Ts: float) -> MpcPlant:
    """A ``fieldloop.plant/1`` plant (its nominal A); default: every input and every output."""
    if plant.time == "discrete" and abs(plant.Ts - Ts) > 1e-12 * max(1.0, Ts):
        raise MpcPlantError("Ts", f"the plant is discrete with Ts = {plant.Ts:g} s; the MPC must use it, got {Ts:g} s")
    return select_plant(
        plant.name, plant.A_nominal, plant.B, plant.C, plant.D,
        plant.state_names, plant.input_names, plant.output_names,
        mvs or plant.input_names, cvs or plant.output_names, Ts, time=plant.time,
    )

