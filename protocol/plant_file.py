"""The plant description a bus needs: signals with units, ranges and operating point, and the
dynamics, read from a ``fieldloop.plant/2`` file (``fieldloop.plant/1`` files are still read).

Units and conventions: every signal value is absolute, in the signal's ``unit``. A linear model
is in deviation variables about the operating point::

    continuous:  dx/dt = A dx + B du,         y = y0 + C dx + D du
    discrete:    dx(k+1) = A dx(k) + B du(k),  y(k) = y0 + C dx(k) + D du(k)

with ``du = u - u0`` and ``dx = x - x0``. A discrete plant may delay input ``j`` by
``inputs[j].delay`` samples and output ``i`` by ``outputs[i].delay`` samples (dead times that
are not whole samples belong in ``A``). A nonlinear plant names two Python callables
``module:function``: ``dynamics`` f(t, x, u) -> dx/dt and ``output`` g(x, u) -> y, in absolute
units, with ``x0`` and the inputs' ``u0`` a steady state.

``Ts`` is the sample period in s: the model's own in discrete time; in continuous time the
period the controllers are designed and run at. Time is in seconds throughout (``A`` of a
continuous model is per second).

The file (JSON, one object; ``[..]`` marks a list, ``?`` an optional key)::

    {"format": "fieldloop.plant/2",
     "name": "wood_berry",                      plant label, printable ASCII, 1..64 characters
     "description"?: "...",
     "Ts": 60.0,                                s, MIN_TS_S..MAX_TS_S
     "inputs": [{"name": "Reflux",              DBC identifier, unique in the plant
                 "unit": "lb/min",              "" or printable ASCII; "1" for dimensionless
                 "min": 0, "max": 4,            actuator limits, absolute, min < max
                 "u0": 1.95,                    operating point, min <= u0 <= max
                 "delay"?: 1,                   whole samples, discrete plants only (default 0)
                 "description"?: "..."}],
     "outputs": [{... the same keys with "y0" for "u0": transmitter range and operating point}],
     -- linear dynamics:
     "time": "continuous" | "discrete",
     "A": n x n, "B": n x m, "C": p x n, "D"?: p x m (default zeros)   lists of rows
     "x0"?: [n] (default zeros), "state_names"?: [n] (default x1..xn),
     -- or nonlinear dynamics:
     "dynamics": "package.module:f", "output": "package.module:g", "x0": [n],
     "state_names"?: [n], "time"?: "continuous",
     -- read by design/plant_model only (checked here for type and size, then ignored):
     "G"?, "H"?, "subsystems"?, "structure"?, "disturbance"? (as in fieldloop.plant/1)}

Strings that reach the DBC (names, units, descriptions) are printable ASCII without ``"`` and
``\\``: DBC text quotes them and its tools do not agree on escapes.

The reader is hostile-input safe: the file size is checked before it is read, JSON is parsed
strictly (:mod:`protocol.strict_json`), every size is bounded by the named limits below, and
every refusal is one :class:`PlantFileError` whose ``field`` is the JSON path
(``$.inputs[1].max``).
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocol.coefficients import TS_MAX, TS_MIN
from protocol.errors import ConfigurationError
from protocol.strict_json import StrictJsonError, parse_strict_json, read_bounded

FORMAT_V1 = "fieldloop.plant/1"
FORMAT = "fieldloop.plant/2"
TIMES = ("continuous", "discrete")

MAX_FILE_BYTES = 16 * 1024 * 1024
MAX_STATES = 1000
MAX_SIGNALS = 64  # inputs, and separately outputs
MAX_DELAY_SAMPLES = 1000
# DBC short names are at most 32 characters; the feedback signal of an input is "<name>Fb".
MAX_NAME_LENGTH = 30
MAX_LABEL_LENGTH = 64  # plant name
MAX_STATE_NAME_LENGTH = 80
MAX_UNIT_LENGTH = 32
MAX_DESCRIPTION_LENGTH = 500
MAX_CALLABLE_LENGTH = 200
MIN_TS_S, MAX_TS_S = TS_MIN, TS_MAX  # what a coefficient file may run at
# Keeps the wire scaling (scale, offset and the range with headroom) finite and well resolved:
# a 16-bit grid on a span narrower than 2**-20 of the value would sit near float resolution.
MAX_SIGNAL_MAGNITUDE = 1e15
MIN_RELATIVE_SPAN = 2.0**-20
MIN_SPAN = 1e-30  # and well away from float underflow, in any unit

RESERVED_NAMES = frozenset(("E2E_CRC", "E2E_Counter"))  # the E2E signals of every frame
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_CALLABLE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*")

_SIGNAL_REQUIRED = ("name", "unit", "min", "max")
_SIGNAL_OPTIONAL = ("delay", "description")
_COMMON_REQUIRED = ("format", "name", "Ts", "inputs", "outputs")
_COMMON_OPTIONAL = ("description", "x0", "state_names", "G", "H", "subsystems", "structure", "disturbance")
_LINEAR_REQUIRED = ("time", "A", "B", "C")
_LINEAR_OPTIONAL = ("D",)
_CALLABLE_REQUIRED = ("dynamics", "output", "x0")
_CALLABLE_OPTIONAL = ("time",)
_DISTURBANCE_KEYS = ("Bw", "Cz", "Dzw", "K0")
_SUBSYSTEM_KEYS = ("states", "inputs", "outputs")


class PlantFileError(ConfigurationError):
    """A plant description was refused; ``field`` is the JSON path (``$.inputs[1].max``),
    ``source`` the file (or "" when the document did not come from one)."""

    def __init__(self, field: str, reason: str, source: str = "") -> None:
        super().__init__(field, reason)
        self.source = source

    def __str__(self) -> str:
        text = super().__str__()
        return f"{self.source}: {text}" if self.source else text


@dataclass(frozen=True)
class PlantSignal:
    """One plant input (actuator) or output (transmitter).

    ``name``: a DBC identifier (``[A-Za-z][A-Za-z0-9_]*``, at most 30 characters so that its
    feedback signal ``<name>Fb`` is a DBC short name), unique in the plant;
    ``minimum``/``maximum``: the transmitter's or actuator's range, absolute;
    ``nominal``: the operating point (``u0`` of an input, ``y0`` of an output), inside the
    range; ``delay``: whole samples (discrete plants only, else 0)."""

    name: str
    unit: str
    minimum: float
    maximum: float
    nominal: float
    delay: int = 0
    description: str = ""


@dataclass(frozen=True, eq=False)  # eq=False: arrays have no single truth value
class LinearDynamics:
    """Deviation-variable state space (module docstring); read-only arrays."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    time: str  # "continuous" or "discrete"

    def __post_init__(self) -> None:
        for name in ("A", "B", "C", "D"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))


@dataclass(frozen=True)
class CallableDynamics:
    """A nonlinear plant: ``dynamics`` f(t, x, u) -> dx/dt and ``output`` g(x, u) -> y, each
    ``"package.module:function"``, resolved only where the plant is simulated or linearized."""

    dynamics: str
    output: str


@dataclass(frozen=True, eq=False)
class PlantDescription:
    """A whole plant: ``x0`` (n,) the operating-point state (zeros for a linear plant unless
    given), ``state_names`` (n names), the dynamics, and the signals in model order.

    Built in code, it is checked only by :func:`check_plant_description` (the file reader and
    the writer call it)."""

    name: str
    Ts: float
    inputs: tuple[PlantSignal, ...]
    outputs: tuple[PlantSignal, ...]
    x0: np.ndarray
    state_names: tuple[str, ...]
    dynamics: LinearDynamics | CallableDynamics
    description: str = field(default="")

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0", _frozen(self.x0))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "outputs", tuple(self.outputs))
        object.__setattr__(self, "state_names", tuple(self.state_names))

    @property
    def u0(self) -> np.ndarray:
        return np.array([s.nominal for s in self.inputs], float)

    @property
    def y0(self) -> np.ndarray:
        return np.array([s.nominal for s in self.outputs], float)

    @property
    def time(self) -> str:
        """"continuous" or "discrete"; a callable plant is continuous (f is dx/dt)."""
        return self.dynamics.time if isinstance(self.dynamics, LinearDynamics) else "continuous"

    @property
    def is_linear(self) -> bool:
        return isinstance(self.dynamics, LinearDynamics)


def _frozen(a: Any) -> np.ndarray:
    out = np.array(a, dtype=float)  # a copy: the caller's array stays writable and unshared
    out.setflags(write=False)
    return out


def default_state_names(n: int) -> tuple[str, ...]:
    return tuple(f"x{k + 1}" for k in range(n))


# --- delays as states ------------------------------------------------------------------------


def delay_states(desc: PlantDescription) -> tuple[LinearDynamics, tuple[str, ...]]:
    """The discrete linear plant with its input and output delays realized as states (exact).

    States: the model's ``n``, then per input ``j`` a chain of ``inputs[j].delay`` states
    (``<name>_z1`` holds ``du_j(k-1)``, ``<name>_z2`` holds ``du_j(k-2)``, ...), then per
    output ``i`` a chain of ``outputs[i].delay`` states (``<name>_z1`` holds the undelayed
    ``dy_i(k-1)``); returns the dynamics and all state names. Without delays it returns the
    plant's own dynamics.
    """
    dyn = desc.dynamics
    if not isinstance(dyn, LinearDynamics):
        raise PlantFileError("$.dynamics", "a callable plant has no matrices to realize its delays in")
    d_in = [s.delay for s in desc.inputs]
    d_out = [s.delay for s in desc.outputs]
    if not any(d_in) and not any(d_out):
        return dyn, desc.state_names
    names = list(desc.state_names)
    for signals in (desc.inputs, desc.outputs):
        names += [f"{s.name}_z{step}" for s in signals for step in range(1, s.delay + 1)]
    return LinearDynamics(*realize_delays(dyn.A, dyn.B, dyn.C, dyn.D, d_in, d_out), dyn.time), tuple(names)


def realize_delays(A, B, C, D, input_delays, output_delays) -> tuple[np.ndarray, ...]:
    """``(A, B, C, D)`` of a discrete plant whose input ``j`` is delayed ``input_delays[j]``
    samples and output ``i`` ``output_delays[i]`` samples, with the delays as shift-register
    states after the model's (inputs' chains first, then the outputs'; exact)."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    d_in, d_out = [int(d) for d in input_delays], [int(d) for d in output_delays]
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if len(d_in) != m or len(d_out) != p or min(d_in + d_out + [0]) < 0:
        raise ValueError(f"delays: expected {m} input and {p} output delays >= 0 samples")
    N = n + sum(d_in) + sum(d_out)
    Ad, Bd, Cd, Dd = np.zeros((N, N)), np.zeros((N, m)), np.zeros((p, N)), np.zeros((p, m))
    Ad[:n, :n] = A
    # The input each model state sees: du_j itself, or the last state of its delay chain.
    u_row = np.zeros((m, N))
    u_direct = np.zeros((m, m))
    k = n
    for j, d in enumerate(d_in):
        if d == 0:
            u_direct[j, j] = 1.0
            continue
        Bd[k, j] = 1.0
        for step in range(1, d):
            Ad[k + step, k + step - 1] = 1.0
        u_row[j, k + d - 1] = 1.0
        k += d
    # Model states and the undelayed outputs, driven by the (delayed) inputs.
    Ad[:n, :] += B @ u_row
    Bd[:n, :] += B @ u_direct
    y_state = np.zeros((p, N))
    y_state[:, :n] = C
    y_state += D @ u_row
    y_input = D @ u_direct
    for i, d in enumerate(d_out):
        if d == 0:
            Cd[i, :] = y_state[i]
            Dd[i, :] = y_input[i]
            continue
        Ad[k, :] += y_state[i]
        Bd[k, :] += y_input[i]
        for step in range(1, d):
            Ad[k + step, k + step - 1] = 1.0
        Cd[i, k + d - 1] = 1.0
        k += d
    return Ad, Bd, Cd, Dd


# --- checking a description (code or file: the paths name the file's fields) --------------


def check_plant_description(desc: PlantDescription) -> None:
    """Raise :class:`PlantFileError` (field: the JSON path the value has in a file) unless
    ``desc`` meets every rule of the format (module docstring)."""
    _check_label(desc.name, "$.name", MAX_LABEL_LENGTH, empty=False)
    _check_label(desc.description, "$.description", MAX_DESCRIPTION_LENGTH, empty=True)
    _check_Ts(desc.Ts)
    time = desc.time
    names: dict[str, str] = {}
    for key, signals in (("inputs", desc.inputs), ("outputs", desc.outputs)):
        if not 1 <= len(signals) <= MAX_SIGNALS:
            raise PlantFileError(f"$.{key}", f"must list 1..{MAX_SIGNALS} signals, got {len(signals)}")
        nominal = "u0" if key == "inputs" else "y0"
        for k, signal in enumerate(signals):
            path = f"$.{key}[{k}]"
            _check_signal(signal, path, nominal, time)
            if signal.name in names:
                raise PlantFileError(f"{path}.name", f"{signal.name!r} is already the name of {names[signal.name]}")
            names[signal.name] = path
    if desc.x0.ndim != 1:
        raise PlantFileError("$.x0", f"must be a list of numbers, got shape {desc.x0.shape}")
    n = _check_dynamics(desc.dynamics, len(desc.inputs), len(desc.outputs), desc.x0.size)
    _check_vector(desc.x0, "$.x0", n)
    _check_state_names(desc.state_names, n)


def _check_signal(signal: PlantSignal, path: str, nominal: str, time: str) -> None:
    if not isinstance(signal, PlantSignal):
        raise PlantFileError(path, f"must be a PlantSignal, got {type(signal).__name__}")
    _check_identifier(signal.name, f"{path}.name")
    _check_label(signal.unit, f"{path}.unit", MAX_UNIT_LENGTH, empty=True)
    _check_label(signal.description, f"{path}.description", MAX_DESCRIPTION_LENGTH, empty=True)
    for key, value in (("min", signal.minimum), ("max", signal.maximum), (nominal, signal.nominal)):
        _check_magnitude(value, f"{path}.{key}")
    lo, hi = float(signal.minimum), float(signal.maximum)
    if not lo < hi:
        raise PlantFileError(f"{path}.max", f"must be greater than min ({lo!r}), got {hi!r}")
    span = hi - lo
    if span < max(MIN_SPAN, MIN_RELATIVE_SPAN * max(abs(lo), abs(hi))):
        raise PlantFileError(
            f"{path}.max", f"range {lo!r}..{hi!r} is too narrow to be resolved on the wire (span at least "
            f"{MIN_SPAN:g} and {MIN_RELATIVE_SPAN:g} of the largest |end|)")
    if not lo <= float(signal.nominal) <= hi:
        raise PlantFileError(f"{path}.{nominal}", f"{signal.nominal!r} is outside the range [{lo!r}, {hi!r}]")
    delay = signal.delay
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)):
        raise PlantFileError(f"{path}.delay", f"must be a whole number of samples, got {_shown(delay)}")
    if not 0 <= delay <= MAX_DELAY_SAMPLES:
        raise PlantFileError(f"{path}.delay", f"must be 0..{MAX_DELAY_SAMPLES} samples, got {delay}")
    if delay and time != "discrete":
        raise PlantFileError(
            f"{path}.delay", "a continuous plant cannot delay by whole samples (there are none): "
            "discretize the model at Ts and give the delay in samples, or put an approximation "
            "of the dead time (e.g. Pade) in A")


def _check_dynamics(dyn: Any, m: int, p: int, x0_size: int) -> int:
    """The state count ``n`` of valid dynamics."""
    if isinstance(dyn, CallableDynamics):
        _check_callable(dyn.dynamics, "$.dynamics")
        _check_callable(dyn.output, "$.output")
        if not 1 <= x0_size <= MAX_STATES:
            raise PlantFileError("$.x0", f"a callable plant needs 1..{MAX_STATES} states in x0, got {x0_size}")
        return x0_size
    if not isinstance(dyn, LinearDynamics):
        raise PlantFileError("$.dynamics", f"must be LinearDynamics or CallableDynamics, got {type(dyn).__name__}")
    if dyn.time not in TIMES:
        raise PlantFileError("$.time", f"must be 'continuous' or 'discrete', got {_shown(dyn.time)}")
    for key in ("A", "B", "C", "D"):
        M = getattr(dyn, key)
        if M.ndim != 2:
            raise PlantFileError(f"$.{key}", f"must be a matrix, got {M.ndim} dimensions")
        bad = np.argwhere(~np.isfinite(M))
        if bad.size:
            r, c = bad[0]
            raise PlantFileError(f"$.{key}[{r}][{c}]", f"non-finite number {M[r, c]!r}")
    n = dyn.A.shape[0]
    if not 1 <= n <= MAX_STATES:
        raise PlantFileError("$.A", f"a plant needs 1..{MAX_STATES} states, got {n}")
    for key, shape, what in (
        ("A", (n, n), "states x states"), ("B", (n, m), "states x inputs"),
        ("C", (p, n), "outputs x states"), ("D", (p, m), "outputs x inputs"),
    ):
        M = getattr(dyn, key)
        if M.shape != shape:
            raise PlantFileError(f"$.{key}", f"expected {shape[0]} x {shape[1]} ({what}), got {M.shape[0]} x {M.shape[1]}")
    return n


def _check_vector(v: np.ndarray, path: str, n: int) -> None:
    if v.shape != (n,):
        raise PlantFileError(path, f"expected {n} numbers (one per state), got shape {v.shape}")
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise PlantFileError(f"{path}[{bad[0]}]", f"non-finite number {v[bad[0]]!r}")


def _check_state_names(names: tuple[str, ...], n: int) -> None:
    if len(names) != n:
        raise PlantFileError("$.state_names", f"expected {n} names (one per state), got {len(names)}")
    seen: set[str] = set()
    for k, name in enumerate(names):
        _check_label(name, f"$.state_names[{k}]", MAX_STATE_NAME_LENGTH, empty=False)
        if name in seen:
            raise PlantFileError(f"$.state_names[{k}]", f"{name!r} names another state too")
        seen.add(name)


def _check_Ts(Ts: Any) -> None:
    _check_real(Ts, "$.Ts")
    if not MIN_TS_S <= Ts <= MAX_TS_S:
        raise PlantFileError("$.Ts", f"sample period must be {MIN_TS_S:g}..{MAX_TS_S:g} s, got {Ts!r}")


def _check_real(value: Any, path: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise PlantFileError(path, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise PlantFileError(path, f"non-finite number {value!r}")


def _check_magnitude(value: Any, path: str) -> None:
    _check_real(value, path)
    if abs(value) > MAX_SIGNAL_MAGNITUDE:
        raise PlantFileError(path, f"|{value!r}| exceeds {MAX_SIGNAL_MAGNITUDE:g}")


def _check_identifier(name: Any, path: str) -> None:
    if not isinstance(name, str):
        raise PlantFileError(path, f"must be a string, got {type(name).__name__}")
    if not _IDENTIFIER.fullmatch(name) or len(name) > MAX_NAME_LENGTH:
        raise PlantFileError(
            path, f"{_shown(name)} is not a DBC identifier (a letter, then letters, digits or '_'; "
            f"at most {MAX_NAME_LENGTH} characters)")
    if name in RESERVED_NAMES:
        raise PlantFileError(path, f"{name!r} is reserved for the E2E protection of every frame")


def _check_label(text: Any, path: str, limit: int, empty: bool) -> None:
    if not isinstance(text, str):
        raise PlantFileError(path, f"must be a string, got {type(text).__name__}")
    if not text and not empty:
        raise PlantFileError(path, "must not be empty")
    if len(text) > limit:
        raise PlantFileError(path, f"at most {limit} characters, got {len(text)}")
    for c in text:
        if not " " <= c <= "~" or c in '"\\':
            raise PlantFileError(path, f"character {c!r} cannot be carried: printable ASCII without '\"' and '\\' only")


def _check_callable(ref: Any, path: str) -> None:
    if not isinstance(ref, str):
        raise PlantFileError(path, f"must be a string 'package.module:function', got {type(ref).__name__}")
    if len(ref) > MAX_CALLABLE_LENGTH or not _CALLABLE.fullmatch(ref):
        raise PlantFileError(
            path, f"{ref[:MAX_CALLABLE_LENGTH]!r} is not 'package.module:function' (dotted identifiers, "
            f"a colon, an identifier; at most {MAX_CALLABLE_LENGTH} characters)")


# --- reading ---------------------------------------------------------------------------------


def read_plant_document(path: str | os.PathLike[str]) -> Any:
    """The parsed JSON of a plant file of either format (size bounded, strict JSON)."""
    try:
        return parse_strict_json(read_bounded(path, MAX_FILE_BYTES))
    except StrictJsonError as exc:
        raise PlantFileError("$", str(exc), os.fspath(path)) from None


def load_plant_description(path: str | os.PathLike[str]) -> PlantDescription:
    """Read and check a ``fieldloop.plant/2`` file (layout: module docstring)."""
    return parse_plant_description(read_plant_document(path), source=os.fspath(path))


def parse_plant_description(document: Any, source: str = "") -> PlantDescription:
    """The description in a parsed ``fieldloop.plant/2`` document; :class:`PlantFileError`
    (with ``source`` for the message) otherwise."""
    try:
        desc = _parse(document)
        check_plant_description(desc)
    except PlantFileError as exc:
        raise PlantFileError(exc.field, exc.reason, source) from None
    return desc


def _parse(document: Any) -> PlantDescription:
    doc = _object(document, "$")
    fmt = doc.get("format")
    if fmt == FORMAT_V1:
        raise PlantFileError(
            "$.format", f"{FORMAT_V1!r} describes matrices only; this reader needs {FORMAT!r}, which adds "
            "per-signal units, ranges, operating point and delays, a required sample period Ts, and "
            "nonlinear (callable) dynamics (design/plant_model still reads format 1)")
    if fmt != FORMAT:
        raise PlantFileError("$.format", f"unknown format {_shown(fmt)}; this reader reads {FORMAT!r}")
    if "inputs" not in doc and "outputs" not in doc:
        # Neither signal list: most likely a format-1 document with its format string bumped.
        raise PlantFileError("$.format", f"the document says {FORMAT!r} but has neither inputs nor outputs "
                             "(format 1's layout?): format 2 describes every signal there")
    callable_plant = "dynamics" in doc
    if callable_plant:
        _check_keys(doc, "$", _COMMON_REQUIRED + _CALLABLE_REQUIRED, _COMMON_OPTIONAL + _CALLABLE_OPTIONAL,
                    other=" (a plant with callable dynamics has no matrices)")
        if "time" in doc and doc["time"] != "continuous":
            raise PlantFileError("$.time", f"callable dynamics f(t, x, u) are dx/dt: time is 'continuous', got {_shown(doc['time'])}")
    else:
        _check_keys(doc, "$", _COMMON_REQUIRED + _LINEAR_REQUIRED, _COMMON_OPTIONAL + _LINEAR_OPTIONAL)
    _check_lmi_fields(doc)
    inputs = _signals(doc["inputs"], "$.inputs", "u0")
    outputs = _signals(doc["outputs"], "$.outputs", "y0")
    if callable_plant:
        dynamics: LinearDynamics | CallableDynamics = CallableDynamics(
            _string(doc["dynamics"], "$.dynamics"), _string(doc["output"], "$.output"))
        x0 = _vector(doc["x0"], "$.x0", MAX_STATES)
        n = x0.size
    else:
        dynamics = _linear(doc, len(inputs), len(outputs))
        n = dynamics.A.shape[0]
        x0 = _vector(doc["x0"], "$.x0", MAX_STATES) if "x0" in doc else np.zeros(n)
    state_names = _strings(doc["state_names"], "$.state_names", MAX_STATES) if "state_names" in doc else default_state_names(n)
    return PlantDescription(
        name=_string(doc["name"], "$.name"),
        Ts=_number(doc["Ts"], "$.Ts"),
        inputs=inputs,
        outputs=outputs,
        x0=x0,
        state_names=state_names,
        dynamics=dynamics,
        description=_string(doc["description"], "$.description") if "description" in doc else "",
    )


def _linear(doc: dict[str, Any], m: int, p: int) -> LinearDynamics:
    A = _matrix(doc["A"], "$.A", MAX_STATES, MAX_STATES)
    B = _matrix(doc["B"], "$.B", MAX_STATES, MAX_SIGNALS)
    C = _matrix(doc["C"], "$.C", MAX_SIGNALS, MAX_STATES)
    D = _matrix(doc["D"], "$.D", MAX_SIGNALS, MAX_SIGNALS) if "D" in doc else np.zeros((p, m))
    time = _string(doc["time"], "$.time")
    if time not in TIMES:
        raise PlantFileError("$.time", f"must be 'continuous' or 'discrete', got {_shown(time)}")
    return LinearDynamics(A, B, C, D, time)


def _signals(value: Any, path: str, nominal: str) -> tuple[PlantSignal, ...]:
    items = _list(value, path, MAX_SIGNALS)
    if not items:
        raise PlantFileError(path, "a plant needs at least one")
    return tuple(_signal(item, f"{path}[{k}]", nominal) for k, item in enumerate(items))


def _signal(value: Any, path: str, nominal: str) -> PlantSignal:
    obj = _object(value, path)
    _check_keys(obj, path, _SIGNAL_REQUIRED + (nominal,), _SIGNAL_OPTIONAL)
    delay = obj.get("delay", 0)
    if isinstance(delay, bool) or not isinstance(delay, int):
        raise PlantFileError(f"{path}.delay", f"must be a whole number of samples, got {type(delay).__name__}")
    if not 0 <= delay <= MAX_DELAY_SAMPLES:  # before any arithmetic on a huge integer
        raise PlantFileError(f"{path}.delay", f"must be 0..{MAX_DELAY_SAMPLES} samples, got {delay}")
    return PlantSignal(
        name=_string(obj["name"], f"{path}.name"),
        unit=_string(obj["unit"], f"{path}.unit"),
        minimum=_number(obj["min"], f"{path}.min"),
        maximum=_number(obj["max"], f"{path}.max"),
        nominal=_number(obj[nominal], f"{path}.{nominal}"),
        delay=delay,
        description=_string(obj["description"], f"{path}.description") if "description" in obj else "",
    )


def _check_lmi_fields(doc: dict[str, Any]) -> None:
    """Type and size of the fields only design/plant_model reads (it checks their meaning)."""
    if "G" in doc:
        _matrix(doc["G"], "$.G", MAX_STATES, MAX_STATES)
    if "H" in doc:
        for k, h in enumerate(_list(doc["H"], "$.H", MAX_STATES)):
            _matrix(h, f"$.H[{k}]", MAX_STATES, MAX_STATES)
    if "structure" in doc:
        _matrix(doc["structure"], "$.structure", MAX_SIGNALS, MAX_SIGNALS)
    if "subsystems" in doc:
        for k, entry in enumerate(_list(doc["subsystems"], "$.subsystems", MAX_STATES)):
            path = f"$.subsystems[{k}]"
            obj = _object(entry, path)
            _check_keys(obj, path, _SUBSYSTEM_KEYS, ())
            for key in _SUBSYSTEM_KEYS:
                for i, index in enumerate(_list(obj[key], f"{path}.{key}", MAX_STATES)):
                    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < MAX_STATES:
                        raise PlantFileError(f"{path}.{key}[{i}]", f"must be a 0-based index below {MAX_STATES}, got {_shown(index)}")
    if "disturbance" in doc:
        obj = _object(doc["disturbance"], "$.disturbance")
        _check_keys(obj, "$.disturbance", (), _DISTURBANCE_KEYS)
        for key, value in obj.items():
            _matrix(value, f"$.disturbance.{key}", MAX_STATES, MAX_STATES)


# --- JSON shapes -----------------------------------------------------------------------------


def _object(value: Any, path: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise PlantFileError(path, f"must be an object, got {_json_type(value)}")
    return value


def _list(value: Any, path: str, limit: int) -> list[Any]:
    if not isinstance(value, list):
        raise PlantFileError(path, f"must be a list, got {_json_type(value)}")
    if len(value) > limit:
        raise PlantFileError(path, f"at most {limit} entries, got {len(value)}")
    return value


def _check_keys(obj: dict[str, Any], path: str, required: tuple[str, ...], optional: tuple[str, ...],
                other: str = "") -> None:
    for key in required:
        if key not in obj:
            raise PlantFileError(f"{path}.{key}", "missing field")
    for key in obj:
        if key not in required and key not in optional:
            shown = key if len(key) <= 40 else key[:40] + "..."
            raise PlantFileError(f"{path}.{shown}", f"unknown field{other}")


def _string(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise PlantFileError(path, f"must be a string, got {_json_type(value)}")
    return value


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlantFileError(path, f"must be a number, got {_json_type(value)}")
    try:
        out = float(value)
    except OverflowError:
        raise PlantFileError(path, "integer too large for a float") from None
    if not math.isfinite(out):
        raise PlantFileError(path, f"non-finite number {value!r}")
    return out


def _vector(value: Any, path: str, limit: int) -> np.ndarray:
    items = _list(value, path, limit)
    return np.array([_number(v, f"{path}[{k}]") for k, v in enumerate(items)], dtype=float)


def _strings(value: Any, path: str, limit: int) -> tuple[str, ...]:
    return tuple(_string(v, f"{path}[{k}]") for k, v in enumerate(_list(value, path, limit)))


def _matrix(value: Any, path: str, max_rows: int, max_cols: int) -> np.ndarray:
    """A list of at most ``max_rows`` equally long rows of at most ``max_cols`` finite numbers."""
    rows = _list(value, path, max_rows)
    width = None
    out = []
    for i, row in enumerate(rows):
        entries = _list(row, f"{path}[{i}]", max_cols)
        if width is not None and len(entries) != width:
            raise PlantFileError(f"{path}[{i}]", f"expected {width} entries like row 0, got {len(entries)}")
        width = len(entries)
        out.append([_number(v, f"{path}[{i}][{j}]") for j, v in enumerate(entries)])
    return np.array(out, dtype=float).reshape(len(out), width or 0)


def _shown(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters: a hostile file's values stay out of messages."""
    text = repr(value) if not isinstance(value, (list, dict)) else f"a {_json_type(value)}"
    return text if len(text) <= limit else text[:limit] + "..."


def _json_type(value: Any) -> str:
    names: dict[type, str] = {dict: "object", list: "list", str: "string", bool: "boolean", type(None): "null"}
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return "number"
    return names.get(type(value), type(value).__name__)


# --- writing ---------------------------------------------------------------------------------


def plant_description_document(desc: PlantDescription) -> dict[str, Any]:
    """The file form of ``desc`` (checked first); :func:`parse_plant_description` of it gives
    the same description back."""
    check_plant_description(desc)
    doc: dict[str, Any] = {"format": FORMAT, "name": desc.name}
    if desc.description:
        doc["description"] = desc.description
    doc["Ts"] = float(desc.Ts)
    doc["inputs"] = [_signal_document(s, "u0") for s in desc.inputs]
    doc["outputs"] = [_signal_document(s, "y0") for s in desc.outputs]
    dyn = desc.dynamics
    if isinstance(dyn, LinearDynamics):
        doc["time"] = dyn.time
        doc.update(A=dyn.A.tolist(), B=dyn.B.tolist(), C=dyn.C.tolist(), D=dyn.D.tolist())
        if np.any(desc.x0 != 0):
            doc["x0"] = desc.x0.tolist()
    else:
        doc.update(dynamics=dyn.dynamics, output=dyn.output, x0=desc.x0.tolist())
    if desc.state_names != default_state_names(len(desc.x0)):
        doc["state_names"] = list(desc.state_names)
    return doc


def _signal_document(signal: PlantSignal, nominal: str) -> dict[str, Any]:
    doc: dict[str, Any] = {"name": signal.name, "unit": signal.unit, "min": float(signal.minimum),
                           "max": float(signal.maximum), nominal: float(signal.nominal)}
    if signal.delay:
        doc["delay"] = int(signal.delay)
    if signal.description:
        doc["description"] = signal.description
    return doc


def plant_description_text(desc: PlantDescription) -> str:
    """The file text of ``desc``: one key per line, a matrix row or a signal per line, numbers
    as Python's shortest repr (so they read back exactly)."""
    lines = [f" {json.dumps(key)}: {_json_block(value)}" for key, value in plant_description_document(desc).items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _json_block(value: Any) -> str:
    if isinstance(value, list) and value and all(isinstance(v, (list, dict)) for v in value):
        rows = ",\n  ".join(json.dumps(v, allow_nan=False) for v in value)
        return f"[\n  {rows}\n ]"
    return json.dumps(value, allow_nan=False)


def dump_plant_description(desc: PlantDescription, path: str | os.PathLike[str]) -> None:
    """Write ``desc`` as a ``fieldloop.plant/2`` file (:func:`plant_description_text`)."""
    Path(path).write_text(plant_description_text(desc), encoding="utf-8")

