"""Soft bands on measured outputs at chosen future instants, as rows in ``eta`` (Wang's output
constraints; docs/mpc.md).

With the augmented model ``xa(k+t|k) = A^t xa(k) + Phi(t)' eta`` (:mod:`design.laguerre.prediction`),
output ``b`` (row ``C_b`` of ``C = [0, I]``) at instant ``t >= 1`` must stay in its band::

    y_min - C_b A^t xa(k) <= C_b Phi(t)' eta <= y_max - C_b A^t xa(k)

so each band row is fixed, ``M_y = C_b Phi(t)'``, and its bounds move with the estimate
through ``P_y = C_b A^t``. Rows are instant-major, ``t_index * nb + b``. An output with a band
need not be tracked: it enters the design plant as a measured output with tracking weight 0
(:class:`~design.laguerre.synthesis.MpcTuning` ``q_weights``), so the estimator and the
prediction know it, and the cost ignores it. The runtime softens every row with a slack at the
band's ``weight`` (QP cost per signal unit of violation, an exact penalty: large enough, and
a feasible band is kept exactly), because a disturbance can put a band out of reach.

The rows are built here by the prediction's state recursion and checked against an independent
recomputation: each Laguerre function driven through the augmented model by
``scipy.signal.dlsim``, and ``A^t`` by ``numpy.linalg.matrix_power``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.signal import dlsim

from design.laguerre.network import LaguerreNetwork
from design.laguerre.prediction import AugmentedModel
from protocol.errors import ConfigurationError

ROWS_TOL = 1e-9  # relative to the largest entry: the rows against their independent recomputation


class OutputBandError(ConfigurationError):
    """A band was rejected; ``field`` names it (``band``, ``band_instants``)."""


@dataclass(frozen=True)
class OutputBand:
    """Output ``output`` (a CV name of the design plant) within ``[y_min, y_max]`` (absolute,
    the signal's unit); ``weight``: QP cost per signal unit of violation (> 0)."""

    output: str
    y_min: float
    y_max: float
    weight: float

    def __post_init__(self):
        for name in ("y_min", "y_max", "weight"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise OutputBandError("band", f"{self.output}: {name} must be a finite number, got {value!r}")
        if not self.y_min < self.y_max:
            raise OutputBandError("band", f"{self.output}: y_min {self.y_min!r} must be < y_max {self.y_max!r}")
        if not self.weight > 0:
            raise OutputBandError("band", f"{self.output}: weight must be > 0, got {self.weight!r}")


@dataclass(frozen=True, eq=False)
class BandRows:
    """The bands with their rows: ``outputs`` index the CVs; ``M_y``, ``P_y`` instant-major."""

    bands: tuple[OutputBand, ...]
    outputs: tuple[int, ...]
    instants: tuple[int, ...]
    M_y: np.ndarray
    P_y: np.ndarray
    check_error: float  # largest relative difference from the independent recomputation

    def document(self) -> dict:
        """The coefficient file's ``controller.output_constraints`` block."""
        return {
            "outputs": [b.output for b in self.bands],
            "y_min": [float(b.y_min) for b in self.bands], "y_max": [float(b.y_max) for b in self.bands],
            "weight": [float(b.weight) for b in self.bands],
            "instants": list(self.instants),
            "M_y": self.M_y.tolist(), "P_y": self.P_y.tolist(),
        }


def band_rows(model: AugmentedModel, networks: Sequence[LaguerreNetwork], outputs: Sequence[int],
              instants: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(M_y, P_y)`` by ``Phi(t+1)' = A Phi(t)' + B_L(t)`` and ``A^(t+1) = A A^t`` (module docstring)."""
    A, B = model.A, model.B
    states = [model.n_plant_states + i for i in outputs]
    t_max, nb = max(instants), len(outputs)
    L = [net.functions(t_max) for net in networks]
    n_eta = sum(net.N for net in networks)
    phi_t, a_t = np.zeros((model.n_states, n_eta)), np.eye(model.n_states)
    M_y, P_y = np.zeros((len(instants) * nb, n_eta)), np.zeros((len(instants) * nb, model.n_states))
    at = {t: k for k, t in enumerate(instants)}
    for t in range(t_max):
        phi_t = A @ phi_t + np.hstack([np.outer(B[:, j], L[j][t]) for j in range(len(networks))])  # Phi(t+1)'
        a_t = A @ a_t
        if t + 1 in at:
            k = at[t + 1]
            M_y[k * nb:(k + 1) * nb], P_y[k * nb:(k + 1) * nb] = phi_t[states], a_t[states]
    return M_y, P_y


def independent_rows(model: AugmentedModel, networks: Sequence[LaguerreNetwork], outputs: Sequence[int],
                     instants: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The same rows another way: column ``i`` of ``M_y`` is the band outputs' response when MV
    ``j`` moves by Laguerre function ``i`` (``scipy.signal.dlsim``, zero initial state, the
    output read one sample after the input: ``y(t)`` is ``xa(t)``'s output block), ``P_y`` the
    rows of ``numpy.linalg.matrix_power(A, t)``."""
    t_max, nb, n = max(instants), len(outputs), model.n_plant_states
    C = np.zeros((nb, model.n_states))
    C[np.arange(nb), [n + i for i in outputs]] = 1.0
    M_y = np.zeros((len(instants) * nb, sum(net.N for net in networks)))
    col = 0
    for j, net in enumerate(networks):
        L = net.functions(t_max + 1)
        for i in range(net.N):
            _, y, _ = dlsim((model.A, model.B[:, [j]], C, np.zeros((nb, 1)), 1.0), L[:, i][:, None])
            y = np.atleast_2d(y.reshape(t_max + 1, nb))
            for k, t in enumerate(instants):
                M_y[k * nb:(k + 1) * nb, col] = y[t]
            col += 1
    P_y = np.vstack([C @ np.linalg.matrix_power(model.A, t) for t in instants])
    return M_y, P_y


def design_bands(model: AugmentedModel, networks: Sequence[LaguerreNetwork], cv_names: Sequence[str],
                 bands: Sequence[OutputBand], instants: Sequence[int], Np: int) -> BandRows:
    """The checked rows of ``bands`` (outputs named among ``cv_names``) at ``instants`` (1..Np,
    strictly increasing); OutputBandError on a bad choice, ValueError if the two
    recomputations disagree."""
    bands, instants = tuple(bands), tuple(instants)
    if not bands:
        raise OutputBandError("band", "at least one band")
    outputs = []
    for b in bands:
        if b.output not in cv_names:
            raise OutputBandError("band", f"{b.output!r} is not a CV of the design plant ({', '.join(cv_names)})")
        if cv_names.index(b.output) in outputs:
            raise OutputBandError("band", f"{b.output!r} has two bands")
        outputs.append(list(cv_names).index(b.output))
    if not instants or any(isinstance(t, bool) or not isinstance(t, (int, np.integer)) for t in instants) \
            or instants[0] < 1 or instants[-1] > Np or any(b <= a for a, b in zip(instants, instants[1:])):
        raise OutputBandError("band_instants", f"must be strictly increasing integers in 1..Np = {Np}, got {list(instants)}")
    M_y, P_y = band_rows(model, networks, outputs, instants)
    M_ref, P_ref = independent_rows(model, networks, outputs, instants)
    error = max(float(np.max(np.abs(M_y - M_ref))) / max(float(np.max(np.abs(M_ref))), 1e-300),
                float(np.max(np.abs(P_y - P_ref))) / max(float(np.max(np.abs(P_ref))), 1e-300))
    if not error <= ROWS_TOL:
        raise ValueError(f"the band rows differ from their independent recomputation by {error:.3g} (> {ROWS_TOL:g})")
    return BandRows(bands=bands, outputs=tuple(outputs), instants=tuple(int(t) for t in instants),
                    M_y=M_y, P_y=P_y, check_error=error)
