"""Coefficient file schema, version 1: the one contract between design/ and runtime/.

A coefficient file is JSON::

    {
      "format": "fieldloop.coeffs/1",
      "kind": "lti",
      "Ts": 6.0,                              sample period, s
      "controller": {                         discrete state space, deviation variables
        "A": [[...]], "B": [[...]],           x(k+1) = A x(k) + B e(k) + Kaw (u_applied - u_raw)
        "C": [[...]], "D": [[...]],           u_raw(k) = u0 + C x(k) + D e(k)
        "Kaw": [[...]],                       anti-windup (back-calculation) gain, n x m
        "declared_stable": false              true: the loader demands spectral radius(A) < 1
      },
      "operating_point": {"u0": [...], "y0": [...], "setpoints": [...]},
      "limits": {"u_min": [...], "u_max": [...], "du_max": [...]},   du_max per sample
      "bindings": {
        "inputs":  [{"name": "drum_level", "signal": "BoilerSensors.DrumLevel"}, ...],
        "outputs": [{"name": "feedwater_flow", "signal": "BoilerActuators.FeedwaterFlow"}, ...]
      },
      "metadata": {"plant": ..., "method": ..., "design": {...}, "created": ISO 8601,
                   "tool_version": ...},
      "sha256": hex digest of the canonical serialization of everything else
    }

Sign convention: controller input ``e = setpoint - y`` in the bound signal's units, one per
input binding; output ``u_raw = u0 + C x + D e`` in the bound signal's units, then clamped
by the runtime to ``[u_min, u_max]`` and to ``|u - u_prev| <= du_max``. With ``n`` states,
``p`` inputs and ``m`` outputs: A n x n, B n x p, C m x n, D m x p, Kaw n x m; a static gain
has ``n = 0`` (``"A": []``, ``"B": []``, ``"C"``/``"Kaw"`` rows empty). ``u0`` and ``y0`` are
the operating point the controller was designed about (``y0``: the measurements there; for
``lti`` it is a record of the design point, and the runtime's stand-in before a first frame,
when the input is invalid anyway); ``Ts`` lies in [1e-4, 86400] s.

Anti-windup: the state is driven by the difference between the applied (clamped) and the raw
output, ``x(k+1) = A x + B e + Kaw (u_applied - u_raw)``. While an output is clamped the state
evolves with ``A - Kaw C``, which the loader requires to be Schur stable, so it cannot wind
up. ``Kaw = B D^-1`` is the Hanus conditioning technique (the state becomes what it would be
had the controller produced the applied output).

Canonical serialization (for ``sha256``): the parsed JSON object without ``sha256`` in the
JSON Canonicalization Scheme, RFC 8785 (sorted keys, no whitespace, ECMAScript number
formatting, UTF-8), so any language with a JCS implementation can seal and verify a file;
``6`` and ``6.0`` hash alike. Integers beyond +/-2^53 are not representable and are refused.

Bindings follow the DBC's directions: an input is an application signal of an E2E-protected
message that the runtime does not send; an output is an application signal of an
E2E-protected message sent by the ``Runtime`` node (not its status or heartbeat frames), and
every application signal of an output message must be bound (a frame always carries all of
them, and guessing an unbound actuator's command would command it).

:func:`load_coefficients` is the only way in: it returns a frozen :class:`CoefficientSet` or
raises :class:`CoefficientError` naming the JSON path and the reason.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import rfc8785

from protocol.database import E2E_SIGNALS, e2e_data_id
from protocol.errors import ProtocolError
from protocol.strict_json import StrictJsonError, read_strict_json

FORMAT_V1 = "fieldloop.coeffs/1"
KINDS = ("lti",)
_TOP_FIELDS = (
    "format", "kind", "Ts", "controller", "operating_point", "limits", "bindings", "metadata",
    "sha256",
)
_CONTROLLER_FIELDS = ("A", "B", "C", "D", "Kaw", "declared_stable")
_OPERATING_FIELDS = ("u0", "y0", "setpoints")
_LIMIT_FIELDS = ("u_min", "u_max", "du_max")
_BINDING_FIELDS = ("inputs", "outputs")
_BINDING_ENTRY_FIELDS = ("name", "signal")
_METADATA_FIELDS = ("plant", "method", "design", "created", "tool_version")
_SCHUR_MARGIN = 1.0 - 1e-12
TS_MIN, TS_MAX = 1e-4, 86400.0  # s: 10 kHz to one sample a day
RUNTIME_NODE = "Runtime"
RESERVED_OUTPUT_MESSAGES = ("RuntimeStatus", "Heartbeat_Runtime")
_SAFE_INTEGER = 2**53  # RFC 8785 / IEEE double exact-integer range


class CoefficientError(ProtocolError, ValueError):
    """A coefficient file was rejected; ``path`` is the JSON path of the offending field."""

    def __init__(self, path: str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


@dataclass(frozen=True)
class Binding:
    """A controller input or output bound to a DBC signal ``Message.Signal``."""

    name: str
    signal: str

    @property
    def message(self) -> str:
        return self.signal.split(".", 1)[0]

    @property
    def signal_name(self) -> str:
        return self.signal.split(".", 1)[1]


@dataclass(frozen=True)
class LtiController:
    """Discrete state-space controller in deviation variables (see module docstring)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Kaw: np.ndarray
    declared_stable: bool

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True)
class CoefficientSet:
    """A validated coefficient file. Arrays are read-only."""

    kind: str
    Ts: float
    controller: LtiController
    u0: np.ndarray
    y0: np.ndarray
    setpoints: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray
    inputs: tuple[Binding, ...]
    outputs: tuple[Binding, ...]
    metadata: Mapping[str, Any]
    sha256: str
    source: str  # where it was loaded from, for messages and logs


def canonical_bytes(document: Mapping[str, Any]) -> bytes:
    """The RFC 8785 (JCS) serialization of a document, without its ``sha256`` field."""
    body = {k: v for k, v in document.items() if k != "sha256"}
    try:
        return rfc8785.dumps(body)
    except rfc8785.CanonicalizationError as exc:
        raise CoefficientError("$", f"cannot canonicalize: {exc}") from exc


def seal(document: Mapping[str, Any]) -> dict[str, Any]:
    """Return a copy of ``document`` with its ``sha256`` computed (for writers in design/)."""
    sealed = {k: v for k, v in document.items() if k != "sha256"}
    sealed["sha256"] = hashlib.sha256(canonical_bytes(sealed)).hexdigest()
    return sealed


def dump_coefficients(document: Mapping[str, Any], path: str | Path) -> str:
    """Seal, validate (without a DBC) and write ``document``; return its sha256."""
    _reject_non_finite(document, "$")
    sealed = seal(document)
    parse_coefficients(sealed, db=None, source=str(path))
    Path(path).write_text(_readable_json(sealed) + "\n", encoding="utf-8")
    return sealed["sha256"]


def _readable_json(document: Mapping[str, Any]) -> str:
    """Indented JSON with each innermost list of numbers (a vector, a matrix row) on one line."""
    text = json.dumps(document, indent=2, ensure_ascii=False, allow_nan=False)
    return re.sub(
        r"\[\s*((?:-?[0-9.eE+-]+\s*,\s*)*-?[0-9.eE+-]+)\s*\]",
        lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]",
        text,
    )


def load_coefficients(path: str | Path, db=None) -> CoefficientSet:
    """Read, verify and validate a coefficient file.

    ``db`` is a cantools database; when given, every binding must name a signal it holds and
    the limits and setpoints must lie inside the signals' encodable ranges.
    """
    try:
        document = read_strict_json(path)
    except StrictJsonError as exc:
        raise CoefficientError("$", str(exc)) from exc
    return parse_coefficients(document, db=db, source=str(path))


def parse_coefficients(document: Any, db=None, source: str = "<memory>") -> CoefficientSet:
    """Validate an already-parsed document (see :func:`load_coefficients`)."""
    _require_object(document, "$")
    _reject_non_finite(document, "$")
    fmt = document.get("format")
    if fmt != FORMAT_V1:
        raise CoefficientError("$.format", f"unknown format {fmt!r}; this runtime reads {FORMAT_V1!r}")
    _exact_fields(document, _TOP_FIELDS, "$")

    digest = document["sha256"]
    if not isinstance(digest, str):
        raise CoefficientError("$.sha256", "must be a hex string")
    actual = hashlib.sha256(canonical_bytes(document)).hexdigest()
    if digest != actual:
        raise CoefficientError(
            "$.sha256", f"hash mismatch: file says {digest[:12]}..., content hashes to {actual[:12]}..."
        )

    kind = document["kind"]
    if kind not in KINDS:
        raise CoefficientError("$.kind", f"unknown kind {kind!r}; known: {', '.join(KINDS)}")
    ts = _number(document["Ts"], "$.Ts")
    if ts <= 0:
        raise CoefficientError("$.Ts", f"sample period must be > 0 s, got {ts!r}")
    if not TS_MIN <= ts <= TS_MAX:
        raise CoefficientError("$.Ts", f"sample period {ts!r} s outside the supported [{TS_MIN}, {TS_MAX}] s")

    bindings = document["bindings"]
    _require_object(bindings, "$.bindings")
    _exact_fields(bindings, _BINDING_FIELDS, "$.bindings")
    inputs = _bindings(bindings["inputs"], "$.bindings.inputs")
    outputs = _bindings(bindings["outputs"], "$.bindings.outputs")
    p, m = len(inputs), len(outputs)
    if m == 0:
        raise CoefficientError("$.bindings.outputs", "a controller needs at least one output")
    _unique([b.signal for b in outputs], "$.bindings.outputs", "signal")
    _unique([b.name for b in inputs + outputs], "$.bindings", "name")

    ctrl = document["controller"]
    _require_object(ctrl, "$.controller")
    _exact_fields(ctrl, _CONTROLLER_FIELDS, "$.controller")
    n = len(ctrl["A"]) if isinstance(ctrl["A"], list) else -1
    A = _matrix(ctrl["A"], n, n, "$.controller.A")
    B = _matrix(ctrl["B"], n, p, "$.controller.B")
    C = _matrix(ctrl["C"], m, n, "$.controller.C")
    D = _matrix(ctrl["D"], m, p, "$.controller.D")
    Kaw = _matrix(ctrl["Kaw"], n, m, "$.controller.Kaw")
    declared_stable = ctrl["declared_stable"]
    if not isinstance(declared_stable, bool):
        raise CoefficientError("$.controller.declared_stable", "must be true or false")
    if n:
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if declared_stable and rho >= _SCHUR_MARGIN:
            raise CoefficientError(
                "$.controller.A", f"declared stable but its spectral radius is {rho:.6g} (>= 1)"
            )
        with np.errstate(over="ignore", invalid="ignore"):
            a_aw = A - Kaw @ C
        if not np.all(np.isfinite(a_aw)):
            raise CoefficientError("$.controller.Kaw", "A - Kaw C overflows: coefficients out of range")
        rho_aw = float(np.max(np.abs(np.linalg.eigvals(a_aw))))
        if rho_aw >= _SCHUR_MARGIN:
            raise CoefficientError(
                "$.controller.Kaw",
                f"anti-windup dynamics A - Kaw C have spectral radius {rho_aw:.6g} (>= 1): "
                "the state would wind up while an output is clamped",
            )

    op = document["operating_point"]
    _require_object(op, "$.operating_point")
    _exact_fields(op, _OPERATING_FIELDS, "$.operating_point")
    u0 = _vector(op["u0"], m, "$.operating_point.u0")
    y0 = _vector(op["y0"], p, "$.operating_point.y0")
    setpoints = _vector(op["setpoints"], p, "$.operating_point.setpoints")

    lim = document["limits"]
    _require_object(lim, "$.limits")
    _exact_fields(lim, _LIMIT_FIELDS, "$.limits")
    u_min = _vector(lim["u_min"], m, "$.limits.u_min")
    u_max = _vector(lim["u_max"], m, "$.limits.u_max")
    du_max = _vector(lim["du_max"], m, "$.limits.du_max")
    for i in range(m):
        if not u_min[i] < u_max[i]:
            raise CoefficientError(f"$.limits.u_min[{i}]", f"u_min {u_min[i]!r} must be < u_max {u_max[i]!r}")
        if not du_max[i] > 0:
            raise CoefficientError(f"$.limits.du_max[{i}]", f"rate limit must be > 0 per sample, got {du_max[i]!r}")
        if not u_min[i] <= u0[i] <= u_max[i]:
            raise CoefficientError(
                f"$.operating_point.u0[{i}]", f"{u0[i]!r} lies outside [u_min, u_max] = [{u_min[i]!r}, {u_max[i]!r}]"
            )

    meta = document["metadata"]
    _require_object(meta, "$.metadata")
    _exact_fields(meta, _METADATA_FIELDS, "$.metadata")
    for key in ("plant", "method", "created", "tool_version"):
        if not isinstance(meta[key], str) or not meta[key]:
            raise CoefficientError(f"$.metadata.{key}", "must be a non-empty string")
    _require_object(meta["design"], "$.metadata.design")

    if db is not None:
        _check_against_dbc(db, inputs, "$.bindings.inputs", setpoints, "$.operating_point.setpoints")
        _check_against_dbc(db, outputs, "$.bindings.outputs", None, None)
        _check_directions(db, inputs, outputs)
        _check_limits_against_dbc(db, outputs, u_min, u_max)

    return CoefficientSet(
        kind=kind,
        Ts=ts,
        controller=LtiController(
            A=_frozen(A), B=_frozen(B), C=_frozen(C), D=_frozen(D), Kaw=_frozen(Kaw),
            declared_stable=declared_stable,
        ),
        u0=_frozen(u0), y0=_frozen(y0), setpoints=_frozen(setpoints),
        u_min=_frozen(u_min), u_max=_frozen(u_max), du_max=_frozen(du_max),
        inputs=inputs, outputs=outputs,
        metadata=_deep_freeze(meta),
        sha256=digest,
        source=source,
    )


# --- field helpers -------------------------------------------------------------------------


def _reject_non_finite(value: Any, path: str) -> None:
    """Reject NaN/inf, integers beyond float range and non-string keys, naming the path."""
    if isinstance(value, float) and not math.isfinite(value):
        raise CoefficientError(path, f"non-finite number {value!r}")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > _SAFE_INTEGER:
        raise CoefficientError(path, "integer beyond +/-2^53 (not exactly representable, cannot be hashed)")
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                # JSON keys are strings; a non-string key would hash differently once written.
                raise CoefficientError(f"{path}.{key}", f"object keys must be strings, got {type(key).__name__}")
            _reject_non_finite(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _reject_non_finite(item, f"{path}[{i}]")


def _require_object(value: Any, path: str) -> None:
    if not isinstance(value, dict):
        raise CoefficientError(path, f"must be an object, got {type(value).__name__}")


def _exact_fields(obj: Mapping[str, Any], expected: tuple[str, ...], path: str) -> None:
    for key in expected:
        if key not in obj:
            raise CoefficientError(f"{path}.{key}", "missing field")
    for key in obj:
        if key not in expected:
            raise CoefficientError(f"{path}.{key}", "unknown field")


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CoefficientError(path, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise CoefficientError(path, f"non-finite number {value!r}")
    return float(value)


def _vector(value: Any, size: int, path: str) -> np.ndarray:
    if not isinstance(value, list):
        raise CoefficientError(path, f"must be a list of {size} numbers")
    if len(value) != size:
        raise CoefficientError(path, f"expected {size} entries, got {len(value)}")
    return np.array([_number(v, f"{path}[{i}]") for i, v in enumerate(value)], dtype=float)


def _matrix(value: Any, rows: int, cols: int, path: str) -> np.ndarray:
    if rows < 0 or not isinstance(value, list):
        raise CoefficientError(path, "must be a list of rows (a list of lists of numbers)")
    if len(value) != rows:
        raise CoefficientError(path, f"expected {rows} rows, got {len(value)}")
    out = np.zeros((rows, cols))
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise CoefficientError(f"{path}[{i}]", "must be a list of numbers")
        if len(row) != cols:
            raise CoefficientError(f"{path}[{i}]", f"expected {cols} columns, got {len(row)}")
        for j, v in enumerate(row):
            out[i, j] = _number(v, f"{path}[{i}][{j}]")
    return out


def _bindings(value: Any, path: str) -> tuple[Binding, ...]:
    if not isinstance(value, list):
        raise CoefficientError(path, "must be a list of {name, signal} objects")
    out = []
    for i, entry in enumerate(value):
        epath = f"{path}[{i}]"
        _require_object(entry, epath)
        _exact_fields(entry, _BINDING_ENTRY_FIELDS, epath)
        name, signal = entry["name"], entry["signal"]
        if not isinstance(name, str) or not name:
            raise CoefficientError(f"{epath}.name", "must be a non-empty string")
        if not isinstance(signal, str) or signal.count(".") != 1 or signal.startswith(".") or signal.endswith("."):
            raise CoefficientError(f"{epath}.signal", f"must be 'Message.Signal', got {signal!r}")
        out.append(Binding(name=name, signal=signal))
    return tuple(out)


def _unique(values: list[str], path: str, what: str) -> None:
    seen = set()
    for i, v in enumerate(values):
        if v in seen:
            raise CoefficientError(f"{path}[{i}].{what}" if what == "signal" else path, f"duplicate {what} {v!r}")
        seen.add(v)


def _dbc_signal(db, binding: Binding, path: str):
    try:
        message = db.get_message_by_name(binding.message)
    except KeyError:
        raise CoefficientError(f"{path}.signal", f"the DBC has no message {binding.message!r}") from None
    try:
        return message.get_signal_by_name(binding.signal_name)
    except KeyError:
        raise CoefficientError(
            f"{path}.signal", f"the DBC message {binding.message!r} has no signal {binding.signal_name!r}"
        ) from None


def _check_against_dbc(db, bindings, path, setpoints, sp_path) -> None:
    for i, binding in enumerate(bindings):
        signal = _dbc_signal(db, binding, f"{path}[{i}]")
        if setpoints is not None and not _in_range(signal, setpoints[i]):
            raise CoefficientError(
                f"{sp_path}[{i}]",
                f"setpoint {setpoints[i]!r} is outside {binding.signal}'s range [{signal.minimum}, {signal.maximum}]",
            )


def _check_directions(db, inputs, outputs) -> None:
    for i, binding in enumerate(inputs):
        path = f"$.bindings.inputs[{i}].signal"
        message = db.get_message_by_name(binding.message)
        if binding.signal_name in E2E_SIGNALS:
            raise CoefficientError(path, f"{binding.signal} is an integrity field, not a measurement")
        if RUNTIME_NODE in message.senders:
            raise CoefficientError(path, f"{binding.message} is sent by the runtime itself; an input must come from another node")
        if e2e_data_id(message) is None:
            raise CoefficientError(path, f"{binding.message} is not E2E protected; inputs need integrity checks")
    bound: dict[str, set[str]] = {}
    for i, binding in enumerate(outputs):
        path = f"$.bindings.outputs[{i}].signal"
        message = db.get_message_by_name(binding.message)
        if binding.signal_name in E2E_SIGNALS:
            raise CoefficientError(path, f"{binding.signal} is an integrity field, not a command")
        if binding.message in RESERVED_OUTPUT_MESSAGES:
            raise CoefficientError(path, f"{binding.message} is the runtime's own status frame, not an actuator")
        if RUNTIME_NODE not in message.senders:
            raise CoefficientError(path, f"{binding.message} is not sent by the {RUNTIME_NODE} node (DBC senders {message.senders})")
        if e2e_data_id(message) is None:
            raise CoefficientError(path, f"{binding.message} is not E2E protected; actuator frames need integrity checks")
        bound.setdefault(binding.message, set()).add(binding.signal_name)
    for name, signals in bound.items():
        message = db.get_message_by_name(name)
        missing = sorted(s.name for s in message.signals if s.name not in E2E_SIGNALS and s.name not in signals)
        if missing:
            raise CoefficientError("$.bindings.outputs", f"{name} has unbound signals {missing}: every command in a frame must be bound")


def _check_limits_against_dbc(db, outputs, u_min, u_max) -> None:
    for i, binding in enumerate(outputs):
        signal = _dbc_signal(db, binding, f"$.bindings.outputs[{i}]")
        for name, value in (("u_min", u_min[i]), ("u_max", u_max[i])):
            if not _in_range(signal, value):
                raise CoefficientError(
                    f"$.limits.{name}[{i}]",
                    f"{value!r} is outside {binding.signal}'s encodable range [{signal.minimum}, {signal.maximum}]",
                )


def _in_range(signal, value: float) -> bool:
    lo = -math.inf if signal.minimum is None else signal.minimum
    hi = math.inf if signal.maximum is None else signal.maximum
    return lo <= value <= hi


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def _deep_freeze(value: Any) -> Any:
    from types import MappingProxyType

    if isinstance(value, dict):
        return MappingProxyType({k: _deep_freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_deep_freeze(v) for v in value)
    return value
