"""Coefficient file schema, versions 1 and 2: the one contract between design/ and runtime/.

Format ``fieldloop.coeffs/1`` holds kind ``lti`` only; ``fieldloop.coeffs/2`` holds ``lti``
(the same fields) or ``laguerre_mpc`` (below). Both are read; a ``/1`` file stays valid.

A coefficient file is JSON::

    {
      "format": "fieldloop.coeffs/1",        or "fieldloop.coeffs/2"
      "kind": "lti",                          or "laguerre_mpc" (format 2 only)
      "Ts": 6.0,                              sample period, s
      "controller": {                         discrete state space, deviation variables
        "A": [[...]], "B": [[...]],           x(k+1) = A x(k) + B e(k) + Kaw (u_applied - u_raw)
        "C": [[...]], "D": [[...]],           u_raw(k) = u0 + C x(k) + D e(k)
        "Kaw": [[...]],                       anti-windup (back-calculation) gain, n x m
        "declared_stable": false              true: the loader demands spectral radius(A) < 1;
                                              false: at most 1 (integrators); "marginal, accepted
                                              as is": anything, loaded only by explicit override
      },
      "operating_point": {"u0": [...], "y0": [...], "setpoints": [...]},
      "limits": {"u_min": [...], "u_max": [...], "du_max": [...]},   du_max per sample
      "bindings": {
        "inputs":  [{"name": "drum_level", "signal": "BoilerSensors.DrumLevel"}, ...],
        "outputs": [{"name": "feedwater_flow", "signal": "BoilerActuators.FeedwaterFlow"}, ...]
      },
      "metadata": {"plant": ..., "method": ..., "design": {...}, "created": ISO 8601,
                   "tool_version": ...},
      "signature": {"alg": "Ed25519", "key_id": ..., "value": base64},   optional (below)
      "design_plant": {"A", "B", "C", "D",    optional, kind lti: the discrete plant of the
                       "max_spectral_radius", design and the bounds the loader checks the
                       "max_gain"},           closed loop against (below)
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

Canonical serialization (for ``sha256``): the parsed JSON object without ``sha256`` and
``signature`` in the JSON Canonicalization Scheme, RFC 8785 (sorted keys, no whitespace,
ECMAScript number formatting, UTF-8), so any language with a JCS implementation can seal and
verify a file; ``6`` and ``6.0`` hash alike. Integers beyond +/-(2^53 - 1) are not representable
and are refused.

Signature (optional; protocol/signing.py): an Ed25519 signature over exactly the bytes the
``sha256`` covers, by the key whose id (16 hex digits of the SHA-256 of the raw public key) is
``key_id``. The schema checks its shape always; a loader given trusted keys verifies it right
after the hash, before the expensive checks, and records the key in ``signed_by``.

Design plant (optional, kind ``lti``): ``xp(k+1) = A xp + B du``, ``dy = C xp + D du``, the
plant at ``Ts`` in deviation variables about the operating point, ``du`` in the output
bindings' units, ``dy`` in the input bindings' (A np x np, B np x m, C p x np, D p x m, at most
:data:`MAX_STATES` states). The loader closes the loop (``e = -dy``; :mod:`protocol.closed_loop`)
and refuses, naming ``$.controller``, a controller whose closed loop has a spectral radius not
below ``max_spectral_radius`` (in (0, 1)) or whose peak gain over the fixed frequency grid
exceeds ``max_gain``. Design tools write both bounds with headroom over what they achieved.

Bounds (a hostile file fails fast, naming the field): at most :data:`MAX_FILE_BYTES`, checked
before the file is read; nesting at most ``MAX_JSON_DEPTH`` deep, checked before anything
recurses; at most :data:`MAX_STATES` states and :data:`MAX_LOOPS` inputs and outputs, checked
from list lengths before the document is walked, hashed or turned into arrays.

Bindings follow the DBC's directions: an input is an application signal of an E2E-protected
message that the runtime does not send (and not an operator command); an output is an
application signal of an E2E-protected message sent by the ``Runtime`` node (not its status,
acknowledgement, SYNC or heartbeat frames). A controller may own only some of a frame's
commands: the runtime's supervisor drives every loop from exactly one source and fills the
frame from all of them (docs/supervisor.md), and refuses to run a loop that has no source.

Kind ``laguerre_mpc`` (a Laguerre-function MPC; docs/mpc.md). With ``m``
outputs (manipulated variables), ``q`` inputs (controlled measurements), ``n`` plant states
in the augmented model (``na = n + q``) and ``n_eta = sum N_j``::

    "controller": {
      "A": na x na, "B": na x m, "C": q x na,   augmented model, state [dx(k); y(k)], input du(k):
                                                A = [[An, 0], [Cn An, I]], B = [Bn; Cn Bn], C = [0, I]
      "Kf": na x q,                             estimator: xa(k|k) = xa(k|k-1) + Kf (y - C xa(k|k-1)),
                                                xa(k+1|k) = A xa(k|k) + B (u_applied - u(k-1))
      "laguerre": {"a": [m], "N": [m]},         one network per output, 0 <= a < 1, 1 <= N <= 64
      "Np": samples,                            prediction horizon (a record: Omega and Psi hold it)
      "Omega": n_eta x n_eta, "Psi": n_eta x na, cost eta' Omega eta + 2 eta' Psi (xa - [0; r])
      "K": m x na,                              unconstrained first move du = -K (xa - [0; r]) = L0 eta
      "instants": [0, ...],                     future samples at which the limits are imposed
      "M_du": (len(instants) m) x n_eta,        row t_index * m + j: du_j(k+t) = M_du[row] eta
      "M_u":  (len(instants) m) x n_eta,        u_j(k+t) = u_j(k-1) + M_u[row] eta
      "output_constraints": {                   optional: soft bands on measured outputs
        "outputs": [names],                     input binding names (a band output need not be tracked:
                                                its q_weight may be 0, its setpoint is then unused)
        "y_min": [nb], "y_max": [nb],           the bands, absolute, in the signals' units
        "weight": [nb],                         exact-penalty weight: QP cost per signal unit of violation
        "instants": [1, ...],                   samples ahead (1..Np) at which the bands are imposed
        "M_y": (len(instants) nb) x n_eta,      row t_index * nb + b: C_b Phi(t)' (the moves' effect)
        "P_y": (len(instants) nb) x na          C_b A^t (the estimate's free response)
      }
    }

Sign conventions: ``y`` and ``r`` in the input bindings' units (absolute: the output block of
the augmented state integrates, so no operating point enters the prediction); ``u`` in the
output bindings' units, absolute, ``u(k) = u(k-1) + du(k)`` with ``u(k-1)`` the applied input.
Per sample the runtime solves ``min 1/2 eta' Omega eta + eta' Psi (xa - [0; r])`` subject to
``-du_max <= M_du eta <= du_max`` and ``u_min - u(k-1) <= M_u eta <= u_max - u(k-1)`` and
applies the first move. With ``output_constraints``, each band row adds the soft constraint
``y_min - y0 - P_y xa <= M_y eta <= y_max - y0 - P_y xa`` (``xa`` with its output block relative
to ``y0``), with a slack costing ``weight`` per signal unit: a band that a disturbance makes
infeasible is violated as little as the weight buys, never a refused QP.
The loader recomputes what is redundant and rejects disagreement:
``M_du`` and ``M_u`` from ``laguerre`` and ``instants``, ``M_y`` and ``P_y`` from ``A``, ``B``,
``laguerre`` and the band instants (by Markov parameters, not the design's state recursion),
``K = L0 Omega^-1 Psi``; it requires
``Omega`` symmetric positive definite (condition number <= 1e12), ``C = [0, I]`` and the
augmented block structure of ``A``, a Schur stable unconstrained loop ``A - B K`` and a Schur
stable estimator ``A (I - Kf C)``. ``u0`` is the output before a first input was applied.

:func:`load_coefficients` is the only way in: it returns a frozen :class:`CoefficientSet` or
raises :class:`CoefficientError` naming the JSON path and the reason.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Protocol

import numpy as np
import rfc8785

from protocol.closed_loop import DesignPlant, error_form_loop, peak_gain, spectral_radius
from protocol.database import E2E_SIGNALS, e2e_data_id
from protocol.errors import ConfigurationError
from protocol.strict_json import MAX_JSON_DEPTH, StrictJsonError, parse_strict_json, read_bounded

FORMAT_V1 = "fieldloop.coeffs/1"
FORMAT_V2 = "fieldloop.coeffs/2"
FORMATS = (FORMAT_V1, FORMAT_V2)
KINDS = ("lti", "laguerre_mpc")
KINDS_BY_FORMAT = {FORMAT_V1: ("lti",), FORMAT_V2: KINDS}
_TOP_FIELDS = (
    "format", "kind", "Ts", "controller", "operating_point", "limits", "bindings", "metadata",
    "sha256",
)
_OPTIONAL_TOP_FIELDS = ("signature", "design_plant")
_UNHASHED_FIELDS = ("sha256", "signature")  # what the canonical bytes (hash and signature) leave out
_SIGNATURE_FIELDS = ("alg", "key_id", "value")
_SIGNATURE_SHAPES = {  # field -> (pattern, what it must be); bounded, so messages and checks are too
    "alg": (re.compile(r"[A-Za-z0-9_-]{1,32}"), "an algorithm name (letters, digits, '_' or '-', at most 32)"),
    "key_id": (re.compile(r"[0-9a-f]{16}"), "16 lowercase hex digits (the signing key's id)"),
    "value": (re.compile(r"[A-Za-z0-9+/]{1,128}={0,2}"), "base64 text of at most 130 characters"),
}
# Limits far above any real controller (the shipped examples: at most 101 KB, 74 states,
# 15 loops) and far below what makes the loader's time or memory hurt (docs/security.md).
MAX_FILE_BYTES = 4 * 1024 * 1024  # a dense 400-state controller at full precision is ~3.5 MB
MAX_STATES = 400  # rows of A (laguerre_mpc: the augmented model); a dense one loads in ~2.5 s
MAX_LOOPS = 256  # input bindings, and separately output bindings
_CONTROLLER_FIELDS = ("A", "B", "C", "D", "Kaw", "declared_stable")
_MPC_FIELDS = ("A", "B", "C", "Kf", "laguerre", "Np", "Omega", "Psi", "K", "instants", "M_du", "M_u")
_LAGUERRE_FIELDS = ("a", "N")
_BAND_FIELDS = ("outputs", "y_min", "y_max", "weight", "instants", "M_y", "P_y")
# Bounds on the band block, checked before any array is built: the recomputation costs
# about (last instant) x na^2 x (band outputs) flops, under a second at these limits.
BAND_OUTPUTS_MAX = 16
BAND_INSTANTS_MAX = 64
BAND_HORIZON_MAX = 1000  # samples ahead
BAND_WEIGHT_MAX = 1e15
LAGUERRE_N_MAX = 64
MPC_NP_MAX = 10_000
OMEGA_COND_MAX = 1e12
_REDUNDANT_RTOL = 1e-6  # recomputed K, M_du, M_u against the file's, relative to the largest entry
_OPERATING_FIELDS = ("u0", "y0", "setpoints")
_LIMIT_FIELDS = ("u_min", "u_max", "du_max")
_BINDING_FIELDS = ("inputs", "outputs")
_BINDING_ENTRY_FIELDS = ("name", "signal")
_METADATA_FIELDS = ("plant", "method", "design", "created", "tool_version")
_DESIGN_PLANT_FIELDS = ("A", "B", "C", "D", "max_spectral_radius", "max_gain")
_SCHUR_MARGIN = 1.0 - 1e-12
_INTEGRATOR_MARGIN = 1.0 + 1e-9  # an integrator's pole at z = 1, give or take rounding
MARGINAL = "marginal, accepted as is"  # declared_stable value for a controller loaded by override
TS_MIN, TS_MAX = 1e-4, 86400.0  # s: 10 kHz to one sample a day
RUNTIME_NODE = "Runtime"
RESERVED_OUTPUT_MESSAGES = ("RuntimeStatus", "Heartbeat_Runtime", "CommandAck", "Sync")
COMMAND_MESSAGES = ("RuntimeCommand",)
_SAFE_INTEGER = 2**53 - 1  # RFC 8785 (ECMAScript Number.MAX_SAFE_INTEGER)


class MarginalControllerWarning(UserWarning):
    """A controller declared "marginal, accepted as is" was loaded by explicit override."""


class CoefficientError(ConfigurationError):
    """A coefficient file was rejected; ``field`` (also ``path``) is the JSON path of the offending field."""

    @property
    def path(self) -> str:
        """The JSON path, ``field`` under its historical name."""
        return self.field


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
    declared_stable: bool | str  # True, False, or MARGINAL (loaded by override)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True)
class OutputBands:
    """Soft bands on measured outputs (``output_constraints``, module docstring). ``outputs``
    index the input bindings; rows of ``M_y`` and ``P_y`` are instant-major,
    ``t_index * len(outputs) + b``; ``y_min``, ``y_max`` absolute, signal units; ``weight``
    QP cost per signal unit of violation."""

    outputs: tuple[int, ...]
    names: tuple[str, ...]
    y_min: np.ndarray
    y_max: np.ndarray
    weight: np.ndarray
    instants: tuple[int, ...]
    M_y: np.ndarray
    P_y: np.ndarray

    @property
    def n_rows(self) -> int:
        return self.M_y.shape[0]


@dataclass(frozen=True)
class LaguerreMpcController:
    """Laguerre-function MPC with its estimator (module docstring, kind ``laguerre_mpc``)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Kf: np.ndarray
    a: tuple[float, ...]
    N: tuple[int, ...]
    Np: int
    Omega: np.ndarray
    Psi: np.ndarray
    K: np.ndarray
    instants: tuple[int, ...]
    M_du: np.ndarray
    M_u: np.ndarray
    bands: OutputBands | None = None  # output_constraints; None: inputs and rates only

    @property
    def n_states(self) -> int:
        """Augmented states ``na = n + q``."""
        return self.A.shape[0]

    @property
    def n_plant_states(self) -> int:
        return self.A.shape[0] - self.C.shape[0]

    @property
    def n_eta(self) -> int:
        return self.Omega.shape[0]


@dataclass(frozen=True)
class CoefficientSet:
    """A validated coefficient file. Arrays are read-only."""

    kind: str
    Ts: float
    controller: LtiController | LaguerreMpcController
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
    signed_by: str | None = None  # id of the trusted key whose signature was verified; None: not checked
    design_plant: DesignPlant | None = None  # the plant the closed loop was checked with at load


@dataclass(frozen=True)
class Signature:
    """A file's ``signature`` object as written: checked for shape, not yet verified."""

    alg: str
    key_id: str
    value: str


class SignatureVerifier(Protocol):
    """What the loader asks of trusted keys (:class:`protocol.signing.TrustedKeys`)."""

    def verify(self, document: Mapping[str, Any]) -> str:
        """The id of the trusted key that signed ``document``; raise a CoefficientError otherwise."""
        ...


def canonical_bytes(document: Mapping[str, Any]) -> bytes:
    """The RFC 8785 (JCS) serialization of a document without its ``sha256`` and ``signature``
    fields: the bytes the hash and the signature both cover."""
    body = {k: v for k, v in document.items() if k not in _UNHASHED_FIELDS}
    try:
        return rfc8785.dumps(body)
    except rfc8785.CanonicalizationError as exc:
        raise CoefficientError("$", f"cannot canonicalize: {exc}") from exc


def seal(document: Mapping[str, Any]) -> dict[str, Any]:
    """Return a copy of ``document`` with its ``sha256`` computed (for writers in design/). A
    signature is kept: it stays valid exactly when the content it covers is unchanged."""
    sealed = {k: v for k, v in document.items() if k != "sha256"}
    sealed["sha256"] = hashlib.sha256(canonical_bytes(sealed)).hexdigest()
    return sealed


def dump_coefficients(document: Mapping[str, Any], path: str | Path, accept_marginal: bool = False) -> str:
    """Seal, validate (without a DBC) and write ``document``; return its sha256. Nothing is
    written that the loader would refuse (with the same override, for a marginal controller)."""
    _reject_non_finite(document, "$")
    sealed = seal(document)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MarginalControllerWarning)  # the writer asked for it
        parse_coefficients(sealed, db=None, source=str(path), accept_marginal=accept_marginal)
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


def load_coefficients(path: str | Path, db=None, accept_marginal: bool = False,
                      trusted: SignatureVerifier | None = None) -> CoefficientSet:
    """Read, verify and validate a coefficient file.

    ``db`` is a cantools database; when given, every binding must name a signal it holds and
    the limits and setpoints must lie inside the signals' encodable ranges.
    ``accept_marginal``: the explicit override for a controller declared
    ``"marginal, accepted as is"`` (loaded with a :class:`MarginalControllerWarning`).
    ``trusted`` (a :class:`protocol.signing.TrustedKeys`): when given, the file must carry a
    valid signature by one of those keys.
    """
    return parse_coefficients(read_coefficient_document(path), db=db, source=str(path),
                              accept_marginal=accept_marginal, trusted=trusted)


def read_coefficient_document(path: str | Path) -> Any:
    """The JSON document of a coefficient file, not yet validated: at most
    :data:`MAX_FILE_BYTES` (refused before it is read) of strict JSON."""
    try:
        return parse_strict_json(read_bounded(path, MAX_FILE_BYTES))
    except StrictJsonError as exc:
        raise CoefficientError("$", str(exc)) from exc


def parse_coefficient_bytes(data: bytes, db=None, source: str = "<bytes>",
                            trusted: SignatureVerifier | None = None) -> CoefficientSet:
    """A coefficient file received as bytes (e.g. a deployment over Zenoh), with the limits of
    a file on disk; no marginal override (never for a file that arrives over the network)."""
    if len(data) > MAX_FILE_BYTES:
        raise CoefficientError("$", f"{len(data)} bytes: larger than {MAX_FILE_BYTES} bytes")
    try:
        document = parse_strict_json(bytes(data))
    except StrictJsonError as exc:
        raise CoefficientError("$", str(exc)) from exc
    return parse_coefficients(document, db=db, source=source, trusted=trusted)


def check_seal(document: Mapping[str, Any]) -> str:
    """The document's ``sha256``, refused unless it is the hash of its canonical bytes."""
    digest = document.get("sha256")
    if digest is None:
        raise CoefficientError("$.sha256", "missing field")
    if not isinstance(digest, str):
        raise CoefficientError("$.sha256", "must be a hex string")
    actual = hashlib.sha256(canonical_bytes(document)).hexdigest()
    if digest != actual:
        raise CoefficientError(
            "$.sha256", f"hash mismatch: file says {digest[:12]}..., content hashes to {actual[:12]}..."
        )
    return digest


def document_signature(document: Mapping[str, Any]) -> Signature | None:
    """The document's ``signature`` object, its shape strictly checked; None when unsigned."""
    if "signature" not in document:
        return None
    signature = document["signature"]
    _require_object(signature, "$.signature")
    _exact_fields(signature, _SIGNATURE_FIELDS, "$.signature")
    for name, (pattern, what) in _SIGNATURE_SHAPES.items():
        value = signature[name]
        if not isinstance(value, str) or not pattern.fullmatch(value):
            raise CoefficientError(f"$.signature.{name}", f"must be {what}")
    return Signature(alg=signature["alg"], key_id=signature["key_id"], value=signature["value"])


def parse_coefficients(document: Any, db=None, source: str = "<memory>", accept_marginal: bool = False,
                       trusted: SignatureVerifier | None = None) -> CoefficientSet:
    """Validate an already-parsed document (see :func:`load_coefficients`); with ``trusted``,
    its signature is verified after the hash and before the expensive checks."""
    _require_object(document, "$")
    _check_sizes(document)
    _reject_non_finite(document, "$")
    fmt = document.get("format")
    if not isinstance(fmt, str) or fmt not in FORMATS:
        raise CoefficientError("$.format", f"unknown format {fmt!r}; this runtime reads {' and '.join(map(repr, FORMATS))}")
    _exact_fields(document, _TOP_FIELDS, "$", optional=_OPTIONAL_TOP_FIELDS)
    document_signature(document)  # its shape, even when it is not verified
    digest = check_seal(document)
    signed_by = None if trusted is None else trusted.verify(document)

    kind = document["kind"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise CoefficientError("$.kind", f"unknown kind {kind!r}; known: {', '.join(KINDS)}")
    if kind not in KINDS_BY_FORMAT[fmt]:
        raise CoefficientError("$.kind", f"kind {kind!r} needs format {FORMAT_V2!r}, the file says {fmt!r}")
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
    controller = (_lti_controller(ctrl, p, m, accept_marginal, source) if kind == "lti"
                  else _mpc_controller(ctrl, p, m, tuple(b.name for b in inputs)))
    design_plant = None
    if "design_plant" in document:
        if kind != "lti":
            raise CoefficientError("$.design_plant", f"kind {kind!r} carries its prediction model in its controller; "
                                                     "only kind 'lti' takes a design plant")
        design_plant = _design_plant(document["design_plant"], controller, p, m)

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
        controller=controller,
        u0=_frozen(u0), y0=_frozen(y0), setpoints=_frozen(setpoints),
        u_min=_frozen(u_min), u_max=_frozen(u_max), du_max=_frozen(du_max),
        inputs=inputs, outputs=outputs,
        metadata=_deep_freeze(meta),
        sha256=digest,
        source=source,
        signed_by=signed_by,
        design_plant=design_plant,
    )


def _check_sizes(document: Mapping[str, Any]) -> None:
    """Refuse more states or loops than the limits from list lengths alone, before anything
    walks, hashes or converts the document (its shape is checked later, field by field)."""
    bindings = document.get("bindings")
    if isinstance(bindings, dict):
        for side in _BINDING_FIELDS:
            entries = bindings.get(side)
            if isinstance(entries, list) and len(entries) > MAX_LOOPS:
                raise CoefficientError(f"$.bindings.{side}",
                                       f"{len(entries)} {side}, more than the {MAX_LOOPS} a controller may have")
    for field in ("controller", "design_plant"):
        block = document.get(field)
        if isinstance(block, dict) and isinstance(block.get("A"), list) and len(block["A"]) > MAX_STATES:
            raise CoefficientError(f"$.{field}.A", f"{len(block['A'])} states, more than the {MAX_STATES} "
                                                   f"a {'controller' if field == 'controller' else 'design plant'} may have")


# --- controller kinds ----------------------------------------------------------------------


def _lti_controller(ctrl: Mapping[str, Any], p: int, m: int, accept_marginal: bool = False,
                    source: str = "<memory>") -> LtiController:
    """Kind ``lti``: p inputs (errors), m outputs."""
    _exact_fields(ctrl, _CONTROLLER_FIELDS, "$.controller")
    n = len(ctrl["A"]) if isinstance(ctrl["A"], list) else -1
    A = _matrix(ctrl["A"], n, n, "$.controller.A")
    B = _matrix(ctrl["B"], n, p, "$.controller.B")
    C = _matrix(ctrl["C"], m, n, "$.controller.C")
    D = _matrix(ctrl["D"], m, p, "$.controller.D")
    Kaw = _matrix(ctrl["Kaw"], n, m, "$.controller.Kaw")
    declared_stable = ctrl["declared_stable"]
    if not (isinstance(declared_stable, bool) or declared_stable == MARGINAL):
        raise CoefficientError("$.controller.declared_stable", f"must be true, false or {MARGINAL!r}")
    if declared_stable == MARGINAL and not accept_marginal:
        raise CoefficientError(
            "$.controller.declared_stable",
            f"declared {MARGINAL!r}: loading it needs the explicit override (accept_marginal, --accept-marginal)",
        )
    if n:
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if declared_stable is True and rho >= _SCHUR_MARGIN:
            raise CoefficientError(
                "$.controller.A", f"declared stable but its spectral radius is {rho:.6g} (>= 1)"
            )
        if declared_stable is False and rho > _INTEGRATOR_MARGIN:
            raise CoefficientError(
                "$.controller.A",
                f"spectral radius {rho:.6g} > 1: an unstable controller (integrators, at 1, are fine); "
                f"if that is intended, declare it {MARGINAL!r} and load it with the override",
            )
        if declared_stable == MARGINAL:
            warnings.warn(f"{source}: controller declared {MARGINAL!r} loaded by override; its spectral "
                          f"radius is {rho:.6g}", MarginalControllerWarning, stacklevel=4)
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

    return LtiController(
        A=_frozen(A), B=_frozen(B), C=_frozen(C), D=_frozen(D), Kaw=_frozen(Kaw),
        declared_stable=declared_stable,
    )



def _design_plant(value: Any, controller: LtiController, p: int, m: int) -> DesignPlant:
    """The ``design_plant`` block, and the closed-loop check it exists for: the loop of this
    controller with this plant must be stable below the declared spectral radius, and the
    controller's peak gain (:func:`protocol.closed_loop.peak_gain`) within the declared bound."""
    path = "$.design_plant"
    _require_object(value, path)
    _exact_fields(value, _DESIGN_PLANT_FIELDS, path)
    n = len(value["A"]) if isinstance(value["A"], list) else -1
    A = _matrix(value["A"], n, n, f"{path}.A")
    B = _matrix(value["B"], n, m, f"{path}.B")
    C = _matrix(value["C"], p, n, f"{path}.C")
    D = _matrix(value["D"], p, m, f"{path}.D")
    rho_max = _number(value["max_spectral_radius"], f"{path}.max_spectral_radius")
    if not 0.0 < rho_max < 1.0:
        raise CoefficientError(f"{path}.max_spectral_radius", f"must lie in (0, 1), got {rho_max!r}")
    gain_max = _number(value["max_gain"], f"{path}.max_gain")
    if not gain_max > 0.0:
        raise CoefficientError(f"{path}.max_gain", f"must be > 0, got {gain_max!r}")
    k = controller
    with np.errstate(all="ignore"):
        try:
            loop = error_form_loop((A, B, C, D), k.A, k.B, k.C, k.D)
        except np.linalg.LinAlgError:
            raise CoefficientError(f"{path}.D", "the algebraic loop I + D_controller D_plant is singular") from None
        if not np.all(np.isfinite(loop)):
            raise CoefficientError("$.controller", "the closed loop with the design plant overflows: "
                                                   "coefficients out of range")
        rho = spectral_radius(loop)
        gain = peak_gain(k.A, k.B, k.C, k.D)
    if not rho < rho_max:
        raise CoefficientError("$.controller", f"the closed loop with the design plant has spectral radius "
                                               f"{rho:.6g}, not below the declared max_spectral_radius "
                                               f"{rho_max:.6g}" + (": unstable" if rho >= 1.0 else ""))
    if not gain <= gain_max:
        raise CoefficientError("$.controller", f"peak gain {gain:.6g} exceeds the declared max_gain "
                                               f"{gain_max:.6g} (design_plant)")
    return DesignPlant(A=_frozen(A), B=_frozen(B), C=_frozen(C), D=_frozen(D),
                       max_spectral_radius=rho_max, max_gain=gain_max)


def _mpc_controller(ctrl: Mapping[str, Any], q: int, m: int, input_names: tuple[str, ...]) -> LaguerreMpcController:
    """Kind ``laguerre_mpc``: q measured inputs (controlled outputs), m outputs (moves)."""
    _exact_fields(ctrl, _MPC_FIELDS, "$.controller", optional=("output_constraints",))
    lag = ctrl["laguerre"]
    _require_object(lag, "$.controller.laguerre")
    _exact_fields(lag, _LAGUERRE_FIELDS, "$.controller.laguerre")
    a = _vector(lag["a"], m, "$.controller.laguerre.a")
    for j, value in enumerate(a):
        if not 0.0 <= value < 1.0:
            raise CoefficientError(f"$.controller.laguerre.a[{j}]", f"Laguerre pole must satisfy 0 <= a < 1, got {value!r}")
    N = _integers(lag["N"], m, "$.controller.laguerre.N", 1, LAGUERRE_N_MAX)
    Np = _integer(ctrl["Np"], "$.controller.Np", 1, MPC_NP_MAX)
    if not isinstance(ctrl["instants"], list) or not ctrl["instants"]:
        raise CoefficientError("$.controller.instants", "must be a non-empty list of sample indices")
    instants = _integers(ctrl["instants"], len(ctrl["instants"]), "$.controller.instants", 0, Np - 1)
    if instants[0] != 0:
        raise CoefficientError("$.controller.instants[0]", "must be 0: the limits must hold for the move applied now")
    for k in range(1, len(instants)):
        if instants[k] <= instants[k - 1]:
            raise CoefficientError(f"$.controller.instants[{k}]", "instants must be strictly increasing")

    na = len(ctrl["A"]) if isinstance(ctrl["A"], list) else -1
    A = _matrix(ctrl["A"], na, na, "$.controller.A")
    if na <= q:
        raise CoefficientError("$.controller.A", f"the augmented model needs more than q = {q} states (plant states plus one per measured input), got {na}")
    n_eta = sum(N)
    B = _matrix(ctrl["B"], na, m, "$.controller.B")
    C = _matrix(ctrl["C"], q, na, "$.controller.C")
    Kf = _matrix(ctrl["Kf"], na, q, "$.controller.Kf")
    Omega = _matrix(ctrl["Omega"], n_eta, n_eta, "$.controller.Omega")
    Psi = _matrix(ctrl["Psi"], n_eta, na, "$.controller.Psi")
    K = _matrix(ctrl["K"], m, na, "$.controller.K")
    rows = len(instants) * m
    M_du = _matrix(ctrl["M_du"], rows, n_eta, "$.controller.M_du")
    M_u = _matrix(ctrl["M_u"], rows, n_eta, "$.controller.M_u")

    n = na - q
    if not (np.array_equal(C[:, :n], np.zeros((q, n))) and np.array_equal(C[:, n:], np.eye(q))):
        raise CoefficientError("$.controller.C", "must be [0, I]: the last q augmented states are the measured outputs")
    if np.any(A[:n, n:]) or not np.array_equal(A[n:, n:], np.eye(q)):
        raise CoefficientError(
            "$.controller.A", "must have the augmented structure [[An, 0], [Cn An, I]] (the output block integrates)")
    _check_omega(Omega)
    _check_against(M_du, M_u, _laguerre_constraint_rows(a, N, instants))
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        first = _first_move_map(a, N)
        K_expected = first @ np.linalg.solve(Omega, Psi)
        # An output that feeds back nowhere (a zero column of K, the unit column of A: tracking
        # weight 0, only predicted for a band) is its own eigenvalue 1 of A - B K, not a loop mode.
        loop = [j for j in range(na) if j < n or np.any(K[:, j]) or not np.array_equal(A[:, j], np.eye(na)[:, j])]
        if len(loop) == n:
            raise CoefficientError("$.controller.K", "unstable: K tracks no measured output (each output's "
                                                     "integrating block keeps its eigenvalue 1)")
        a_cl = (A - B @ K)[np.ix_(loop, loop)]
        a_est = A @ (np.eye(na) - Kf @ C)
    scale = max(float(np.max(np.abs(K_expected))), 1e-300)
    if not np.all(np.isfinite(K_expected)) or float(np.max(np.abs(K - K_expected))) > _REDUNDANT_RTOL * scale:
        raise CoefficientError("$.controller.K", "disagrees with L0 Omega^-1 Psi (the unconstrained first move)")
    for name, matrix, what in (("K", a_cl, "the unconstrained closed loop A - B K"),
                               ("Kf", a_est, "the estimator's error dynamics A (I - Kf C)")):
        if not np.all(np.isfinite(matrix)):
            raise CoefficientError(f"$.controller.{name}", f"{what} overflows: coefficients out of range")
        rho = float(np.max(np.abs(np.linalg.eigvals(matrix))))
        if rho >= _SCHUR_MARGIN:
            unstable = "estimator unstable" if name == "Kf" else "unstable"
            raise CoefficientError(f"$.controller.{name}", f"{unstable}: {what} has spectral radius {rho:.6g} (>= 1)")
    bands = None
    if "output_constraints" in ctrl:
        bands = _output_bands(ctrl["output_constraints"], A, B, a, N, Np, input_names)
    return LaguerreMpcController(
        A=_frozen(A), B=_frozen(B), C=_frozen(C), Kf=_frozen(Kf), a=tuple(float(v) for v in a), N=N, Np=Np,
        Omega=_frozen(Omega), Psi=_frozen(Psi), K=_frozen(K), instants=instants,
        M_du=_frozen(M_du), M_u=_frozen(M_u), bands=bands,
    )


def _output_bands(block: Any, A: np.ndarray, B: np.ndarray, a: np.ndarray, N: tuple[int, ...], Np: int,
                  input_names: tuple[str, ...]) -> OutputBands:
    """The ``output_constraints`` block: sizes bounded first, then the rows recomputed."""
    path = "$.controller.output_constraints"
    _require_object(block, path)
    _exact_fields(block, _BAND_FIELDS, path)
    names = block["outputs"]
    if not isinstance(names, list) or not 1 <= len(names) <= BAND_OUTPUTS_MAX:
        raise CoefficientError(f"{path}.outputs", f"must be a list of 1..{BAND_OUTPUTS_MAX} input binding names")
    outputs = []
    for i, name in enumerate(names):
        if not isinstance(name, str) or name not in input_names:
            raise CoefficientError(f"{path}.outputs[{i}]", f"{name!r} is not an input binding of this controller")
        if input_names.index(name) in outputs:
            raise CoefficientError(f"{path}.outputs[{i}]", f"{name!r} named twice")
        outputs.append(input_names.index(name))
    nb = len(outputs)
    raw = block["instants"]
    if not isinstance(raw, list) or not 1 <= len(raw) <= BAND_INSTANTS_MAX:
        raise CoefficientError(f"{path}.instants", f"must be a list of 1..{BAND_INSTANTS_MAX} sample indices")
    instants = _integers(raw, len(raw), f"{path}.instants", 1, min(Np, BAND_HORIZON_MAX))
    for k in range(1, len(instants)):
        if instants[k] <= instants[k - 1]:
            raise CoefficientError(f"{path}.instants[{k}]", "instants must be strictly increasing")
    y_min = _vector(block["y_min"], nb, f"{path}.y_min")
    y_max = _vector(block["y_max"], nb, f"{path}.y_max")
    weight = _vector(block["weight"], nb, f"{path}.weight")
    for b in range(nb):
        if not y_min[b] < y_max[b]:
            raise CoefficientError(f"{path}.y_min[{b}]", f"y_min {y_min[b]!r} must be < y_max {y_max[b]!r}")
        if not 0.0 < weight[b] <= BAND_WEIGHT_MAX:
            raise CoefficientError(f"{path}.weight[{b}]", f"must lie in (0, {BAND_WEIGHT_MAX:g}], got {weight[b]!r}")
    rows, na, n_eta = len(instants) * nb, A.shape[0], sum(N)
    M_y = _matrix(block["M_y"], rows, n_eta, f"{path}.M_y")
    P_y = _matrix(block["P_y"], rows, na, f"{path}.P_y")
    want_M, want_P = _band_rows(A, B, a, N, np.asarray(outputs) + (na - len(input_names)), instants)
    for name, given, want in (("P_y", P_y, want_P), ("M_y", M_y, want_M)):
        if not np.all(np.isfinite(want)):
            raise CoefficientError(f"{path}.{name}", "the prediction overflows over the band instants: coefficients out of range")
        scale = max(float(np.max(np.abs(want))), 1e-300)
        bad = np.flatnonzero(np.max(np.abs(given - want), axis=1) > _REDUNDANT_RTOL * scale)
        if bad.size:
            raise CoefficientError(f"{path}.{name}[{bad[0]}]",
                                   "disagrees with the prediction of the band outputs (A, B, laguerre, instants)")
    return OutputBands(outputs=tuple(outputs), names=tuple(names), y_min=_frozen(y_min), y_max=_frozen(y_max),
                       weight=_frozen(weight), instants=instants, M_y=_frozen(M_y), P_y=_frozen(P_y))


def _band_rows(A: np.ndarray, B: np.ndarray, a: np.ndarray, N: tuple[int, ...], states: np.ndarray,
               instants: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``(M_y, P_y)`` recomputed: ``P_y`` rows ``e_s' A^t``, ``M_y`` rows
    ``sum_{i<t} (e_s' A^(t-1-i) B_j) L_j(i)'`` per MV block (the Markov parameters of the
    augmented model convolved with the Laguerre functions), for the augmented ``states`` of
    the band outputs, instant-major."""
    nb, t_max, m = len(states), instants[-1], B.shape[1]
    row = np.zeros((nb, A.shape[0]))
    row[np.arange(nb), states] = 1.0  # e_s' A^0
    markov = np.empty((t_max, nb, m))  # e_s' A^k B
    P_y = np.empty((len(instants) * nb, A.shape[0]))
    at = {t: k for k, t in enumerate(instants)}
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(t_max + 1):
            if k in at:
                P_y[at[k] * nb:(at[k] + 1) * nb] = row
            if k < t_max:
                markov[k] = row @ B
                row = row @ A
        M_y = np.zeros((len(instants) * nb, sum(N)))
        start = 0
        for j, (aj, nj) in enumerate(zip(a, N)):
            L = _laguerre_functions(float(aj), nj, t_max)
            for k, t in enumerate(instants):
                # sum over i < t of markov[t-1-i] (nb) times L(i)' (N_j)
                M_y[k * nb:(k + 1) * nb, start:start + nj] = markov[t - 1::-1, :, j].T @ L[:t]
            start += nj
    return M_y, P_y


def _check_omega(Omega: np.ndarray) -> None:
    path = "$.controller.Omega"
    scale = float(np.max(np.abs(Omega)))
    if float(np.max(np.abs(Omega - Omega.T))) > 1e-9 * scale:
        raise CoefficientError(path, "not symmetric positive definite: Omega differs from its transpose")
    try:
        np.linalg.cholesky(Omega)
    except np.linalg.LinAlgError:
        raise CoefficientError(path, "not symmetric positive definite: the Cholesky factorization fails") from None
    eig = np.linalg.eigvalsh(Omega)
    if not eig[0] > 0 or eig[-1] / eig[0] > OMEGA_COND_MAX:
        raise CoefficientError(path, f"ill-conditioned: condition number {eig[-1] / eig[0]:.3g} > {OMEGA_COND_MAX:g}")


def _check_against(M_du: np.ndarray, M_u: np.ndarray, expected: tuple[np.ndarray, np.ndarray]) -> None:
    for name, given, want in (("M_du", M_du, expected[0]), ("M_u", M_u, expected[1])):
        scale = max(float(np.max(np.abs(want))), 1e-300)
        bad = np.flatnonzero(np.max(np.abs(given - want), axis=1) > _REDUNDANT_RTOL * scale)
        if bad.size:
            raise CoefficientError(
                f"$.controller.{name}[{bad[0]}]",
                "disagrees with the Laguerre networks at the constraint instants (laguerre, instants)")


def _laguerre_functions(a: float, N: int, steps: int) -> np.ndarray:
    """Rows ``L(k)'``, k < steps, of the network recursion ``L(k+1) = Al L(k)`` (recomputed
    here, independent of design/). Filled by doubling, rows [s, 2s) being rows [0, s) times
    ``(Al')^s``: a horizon of 10 000 samples costs 14 products, not 10 000 steps."""
    beta = 1.0 - a * a
    below = np.subtract.outer(np.arange(N), np.arange(N))  # i - j
    Al = np.where(below > 0, beta * (-a) ** np.maximum(below - 1, 0), 0.0) + a * np.eye(N)
    out = np.empty((steps, N))
    out[0] = math.sqrt(beta) * (-a) ** np.arange(N)
    filled, power = 1, Al.T
    while filled < steps:
        take = min(filled, steps - filled)
        out[filled:filled + take] = out[:take] @ power
        power = power @ power
        filled += take
    return out


def _first_move_map(a: np.ndarray, N: tuple[int, ...]) -> np.ndarray:
    out = np.zeros((len(N), sum(N)))
    start = 0
    for j, (aj, nj) in enumerate(zip(a, N)):
        out[j, start:start + nj] = _laguerre_functions(float(aj), nj, 1)[0]
        start += nj
    return out


def _laguerre_constraint_rows(a: np.ndarray, N: tuple[int, ...], instants: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    m, horizon = len(N), instants[-1] + 1
    at = np.asarray(instants)
    M_du = np.zeros((len(instants) * m, sum(N)))
    M_u = np.zeros_like(M_du)
    start = 0
    for j, (aj, nj) in enumerate(zip(a, N)):
        L = _laguerre_functions(float(aj), nj, horizon)
        # Row t_index * m + j is output j at instants[t_index].
        M_du[j::m, start:start + nj] = L[at]
        M_u[j::m, start:start + nj] = np.cumsum(L, axis=0)[at]
        start += nj
    return M_du, M_u


# --- field helpers -------------------------------------------------------------------------


def _reject_non_finite(value: Any, path: str) -> None:
    """Reject NaN/inf, integers beyond float range, non-string keys and nesting deeper than
    ``MAX_JSON_DEPTH``, naming the path. Iterative, so a deep document built in memory is
    refused here, not by a RecursionError; a path is formatted only for the error (a file of
    millions of numbers is walked in well under a second)."""
    _reject_bad_scalar(value, path)
    stack: list[tuple[Any, str, int]] = [(value, path, 1)] if isinstance(value, (dict, list)) else []
    while stack:
        container, where, depth = stack.pop()
        if depth > MAX_JSON_DEPTH:
            raise CoefficientError(where, f"nested more than {MAX_JSON_DEPTH} levels deep")
        if isinstance(container, dict):
            for key in container:
                if not isinstance(key, str):
                    # JSON keys are strings; a non-string key would hash differently once written.
                    raise CoefficientError(f"{where}.{key}", f"object keys must be strings, got {type(key).__name__}")
            items, child = container.items(), "{}.{}".format
        else:
            items, child = enumerate(container), "{}[{}]".format
        nested = []
        for key, item in items:
            # Exact type tests first: this loop visits every number of the file.
            kind = type(item)
            if kind is float:
                if item - item == 0.0:  # finite: inf - inf and nan - nan are nan
                    continue
            elif kind is int:
                if -_SAFE_INTEGER <= item <= _SAFE_INTEGER:
                    continue
            elif kind is str or kind is bool or item is None:
                continue
            elif isinstance(item, (dict, list)):
                nested.append((item, child(where, key), depth + 1))
                continue
            _reject_bad_scalar(item, child(where, key))
        stack.extend(reversed(nested))


def _reject_bad_scalar(value: Any, path: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise CoefficientError(path, f"non-finite number {value!r}")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > _SAFE_INTEGER:
        raise CoefficientError(path, "integer beyond +/-(2^53 - 1) (not exactly representable, cannot be hashed)")


def _require_object(value: Any, path: str) -> None:
    if not isinstance(value, dict):
        raise CoefficientError(path, f"must be an object, got {type(value).__name__}")


def _exact_fields(obj: Mapping[str, Any], expected: tuple[str, ...], path: str,
                  optional: tuple[str, ...] = ()) -> None:
    for key in expected:
        if key not in obj:
            raise CoefficientError(f"{path}.{key}", "missing field")
    for key in obj:
        if key not in expected and key not in optional:
            raise CoefficientError(f"{path}.{key}", "unknown field")


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CoefficientError(path, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise CoefficientError(path, f"non-finite number {value!r}")
    return float(value)



def _integer(value: Any, path: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi]; ``6.0`` counts (JSON and RFC 8785 do not tell it from ``6``)."""
    number = _number(value, path)
    if not number.is_integer() or not lo <= number <= hi:
        raise CoefficientError(path, f"must be an integer in {lo}..{hi}, got {value!r}")
    return int(number)


def _integers(value: Any, size: int, path: str, lo: int, hi: int) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise CoefficientError(path, f"must be a list of {size} integers")
    if len(value) != size:
        raise CoefficientError(path, f"expected {size} entries, got {len(value)}")
    return tuple(_integer(v, f"{path}[{i}]", lo, hi) for i, v in enumerate(value))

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
    for i, row in enumerate(value):  # the whole shape first: no array is allocated for a wrong one
        if not isinstance(row, list):
            raise CoefficientError(f"{path}[{i}]", "must be a list of numbers")
        if len(row) != cols:
            raise CoefficientError(f"{path}[{i}]", f"expected {cols} columns, got {len(row)}")
    out = np.empty((rows, cols))
    for i, row in enumerate(value):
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
        if binding.message in COMMAND_MESSAGES:
            raise CoefficientError(path, f"{binding.message} carries operator commands, not measurements")
        if e2e_data_id(message) is None:
            raise CoefficientError(path, f"{binding.message} is not E2E protected; inputs need integrity checks")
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
    """Read-only views all the way down; the recursion is bounded, as _reject_non_finite has
    refused anything nested deeper than MAX_JSON_DEPTH."""
    from types import MappingProxyType

    if isinstance(value, dict):
        return MappingProxyType({k: _deep_freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_deep_freeze(v) for v in value)
    return value
