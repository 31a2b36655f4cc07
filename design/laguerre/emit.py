"""A checked :class:`~design.laguerre.synthesis.MpcDesign` as a ``laguerre_mpc`` coefficient document."""

from __future__ import annotations

import datetime as _dt
from importlib import metadata as _metadata

import numpy as np

from design.laguerre.output_constraints import BandRows
from design.laguerre.synthesis import MpcDesign
from protocol.coefficients import FORMAT_V2


def mpc_document(design: MpcDesign, Ts: float, fields: dict, design_record: dict | None = None,
                 bands: BandRows | None = None) -> dict:
    """The (unsealed) document. ``fields``: operating point, limits and bindings for the
    design's MVs (outputs) and CVs (inputs), e.g. :func:`design.plants.boiler_mpc.boiler_mpc_fields`;
    ``bands``: the output bands (:func:`design.laguerre.output_constraints.design_bands`), None: none."""
    t = design.tuning
    record = {
        "mvs": list(design.plant.mv_names), "cvs": list(design.plant.cv_names),
        "model_states": list(design.plant.state_names), "discretization": design.plant.discretization,
        "a": list(t.a), "N": list(t.N), "Np": t.Np, "R": list(t.R), "q_weights": list(t.q_weights),
        "Q": "C' diag(q_weights) C on the augmented state", "RL": "blockdiag(R_j I_Nj)",
        "instants": list(t.instants),
        **({} if bands is None else {"band_instants": list(bands.instants),
                                     "band_rows_check_error": bands.check_error}),
        "kalman_noise": t.noise.record(),
        "checks": _plain(design.checks),
        **(design_record or {}),
    }
    m = design.model
    return {
        "format": FORMAT_V2,
        "kind": "laguerre_mpc",
        "Ts": float(Ts),
        "controller": {
            "A": m.A.tolist(), "B": m.B.tolist(), "C": m.C.tolist(), "Kf": design.Kf.tolist(),
            "laguerre": {"a": list(t.a), "N": list(t.N)},
            "Np": t.Np,
            "Omega": design.Omega.tolist(), "Psi": design.Psi.tolist(), "K": design.K.tolist(),
            "instants": list(t.instants),
            "M_du": design.M_du.tolist(), "M_u": design.M_u.tolist(),
            **({} if bands is None else {"output_constraints": bands.document()}),
        },
        **fields,
        "metadata": {
            "plant": design.plant.name,
            "method": "laguerre-mpc",
            "design": record,
            "created": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "tool_version": _tool_version(),
        },
    }


def _plain(value):
    """JSON-ready copy (no numpy scalars; inf as a string, which JSON cannot hold)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if np.isfinite(value) else str(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def _tool_version() -> str:
    try:
        return _metadata.version("fieldloop")
    except _metadata.PackageNotFoundError:
        return "0+unknown"
