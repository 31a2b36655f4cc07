"""Plant descriptions (``fieldloop.plant/2``) from other tools' models.

- :func:`from_mat`: a MATLAB ``.mat`` file (``scipy.io.loadmat``) holding ``A``, ``B``, ``C``
  and optionally the variables of :data:`MAT_VARIABLES` (the names MATLAB's ``ss`` uses for
  its properties, so ``[A, B, C, D] = ssdata(sys); InputName = sys.InputName; ...; save``
  writes them).
- :func:`from_state_space`: matrices in code.
- :func:`from_control`: a python-control ``StateSpace`` or ``TransferFunction`` (python-control
  is the optional extra ``control``).
- :func:`from_transfer_matrix`: a MIMO transfer matrix in ``s`` with dead times, discretized
  (zero-order hold) at ``Ts``.

Time is in seconds (``Ts`` in s, continuous matrices and ``s`` per second). Models are in
deviation variables about the operating point (the convention of :mod:`protocol.plant_file`).

**What a model does not say** comes from the arguments (which take precedence over the file),
else from these defaults, and every default taken is listed in one
:class:`DefaultedFieldsWarning`: names ``u1..``/``y1..``/``x1..`` (a name that is not a DBC
identifier is made one: invalid characters become ``_``), unit ``""``, operating point 0 (a
deviation model), range ``nominal -/+ max(1, |nominal|)``, no delays, ``x0`` zeros. ``Ts`` has
no default: a continuous model needs the period its controllers will run at.

Refusals are :class:`PlantImportError`, whose ``field`` is the ``.mat`` variable, the argument
or (for the assembled description) the path the value would have in a plant file.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
import scipy.optimize
import scipy.signal

from protocol.errors import ConfigurationError
from protocol.plant_file import (
    MAX_DELAY_SAMPLES,
    MAX_DESCRIPTION_LENGTH,
    MAX_FILE_BYTES,
    MAX_NAME_LENGTH,
    MAX_SIGNALS,
    MAX_STATES,
    LinearDynamics,
    PlantDescription,
    PlantFileError,
    PlantSignal,
    check_plant_description,
    default_state_names,
)

MAT_VARIABLES = (
    "A", "B", "C", "D",      # matrices (D default zeros)
    "Ts",                    # s; absent or 0: continuous (MATLAB's -1, "unspecified", is refused)
    "InputName", "OutputName", "StateName",  # cell arrays or char matrices
    "InputUnit", "OutputUnit",
    "u0", "y0", "x0",        # operating point, absolute
    "umin", "umax", "ymin", "ymax",          # actuator and transmitter ranges
    "InputDelay", "OutputDelay",             # whole samples (discrete models only)
    "name",
)
# Relative tolerance for a dead time to count as a whole number of samples.
WHOLE_SAMPLE_TOLERANCE = 1e-9
_CONTROL_DEFAULT_LABEL = re.compile(r"[uyx]\[\d+\]")  # python-control's u[0], y[0], x[0]


class PlantImportError(ConfigurationError):
    """A model could not be imported; ``field`` names the variable or argument."""


class DefaultedFieldsWarning(UserWarning):
    """Fields the model did not give and defaults were used for, and names made DBC
    identifiers; ``fields`` lists them."""

    def __init__(self, source: str, fields: Sequence[str]) -> None:
        self.fields = tuple(fields)
        super().__init__(f"{source}: defaulted or renamed {', '.join(self.fields)} (see design.plant_import)")


@dataclass(frozen=True)
class _SignalFacts:
    """What a model says about one kind of signal (None: nothing), before defaults."""

    names: Sequence[str] | None = None
    units: Sequence[str] | None = None
    minimum: Sequence[float] | None = None
    maximum: Sequence[float] | None = None
    nominal: Sequence[float] | None = None
    delays: Sequence[int] | None = None


# --- state space -------------------------------------------------------------------------------


def from_state_space(
    A: Any, B: Any, C: Any, D: Any = None, *,
    time: str, Ts: float, name: str = "plant",
    inputs: Sequence[PlantSignal] | None = None, outputs: Sequence[PlantSignal] | None = None,
    x0: Any = None, state_names: Sequence[str] | None = None, description: str = "",
) -> PlantDescription:
    """A linear description from deviation-variable matrices; ``inputs``/``outputs`` complete
    (None: the defaults, warned about)."""
    A, B, C = (_real_matrix(M, key) for M, key in ((A, "A"), (B, "B"), (C, "C")))
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else _real_matrix(D, "D")
    return _assemble(
        name, time, Ts, (A, B, C, D), _SignalFacts(), _SignalFacts(), inputs, outputs,
        x0=x0, state_names=state_names, description=description, source=name, defaulted=[],
    )


def from_mat(
    path: str | os.PathLike[str], *, name: str | None = None, Ts: float | None = None,
    inputs: Sequence[PlantSignal] | None = None, outputs: Sequence[PlantSignal] | None = None,
) -> PlantDescription:
    """The plant in a ``.mat`` file (variables: :data:`MAT_VARIABLES`); arguments override the
    file, defaults fill the rest (module docstring)."""
    source = os.fspath(path)
    data = _load_mat(path)
    for key in ("A", "B", "C"):
        if key not in data:
            raise PlantImportError(key, f"{source} has no variable {key!r}")
    A, B, C = (_real_matrix(data[key], key) for key in ("A", "B", "C"))
    D = _real_matrix(data["D"], "D") if "D" in data else np.zeros((C.shape[0], B.shape[1]))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    defaulted: list[str] = [] if "D" in data else ["D (zeros)"]
    file_Ts = _real_scalar(data["Ts"], "Ts") if "Ts" in data else 0.0
    if file_Ts < 0:
        raise PlantImportError("Ts", f"{file_Ts!r}: an unspecified (or negative) sample period; pass Ts")
    time = "discrete" if file_Ts > 0 else "continuous"
    if Ts is None:
        Ts = file_Ts if file_Ts > 0 else None
    elif file_Ts > 0 and not np.isclose(Ts, file_Ts, rtol=1e-12, atol=0):
        raise PlantImportError("Ts", f"the file's discrete model has Ts = {file_Ts!r} s, the argument {Ts!r} s")
    if Ts is None:
        raise PlantImportError("Ts", "a continuous model needs the sample period its controllers run at: pass Ts")
    facts_in = _SignalFacts(
        names=_mat_strings(data, "InputName", m), units=_mat_strings(data, "InputUnit", m),
        minimum=_mat_vector(data, "umin", m), maximum=_mat_vector(data, "umax", m),
        nominal=_mat_vector(data, "u0", m), delays=_mat_delays(data, "InputDelay", m, time),
    )
    facts_out = _SignalFacts(
        names=_mat_strings(data, "OutputName", p), units=_mat_strings(data, "OutputUnit", p),
        minimum=_mat_vector(data, "ymin", p), maximum=_mat_vector(data, "ymax", p),
        nominal=_mat_vector(data, "y0", p), delays=_mat_delays(data, "OutputDelay", p, time),
    )
    file_name = _mat_strings(data, "name", 1)
    plant_name = name or (file_name[0] if file_name else _identifier(Path(source).stem) or "plant")
    return _assemble(
        plant_name, time, float(Ts), (A, B, C, D), facts_in, facts_out, inputs, outputs,
        x0=_mat_vector(data, "x0", n), state_names=_mat_strings(data, "StateName", n),
        description=_printable(f"Imported from {Path(source).name}."), source=source, defaulted=defaulted,
    )


def _load_mat(path: str | os.PathLike[str]) -> dict[str, Any]:
    try:
        size = os.stat(path).st_size
    except OSError as exc:
        raise PlantImportError("$", f"cannot read {os.fspath(path)}: {exc.strerror or exc}") from None
    if size > MAX_FILE_BYTES:
        raise PlantImportError("$", f"{size} bytes, more than the {MAX_FILE_BYTES} a model file may have")
    try:
        # Only the variables we read are loaded; no MATLAB objects are constructed.
        return scipy.io.loadmat(path, variable_names=MAT_VARIABLES, mat_dtype=False, chars_as_strings=True)
    except Exception as exc:  # a parser of untrusted binary input fails in many ways: name the file
        raise PlantImportError("$", f"{os.fspath(path)} is not a MATLAB 5 .mat file scipy can read: {exc}") from None


# --- python-control ----------------------------------------------------------------------------


def from_control(
    system: Any, *, Ts: float | None = None, name: str = "plant",
    inputs: Sequence[PlantSignal] | None = None, outputs: Sequence[PlantSignal] | None = None,
) -> PlantDescription:
    """The plant of a python-control ``StateSpace`` or ``TransferFunction`` (a MIMO one is
    realized element by element: exact, not minimal). Its ``dt`` decides the time (0:
    continuous, then ``Ts`` is required; ``True``, unspecified: ``Ts`` is required); its labels
    name the signals unless they are python-control's defaults (``u[0]``)."""
    # python-control is an optional extra: imported here, in the one function that needs it.
    try:
        import control
    except ImportError:
        raise PlantImportError("system", "python-control is not installed (pip install control)") from None
    if not isinstance(system, (control.StateSpace, control.TransferFunction)):
        raise PlantImportError("system", f"expected a python-control StateSpace or TransferFunction, got {type(system).__name__}")
    time, Ts = _control_time(system.dt, Ts)
    facts_in = _SignalFacts(names=_control_labels(system.input_labels))
    facts_out = _SignalFacts(names=_control_labels(system.output_labels))
    if isinstance(system, control.StateSpace):
        matrices = tuple(_real_matrix(getattr(system, key), key) for key in "ABCD")
        state_names = _control_labels(system.state_labels)
    else:
        elements = [[_element(system.num_list[i][j], system.den_list[i][j], f"system[{i}][{j}]")
                     for j in range(system.ninputs)] for i in range(system.noutputs)]
        realized = [[_realize(e) for e in row] for row in elements]
        zero = np.zeros((system.noutputs, system.ninputs), dtype=int)
        names_in = facts_in.names or [f"u{j + 1}" for j in range(system.ninputs)]
        names_out = facts_out.names or [f"y{i + 1}" for i in range(system.noutputs)]
        *matrices, state_names = _interconnect(realized, zero, names_in, names_out)
    return _assemble(
        name, time, Ts, tuple(matrices), facts_in, facts_out, inputs, outputs, x0=None,
        state_names=state_names, description="Imported from python-control.", source=name, defaulted=[],
    )


def _control_time(dt: Any, Ts: float | None) -> tuple[str, float]:
    if dt is None or dt == 0:
        if Ts is None:
            raise PlantImportError("Ts", "a continuous model needs the sample period its controllers run at: pass Ts")
        return "continuous", float(Ts)
    if dt is True:
        if Ts is None:
            raise PlantImportError("Ts", "the discrete model's sample period is unspecified (dt=True): pass Ts")
        return "discrete", float(Ts)
    if Ts is not None and not np.isclose(Ts, dt, rtol=1e-12, atol=0):
        raise PlantImportError("Ts", f"the discrete model has dt = {dt!r} s, the argument {Ts!r} s")
    return "discrete", float(dt)


def _control_labels(labels: Sequence[str]) -> list[str] | None:
    """The labels, or None when they are all python-control's defaults."""
    labels = list(labels)
    if all(_CONTROL_DEFAULT_LABEL.fullmatch(label) for label in labels):
        return None
    return labels


# --- transfer matrices with dead times ---------------------------------------------------------


def from_transfer_matrix(
    num: Sequence[Sequence[Sequence[float]]], den: Sequence[Sequence[Sequence[float]]],
    delays_s: Sequence[Sequence[float]], Ts: float, *, name: str = "plant",
    inputs: Sequence[PlantSignal] | None = None, outputs: Sequence[PlantSignal] | None = None,
    description: str = "",
) -> PlantDescription:
    """The discrete plant ``y_i = sum_j exp(-delays_s[i][j] s) num[i][j](s)/den[i][j](s) u_j``.

    ``num[i][j]``, ``den[i][j]``: polynomial coefficients in descending powers of ``s`` (s in
    1/s); ``delays_s``: dead times in s, each a whole number of samples at ``Ts`` (s). Each
    element is discretized by zero-order hold, which with a whole-sample dead time is exact at
    the sample instants. The dead times are factored into the largest input and output delays
    (``inputs[j].delay``, ``outputs[i].delay``) that the elements share (a linear program over
    the delays, totally unimodular, so its vertex is whole samples); what remains of an
    element's dead time is realized as states of a delay chain per input, shared by the
    elements of that column.
    """
    p = len(num)
    if p == 0 or len(den) != p or len(delays_s) != p:
        raise PlantImportError("num", f"num, den and delays_s need the same number of rows (outputs), got "
                               f"{len(num)}, {len(den)}, {len(delays_s)}")
    m = len(num[0])
    for key, rows in (("num", num), ("den", den), ("delays_s", delays_s)):
        for i, row in enumerate(rows):
            if len(row) != m:
                raise PlantImportError(f"{key}[{i}]", f"expected {m} entries (inputs) like num[0], got {len(row)}")
    if not 1 <= m <= MAX_SIGNALS or p > MAX_SIGNALS:
        raise PlantImportError("num", f"1..{MAX_SIGNALS} inputs and outputs, got {m} x {p}")
    Ts = _positive(Ts, "Ts")
    elements = [[_element(num[i][j], den[i][j], f"num[{i}][{j}]") for j in range(m)] for i in range(p)]
    nonzero = np.array([[e is not None for e in row] for row in elements])
    samples = np.array([[_whole_samples(delays_s[i][j], Ts, f"delays_s[{i}][{j}]") for j in range(m)]
                        for i in range(p)])
    d_in, d_out = _factor_delays(samples, nonzero)
    rest = np.where(nonzero, samples - d_in[None, :] - d_out[:, None], 0)
    realized = [[_realize(e, Ts) for e in row] for row in elements]
    if inputs is not None or outputs is not None:
        for key, given in (("inputs", inputs), ("outputs", outputs)):
            if given is not None and any(s.delay for s in given):
                raise PlantImportError(key, "delays come from delays_s; give the signals with delay 0")
    names_in = [s.name for s in inputs] if inputs is not None else [f"u{j + 1}" for j in range(m)]
    names_out = [s.name for s in outputs] if outputs is not None else [f"y{i + 1}" for i in range(p)]
    A, B, C, D, state_names = _interconnect(realized, rest, names_in, names_out)
    facts_in = _SignalFacts(delays=[int(d) for d in d_in])
    facts_out = _SignalFacts(delays=[int(d) for d in d_out])
    return _assemble(
        name, "discrete", Ts, (A, B, C, D), facts_in, facts_out, inputs, outputs, x0=None,
        state_names=state_names, description=description, source=name, defaulted=[], delays_given=True,
    )


def _element(num: Any, den: Any, path: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(num, den)`` without leading zeros, or None for a zero element; refuses improper ones."""
    n = np.trim_zeros(_real_vector(num, path), "f")
    d = np.trim_zeros(_real_vector(den, path.replace("num", "den")), "f")
    if d.size == 0:
        raise PlantImportError(path.replace("num", "den"), "a zero denominator")
    if n.size == 0:
        return None
    if n.size > d.size:
        raise PlantImportError(path, f"improper: numerator degree {n.size - 1} above denominator degree {d.size - 1}")
    return n, d


def _realize(element: tuple[np.ndarray, np.ndarray] | None, Ts: float | None = None):
    """``(a, b, c, d)`` of one SISO element (zero-order hold at ``Ts`` when given), no states
    for a static gain; None for a zero element."""
    if element is None:
        return None
    n, d = element
    if d.size == 1:  # a static gain: tf2ss would give it a dummy state
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[n[0] / d[0]]])
    a, b, c, dd = scipy.signal.tf2ss(n, d)
    if Ts is not None:
        a, b, c, dd, _ = scipy.signal.cont2discrete((a, b, c, dd), Ts, method="zoh")
    if a.shape == (1, 1) and c[0, 0] != 0:
        # One state: scale it to be the element's contribution to its output (output units).
        b, c = b * c[0, 0], np.ones((1, 1))
    return a, b, c, dd


def _whole_samples(delay_s: Any, Ts: float, path: str) -> int:
    value = _real_scalar(delay_s, path)
    if value < 0:
        raise PlantImportError(path, f"a dead time cannot be negative, got {value!r} s")
    k = round(value / Ts)
    if abs(value - k * Ts) > WHOLE_SAMPLE_TOLERANCE * max(Ts, value):
        raise PlantImportError(path, f"{value!r} s is not a whole number of samples at Ts = {Ts!r} s "
                               f"({value / Ts:.6g} samples): choose Ts to divide it, or fold the fraction into the model")
    if k > MAX_DELAY_SAMPLES:
        raise PlantImportError(path, f"{k} samples, more than {MAX_DELAY_SAMPLES}")
    return k


def _factor_delays(samples: np.ndarray, nonzero: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Input delays ``d`` (m) and output delays ``e`` (p) with ``d_j + e_i <= samples[i, j]`` for
    every non-zero element, maximizing the delay taken out of the elements,
    ``sum_ij (d_j + e_i)``; ties go to input delays. Zero elements constrain nothing."""
    p, m = samples.shape
    rows, bounds_hi = [], []
    for i, j in zip(*np.nonzero(nonzero)):
        row = np.zeros(m + p)
        row[j] = row[m + i] = 1.0
        rows.append(row)
        bounds_hi.append(samples[i, j])
    if not rows:
        return np.zeros(m, dtype=int), np.zeros(p, dtype=int)
    # A delay on a signal no element uses is meaningless: bound it to zero.
    bounds = [(0, float(samples[nonzero[:, j], j].min()) if nonzero[:, j].any() else 0) for j in range(m)]
    bounds += [(0, float(samples[i, nonzero[i, :]].min()) if nonzero[i, :].any() else 0) for i in range(p)]
    counts = np.concatenate([nonzero.sum(axis=0), nonzero.sum(axis=1)]).astype(float)
    # Vertex objectives are whole numbers; a bonus below 1 in total for input delays breaks ties.
    bonus = np.concatenate([np.ones(m), np.zeros(p)]) * 0.5 / (1.0 + m * float(samples.max()))
    result = scipy.optimize.linprog(-(counts + bonus), A_ub=np.array(rows), b_ub=np.array(bounds_hi, float),
                                    bounds=bounds, method="highs-ds")
    if not result.success:  # feasible (zero is) and bounded by construction
        raise PlantImportError("delays_s", f"factoring the dead times failed: {result.message}")
    z = np.rint(result.x).astype(int)
    d, e = z[:m], z[m:]
    if np.any(np.where(nonzero, d[None, :] + e[:, None] > samples, False)):
        raise PlantImportError("delays_s", "factoring the dead times gave a fractional vertex")
    return d, e


def _interconnect(realized, rest: np.ndarray, names_in: Sequence[str], names_out: Sequence[str]):
    """``(A, B, C, D, state_names)`` of the transfer matrix whose element ``(i, j)`` is
    ``realized[i][j]`` (or None) seeing input ``j`` delayed by ``rest[i, j]`` samples: element
    states first (``<out>_<in>_x<k>``), then per input a delay chain (``<in>_dead<t>`` holds
    the input ``t`` samples ago)."""
    p, m = rest.shape
    sizes = [[0 if e is None else e[0].shape[0] for e in row] for row in realized]
    n_elements = sum(map(sum, sizes))
    chains = [int(rest[:, j].max()) if p else 0 for j in range(m)]
    N = n_elements + sum(chains)
    if N > MAX_STATES:
        raise PlantImportError("num", f"the realization needs {N} states, more than {MAX_STATES}")
    A, B, C, D = np.zeros((N, N)), np.zeros((N, m)), np.zeros((p, N)), np.zeros((p, m))
    names: list[str] = []
    chain_start = []
    k = n_elements
    for j, length in enumerate(chains):
        chain_start.append(k)
        if length:
            B[k, j] = 1.0
            for t in range(1, length):
                A[k + t, k + t - 1] = 1.0
        k += length
    k = 0
    for i, row in enumerate(realized):
        for j, element in enumerate(row):
            if element is None:
                continue
            a, b, c, d = element
            s = slice(k, k + a.shape[0])
            A[s, s] = a
            C[i, s] += c[0]
            r = int(rest[i, j])
            if r == 0:
                B[s, j] += b[:, 0]
                D[i, j] += d[0, 0]
            else:
                tap = chain_start[j] + r - 1
                A[s, tap] += b[:, 0]
                C[i, tap] += d[0, 0]
            names += [f"{names_out[i]}_{names_in[j]}_x{q + 1}" for q in range(a.shape[0])]
            k += a.shape[0]
    for j, length in enumerate(chains):
        names += [f"{names_in[j]}_dead{t}" for t in range(1, length + 1)]
    return A, B, C, D, names


# --- assembling the description ----------------------------------------------------------------


def _assemble(
    name: str, time: str, Ts: float, matrices: tuple[np.ndarray, ...], facts_in: _SignalFacts,
    facts_out: _SignalFacts, inputs: Sequence[PlantSignal] | None, outputs: Sequence[PlantSignal] | None, *,
    x0: Any, state_names: Sequence[str] | None, description: str, source: str, defaulted: list[str],
    delays_given: bool = False,
) -> PlantDescription:
    A, B, C, D = matrices
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if inputs is None:
        inputs = _signals(facts_in, m, "u", "input", defaulted)
    elif delays_given:
        inputs = [replace(s, delay=d) for s, d in zip(inputs, facts_in.delays or [0] * len(inputs))]
    if outputs is None:
        outputs = _signals(facts_out, p, "y", "output", defaulted)
    elif delays_given:
        outputs = [replace(s, delay=d) for s, d in zip(outputs, facts_out.delays or [0] * len(outputs))]
    if state_names is None:
        state_names = default_state_names(n)
    if x0 is None:
        x0 = np.zeros(n)
    desc = PlantDescription(
        name=name, Ts=Ts, inputs=tuple(inputs), outputs=tuple(outputs), x0=np.asarray(x0, float),
        state_names=tuple(state_names), dynamics=LinearDynamics(A, B, C, D, time), description=description,
    )
    try:
        check_plant_description(desc)
    except PlantFileError as exc:
        raise PlantImportError(exc.field, exc.reason) from None
    if defaulted:
        warnings.warn(DefaultedFieldsWarning(source, defaulted), stacklevel=3)
    return desc


def _signals(facts: _SignalFacts, count: int, prefix: str, what: str, defaulted: list[str]) -> list[PlantSignal]:
    """The signals from what the model says, defaults (recorded in ``defaulted``) for the rest."""
    def take(values, label, default):
        if values is None:
            defaulted.append(f"{what} {label}")
            return [default(k) for k in range(count)]
        return list(values)

    names = []
    for k, text in enumerate(take(facts.names, "names", lambda k: f"{prefix}{k + 1}")):
        name = _identifier(text) or f"{prefix}{k + 1}"
        if name != text:
            defaulted.append(f"{what} name {text!r} as {name!r}")
        names.append(name)
    units = take(facts.units, "units ('')", lambda k: "")
    nominal = take(facts.nominal, "operating point (0)", lambda k: 0.0)
    spread = [max(1.0, abs(v)) for v in nominal]
    minimum = take(facts.minimum, "minimum (nominal - max(1, |nominal|))", lambda k: nominal[k] - spread[k])
    maximum = take(facts.maximum, "maximum (nominal + max(1, |nominal|))", lambda k: nominal[k] + spread[k])
    delays = list(facts.delays) if facts.delays is not None else [0] * count
    return [PlantSignal(names[k], units[k], float(minimum[k]), float(maximum[k]), float(nominal[k]), int(delays[k]))
            for k in range(count)]


def _printable(text: str) -> str:
    """``text`` with what a plant file cannot carry (non-ASCII, quotes, backslashes) as ``_``."""
    return "".join(c if " " <= c <= "~" and c not in '"\\' else "_" for c in text)[:MAX_DESCRIPTION_LENGTH]


def _identifier(text: str) -> str:
    """``text`` as a DBC identifier: invalid characters become ``_``, a leading non-letter gets a
    prefix, the length is cut (empty text stays empty)."""
    text = text.strip()
    if not text:
        return ""
    out = re.sub(r"[^A-Za-z0-9_]", "_", text)
    if not out[0].isalpha():
        out = "s" + out
    return out[:MAX_NAME_LENGTH]


# --- values from a .mat file or code ----------------------------------------------------------


def _real_matrix(value: Any, field: str) -> np.ndarray:
    try:
        M = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise PlantImportError(field, f"not a matrix: {exc}") from None
    if M.dtype == object or not (np.issubdtype(M.dtype, np.number) or M.dtype == bool):
        raise PlantImportError(field, f"must be a numeric matrix, got {M.dtype}")
    if np.iscomplexobj(M):
        if np.any(M.imag != 0):
            raise PlantImportError(field, "complex entries: a plant's matrices are real")
        M = M.real
    M = np.atleast_2d(M.astype(float))
    if M.ndim != 2:
        raise PlantImportError(field, f"must be a matrix, got {M.ndim} dimensions")
    if M.shape[0] > MAX_STATES or M.shape[1] > MAX_STATES:
        raise PlantImportError(field, f"{M.shape[0]} x {M.shape[1]} exceeds {MAX_STATES} x {MAX_STATES}")
    return M


def _real_vector(value: Any, field: str) -> np.ndarray:
    v = _real_matrix(value, field).ravel()
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise PlantImportError(field, f"non-finite coefficient {v[bad[0]]!r}")
    return v


def _real_scalar(value: Any, field: str) -> float:
    v = _real_vector(value, field)
    if v.size != 1:
        raise PlantImportError(field, f"must be one number, got {v.size}")
    return float(v[0])


def _positive(value: Any, field: str) -> float:
    v = _real_scalar(value, field)
    if not v > 0:
        raise PlantImportError(field, f"must be > 0 s, got {v!r}")
    return v


def _mat_vector(data: dict[str, Any], key: str, count: int) -> list[float] | None:
    if key not in data:
        return None
    v = _real_vector(data[key], key)
    if v.size != count:
        raise PlantImportError(key, f"expected {count} numbers, got {v.size}")
    return v.tolist()


def _mat_delays(data: dict[str, Any], key: str, count: int, time: str) -> list[int] | None:
    values = _mat_vector(data, key, count)
    if values is None:
        return None
    if any(values) and time != "discrete":
        raise PlantImportError(key, "a continuous model's delays are dead times in s, which format 2 cannot "
                               "carry: discretize the model (c2d) and save the delays in samples")
    if any(v != round(v) or v < 0 for v in values):
        raise PlantImportError(key, f"must be whole samples >= 0, got {values}")
    return [int(v) for v in values]


def _mat_strings(data: dict[str, Any], key: str, count: int) -> list[str] | None:
    """A cell array of strings or a char matrix (rows), as ``count`` strings; None if absent."""
    if key not in data:
        return None
    value = data[key]
    if isinstance(value, str):
        items = [value]
    elif isinstance(value, np.ndarray) and value.dtype.kind == "U":
        items = [str(s) for s in value.ravel()]
    elif isinstance(value, np.ndarray) and value.dtype == object:
        items = []
        for cell in value.ravel():
            if isinstance(cell, np.ndarray) and cell.dtype.kind == "U" and cell.size <= 1:
                items.append(str(cell.ravel()[0]) if cell.size else "")
            else:
                raise PlantImportError(key, "must be a cell array of strings")
    else:
        raise PlantImportError(key, f"must be strings, got {type(value).__name__}")
    items = [s.rstrip() for s in items]  # char matrices pad their rows with blanks
    if len(items) != count:
        raise PlantImportError(key, f"expected {count} strings, got {len(items)}")
    return items
