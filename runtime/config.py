"""Supervisor configuration: per-loop fallback policy and fault-detection thresholds.

Read from TOML (``tomllib``); every field has a default a plant engineer would accept, so an
empty file is a valid configuration. Units: cycles of the runtime, and the bound signals'
engineering units for tolerances, safe values and plausibility limits::

    [detection]
    timeout_cycles = 3          # no good frame for this many cycles: SENSOR_TIMEOUT
    integrity_errors = 3        # this many bad frames (CRC, counter, length) ...
    integrity_window = 10       # ... within this many cycles: INTEGRITY
    mismatch_cycles = 3         # feedback off the command for this many cycles: ACTUATOR_MISMATCH
    stale_cycles = 20           # a measurement unchanged this many cycles ...
    stale_output_move = 0.01    # ... while an output it drives travelled this fraction of its
                                # controller's [u_min, u_max] span: STALE

    [inputs."BoilerSensors.DrumLevel"]
    plausible = [0.05, 2.0]     # outside (or non-finite): OUT_OF_RANGE; default: strictly
                                # inside the DBC range (a transmitter at its range end has
                                # failed or saturated, NAMUR NE 43)

    [loops."BoilerActuators.FiringRate"]
    substitute = "safe"         # FALLBACK output: "hold" | "safe" | "controller"
    safe_value = 0.4            # for "safe", and the OFF output (default: hold in OFF too)
    fallback_controller = "pi"  # for "controller": a loaded controller's name
    recovery = "operator"       # "auto" (after clean_cycles) | "operator" (ACKNOWLEDGE)
    clean_cycles = 10
    mismatch_tolerance = 0.01   # |feedback - command| above this is a mismatch
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from protocol.bounded_toml import load_toml
from protocol.errors import ConfigurationError

MAX_SUPERVISOR_BYTES = 256 * 1024  # a policy file is a page of TOML; refuse anything larger unread


class Substitute(enum.Enum):
    HOLD = "hold"
    SAFE = "safe"
    CONTROLLER = "controller"


class Recovery(enum.Enum):
    AUTO = "auto"
    OPERATOR = "operator"


@dataclass(frozen=True)
class LoopPolicy:
    """What one loop does in FALLBACK and OFF, and how it comes back."""

    substitute: Substitute = Substitute.HOLD
    safe_value: float | None = None
    fallback_controller: str | None = None
    recovery: Recovery = Recovery.AUTO
    clean_cycles: int = 10
    mismatch_tolerance: float | None = None  # None: 1 % of the actuator signal's DBC range


@dataclass(frozen=True)
class DetectionConfig:
    timeout_cycles: int = 3
    integrity_errors: int = 3
    integrity_window: int = 10
    mismatch_cycles: int = 3
    stale_cycles: int = 20
    stale_output_move: float = 0.01


@dataclass(frozen=True)
class SupervisorConfig:
    detection: DetectionConfig = DetectionConfig()
    plausible: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # input signal -> range
    loops: Mapping[str, LoopPolicy] = field(default_factory=dict)  # output signal -> policy

    def policy(self, output_signal: str) -> LoopPolicy:
        return self.loops.get(output_signal, LoopPolicy())


def load_supervisor_config(path: str | Path) -> SupervisorConfig:
    """Read and check a TOML file (bounded: size and nesting before parsing);
    ConfigurationError names the offending key."""
    return parse_supervisor_config(load_toml(path, MAX_SUPERVISOR_BYTES, ConfigurationError))


def parse_supervisor_config(document: Mapping[str, Any]) -> SupervisorConfig:
    _keys(document, {"detection", "inputs", "loops"}, "$")
    det = document.get("detection", {})
    _keys(det, {"timeout_cycles", "integrity_errors", "integrity_window", "mismatch_cycles", "stale_cycles",
                "stale_output_move"}, "detection")
    counts = {k: _count(v, f"detection.{k}") for k, v in det.items() if k != "stale_output_move"}
    move = det.get("stale_output_move", DetectionConfig.stale_output_move)
    move = _real(move, "detection.stale_output_move")
    if not 0 < move <= 1:
        raise ConfigurationError("detection.stale_output_move", f"must be in (0, 1], got {move}")
    detection = DetectionConfig(**counts, stale_output_move=move)
    if detection.integrity_errors > detection.integrity_window:
        raise ConfigurationError("detection.integrity_errors", "cannot exceed detection.integrity_window")
    plausible = {}
    for signal, entry in document.get("inputs", {}).items():
        _keys(entry, {"plausible"}, f"inputs.{signal}")
        lohi = entry.get("plausible")
        if lohi is not None:
            if not (isinstance(lohi, list) and len(lohi) == 2):
                raise ConfigurationError(f"inputs.{signal}.plausible", "must be [low, high]")
            lo, hi = (_real(v, f"inputs.{signal}.plausible") for v in lohi)
            if not lo < hi:
                raise ConfigurationError(f"inputs.{signal}.plausible", f"low {lo} must be < high {hi}")
            plausible[signal] = (lo, hi)
    loops = {}
    for signal, entry in document.get("loops", {}).items():
        loops[signal] = _policy(entry, f"loops.{signal}")
    return SupervisorConfig(detection=detection, plausible=plausible, loops=loops)


def _policy(entry: Mapping[str, Any], path: str) -> LoopPolicy:
    _keys(entry, {"substitute", "safe_value", "fallback_controller", "recovery", "clean_cycles",
                  "mismatch_tolerance"}, path)
    try:
        substitute = Substitute(entry.get("substitute", "hold"))
    except ValueError:
        raise ConfigurationError(f"{path}.substitute", "must be 'hold', 'safe' or 'controller'") from None
    try:
        recovery = Recovery(entry.get("recovery", "auto"))
    except ValueError:
        raise ConfigurationError(f"{path}.recovery", "must be 'auto' or 'operator'") from None
    safe = entry.get("safe_value")
    safe = None if safe is None else _real(safe, f"{path}.safe_value")
    if substitute is Substitute.SAFE and safe is None:
        raise ConfigurationError(f"{path}.safe_value", "substitute 'safe' needs a safe_value")
    fallback = entry.get("fallback_controller")
    if substitute is Substitute.CONTROLLER and not (isinstance(fallback, str) and fallback):
        raise ConfigurationError(f"{path}.fallback_controller", "substitute 'controller' needs a controller name")
    tol = entry.get("mismatch_tolerance")
    if tol is not None:
        tol = _real(tol, f"{path}.mismatch_tolerance")
        if not tol > 0:
            raise ConfigurationError(f"{path}.mismatch_tolerance", "must be > 0")
    return LoopPolicy(
        substitute=substitute, safe_value=safe, fallback_controller=fallback, recovery=recovery,
        clean_cycles=_count(entry.get("clean_cycles", 10), f"{path}.clean_cycles"),
        mismatch_tolerance=tol,
    )


def _keys(obj: Any, allowed: set[str], path: str) -> None:
    if not isinstance(obj, Mapping):
        raise ConfigurationError(path, "must be a table")
    extra = set(obj) - allowed
    if extra:
        raise ConfigurationError(f"{path}.{sorted(extra)[0]}", f"unknown key; known: {', '.join(sorted(allowed))}")


def _count(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigurationError(path, f"must be an integer >= 1, got {value!r}")
    return value


def _real(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigurationError(path, f"must be a finite number, got {value!r}")
    return float(value)
