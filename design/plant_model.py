"""Linear interconnected plant models for synthesis: the thesis's plant class (chapter 2).

Convention (continuous time; in discrete time read ``x(k+1)`` for ``dx/dt``)::

    dx/dt = A x + B u + G h(x),    y = C x + D u,
    h = (h_1, ..., h_N)  stacked by subsystem,    h_i' h_i <= alpha_i^2 x' H_i' H_i x

with ``x`` the n states, ``u`` the m inputs, ``y`` the p outputs, all deviation variables in
the units of the named signals. Subsystem ``i`` owns the states, inputs and outputs listed in
its :class:`Subsystem` (0-based indices); together the subsystems partition ``0..n-1``,
``0..m-1`` and ``0..p-1``. ``alpha_i`` is the degree of robustness a synthesis certifies.

**Derived interconnection.** When no ``H`` is given, the coupling is the part of ``A`` outside
the subsystems' diagonal blocks: ``A_D`` is the block-diagonal part of A (entry (r, c) kept
when states r and c belong to the same subsystem), ``H_i`` is the rows of ``A - A_D`` that
belong to subsystem i, ``G_i = I`` (so the stacked ``G`` is the permutation that puts each row
of ``h`` back on its state; the identity when the subsystems list their states in order), and
the plant's ``A`` is ``A_D``. The nominal coupling is then ``h_i = H_i x``, which meets the
bound with ``alpha_i = 1``: a design certifying ``alpha_i >= 1`` covers the real plant.
When ``H`` is given, ``A`` is used as given and ``h`` is only known through its bound.

Only ``A`` is split. ``B``, ``C`` and ``D`` keep their entries outside the subsystems' blocks
(the boiler's feedwater and spray reach every subsystem's states); a strictly decentralized
design takes :meth:`LinearPlant.block`, a design on the whole plant the full matrices.

**Which A to use.** Synthesis with the interconnection bound (state feedback, dof, observer and Algorithm OC) uses
``plant.A`` together with ``G``, ``H`` and ``alpha``. Everything about the real plant
(simulation, discretization, closed-loop eigenvalues, frequency responses and the mu
interaction measure of the independent designs) uses ``plant.A_nominal``.

**Disturbance channel** (optional, for the load-rejection method ``structured-hinf``): a
disturbance ``w`` entering ``dx/dt = ... + Bw w`` and the error it should not move,
``z = Cz x + Dzw w``, with the start gain ``K0`` of that method's iteration (default zero).

Files (``fieldloop.plant/1``, JSON) are read by :func:`load_plant_file` and written by
:func:`dump_plant_file`; errors are :class:`PlantModelError` naming the JSON path.

``fieldloop.plant/2`` files (:mod:`protocol.plant_file`: signals with units, ranges, operating
point and delays) are read too, by :func:`load_plant_file` and :func:`load_plant` (which also
returns the :class:`~protocol.plant_file.PlantDescription`). Their plant is in deviation
variables, as above, with names from the signals; a discrete plant's input and output delays
become states (:func:`protocol.plant_file.delay_states`: after the model's states, each delay
state belonging to the subsystem that owns its input or output, with zero rows in ``G`` and
``Bw`` and zero columns in ``H`` and ``Cz``). The LMI fields (``G``, ``H``, ``subsystems``,
``structure``, ``disturbance``) mean what they mean in format 1 and index the model's own
states. A callable (nonlinear) plant is linearized at its operating point (x0, u0), which must
be a steady state with the declared outputs (:func:`linearize_described`). A continuous
format-2 plant keeps ``Ts = None`` here (its ``Ts`` is the design period, in the description).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from design.linearize import LinearizationError, LinearModel, linearize
from protocol.errors import ConfigurationError
from protocol.plant_file import FORMAT as FORMAT_V2
from protocol.plant_file import (
    LinearDynamics,
    PlantDescription,
    PlantFileError,
    delay_states,
    parse_plant_description,
    read_plant_document,
)
from simplant.boiler_header import BoilerHeader
from simplant.callable_plant import PlantDynamicsError
from simplant.described import continuous_model
from simplant.model import ContinuousModel

FORMAT = "fieldloop.plant/1"
TIMES = ("continuous", "discrete")
_REQUIRED = ("format", "name", "time", "A", "B", "C")
_OPTIONAL = (
    "Ts", "D", "G", "H", "subsystems", "structure", "state_names", "input_names", "output_names",
    "disturbance",
)
_DISTURBANCE_REQUIRED = ("Bw", "Cz")
_DISTURBANCE_OPTIONAL = ("Dzw", "K0")
_SUBSYSTEM_FIELDS = ("states", "inputs", "outputs")
_ROLES = (("states", "state", "n"), ("inputs", "input", "m"), ("outputs", "output", "p"))


class PlantModelError(ConfigurationError):
    """A plant description was rejected; ``field`` (also ``path``) is the JSON path of the offending field."""

    @property
    def path(self) -> str:
        """The JSON path, ``field`` under its historical name."""
        return self.field


@dataclass(frozen=True)
class Subsystem:
    """The 0-based state, input and output indices one subsystem owns."""

    states: tuple[int, ...]
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]


@dataclass(frozen=True, eq=False)  # eq=False: arrays have no single truth value
class DisturbanceChannel:
    """``Bw`` (n x q), ``Cz`` (r x n), ``Dzw`` (r x q) and the start gain ``K0`` (m x p) of the
    module docstring's disturbance channel, in the units of the plant's signals."""

    Bw: np.ndarray
    Cz: np.ndarray
    Dzw: np.ndarray
    K0: np.ndarray

    def __post_init__(self):
        for field in ("Bw", "Cz", "Dzw", "K0"):
            object.__setattr__(self, field, _frozen(getattr(self, field)))


@dataclass(frozen=True, eq=False)
class LinearPlant:
    """A validated linear interconnected plant (see the module docstring). Arrays are read-only.

    ``A`` is the subsystems' block-diagonal part when ``derived_h`` (H derived from A), else
    A as given; ``A_nominal`` is the real plant's state matrix in both cases. ``structure`` is
    the 0/1 sparsity mask of a static gain ``u = K y`` (m x p, True = entry may be non-zero);
    None means unconstrained. ``Ts`` is the sample period in s (None in continuous time).
    Names default to x1.., u1.., y1.. when left empty.
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    G: np.ndarray
    H: tuple[np.ndarray, ...]
    subsystems: tuple[Subsystem, ...]
    structure: np.ndarray | None = None
    time: str = "continuous"
    Ts: float | None = None
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    derived_h: bool = False
    disturbance: DisturbanceChannel | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise PlantModelError("$.name", "must be a non-empty string")
        for field in ("A", "B", "C", "D", "G"):
            object.__setattr__(self, field, _frozen(getattr(self, field)))
        object.__setattr__(self, "H", tuple(_frozen(h) for h in self.H))
        object.__setattr__(self, "subsystems", tuple(self.subsystems))
        if self.structure is not None:
            object.__setattr__(self, "structure", _frozen_mask(self.structure))
        n, m, p = _check_core(self.A, self.B, self.C, self.D)
        _check_partition(self.subsystems, n, m, p)
        _check_interconnection(self.G, self.H, n, len(self.subsystems))
        if self.structure is not None:
            _check_structure(self.structure, m, p)
        _check_time(self.time, self.Ts)
        if self.disturbance is not None:
            _check_disturbance(self.disturbance, n, m, p)
        for field, size, prefix in (("state_names", n, "x"), ("input_names", m, "u"), ("output_names", p, "y")):
            names = tuple(getattr(self, field)) or tuple(f"{prefix}{k + 1}" for k in range(size))
            _check_names(names, size, f"$.{field}")
            object.__setattr__(self, field, names)

    @property
    def H_stack(self) -> np.ndarray:
        """All H_i stacked by subsystem (rows of h by subsystem, n columns)."""
        return _frozen(np.vstack(self.H))  # never empty: one H_i per subsystem, at least one

    @property
    def A_nominal(self) -> np.ndarray:
        """The real plant's A: ``A + G H_stack`` when H was derived from A, else ``A``."""
        if not self.derived_h:
            return self.A
        return _frozen(self.A + self.G @ self.H_stack)

    def block(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Subsystem i's own ``(A_ii, B_ii, C_ii, D_ii)``: its rows and columns only."""
        s = self.subsystems[i]
        x, u, y = list(s.states), list(s.inputs), list(s.outputs)
        return tuple(
            _frozen(M[np.ix_(r, c)]) for M, r, c in
            ((self.A, x, x), (self.B, x, u), (self.C, y, x), (self.D, y, u))
        )


# --- construction --------------------------------------------------------------------------


def make_plant(
    name: str,
    A: Any,
    B: Any,
    C: Any,
    D: Any = None,
    *,
    G: Any = None,
    H: Sequence[Any] | None = None,
    subsystems: Sequence[Subsystem] | None = None,
    structure: Any = None,
    time: str = "continuous",
    Ts: float | None = None,
    state_names: Sequence[str] = (),
    input_names: Sequence[str] = (),
    output_names: Sequence[str] = (),
    disturbance: dict | None = None,
) -> LinearPlant:
    """Build a :class:`LinearPlant`, applying the file format's defaults and H derivation.

    ``disturbance``: ``{"Bw", "Cz"[, "Dzw"][, "K0"]}`` (defaults: zero ``Dzw``, zero ``K0``).

    Defaults: ``D`` zeros; one subsystem owning everything; ``structure`` block diagonal by the
    subsystems' inputs (rows) and outputs (columns); without ``H``, the interconnection is
    derived from A (module docstring), and ``G`` must then be left out; with ``H`` and no ``G``,
    ``G`` is the n x n identity.
    """
    A, B, C = (np.asarray(M, dtype=float) for M in (A, B, C))
    for label, M in (("A", A), ("B", B), ("C", C)):
        _check_finite_matrix(M, f"$.{label}")
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.asarray(D, dtype=float)
    n, m, p = _check_core(A, B, C, D)
    subsystems = (Subsystem(tuple(range(n)), tuple(range(m)), tuple(range(p))),) if subsystems is None else tuple(subsystems)
    _check_partition(subsystems, n, m, p)
    if H is None:
        if G is not None:
            raise PlantModelError("$.G", "G without H: when H is derived from A, G is the identity per subsystem")
        A, G, H, derived = (*_derive_interconnection(A, subsystems), True)
    else:
        # An empty H_i (a subsystem with no interconnection) has no columns to count in JSON.
        H = tuple(np.zeros((0, n)) if np.size(h) == 0 else np.asarray(h, dtype=float) for h in H)
        G = np.eye(n) if G is None else np.asarray(G, dtype=float)
        derived = False
    if structure is None:
        structure = _block_mask(subsystems, m, p)
    return LinearPlant(
        name=name, A=A, B=B, C=C, D=D, G=G, H=H, subsystems=subsystems, structure=structure,
        time=time, Ts=None if Ts is None else float(Ts), state_names=tuple(state_names),
        input_names=tuple(input_names), output_names=tuple(output_names), derived_h=derived,
        disturbance=None if disturbance is None else _disturbance(disturbance, m, p),
    )


def _disturbance(channel: dict, m: int, p: int) -> DisturbanceChannel:
    Bw = np.atleast_2d(np.asarray(channel["Bw"], dtype=float))
    Cz = np.atleast_2d(np.asarray(channel["Cz"], dtype=float))
    Dzw = channel.get("Dzw")
    K0 = channel.get("K0")
    return DisturbanceChannel(
        Bw=Bw, Cz=Cz,
        Dzw=np.zeros((Cz.shape[0], Bw.shape[1])) if Dzw is None else np.atleast_2d(np.asarray(Dzw, dtype=float)),
        K0=np.zeros((m, p)) if K0 is None else np.atleast_2d(np.asarray(K0, dtype=float)),
    )


def _derive_interconnection(
    A: np.ndarray, subsystems: tuple[Subsystem, ...]
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """``(A_D, G, H)`` with A_D the block-diagonal part, H_i the off-block rows, G_i = I."""
    n = A.shape[0]
    owner = np.empty(n, dtype=int)
    for i, s in enumerate(subsystems):
        owner[list(s.states)] = i
    same = owner[:, None] == owner[None, :]
    A_D = np.where(same, A, 0.0)
    coupling = A - A_D
    H = tuple(coupling[list(s.states), :] for s in subsystems)
    # Row k of the stacked h is state order[k]: G puts it back there (G_i = I per subsystem).
    order = [x for s in subsystems for x in s.states]
    G = np.zeros((n, n))
    G[order, np.arange(n)] = 1.0
    return A_D, G, H


def _block_mask(subsystems: tuple[Subsystem, ...], m: int, p: int) -> np.ndarray:
    mask = np.zeros((m, p), dtype=bool)
    for s in subsystems:
        mask[np.ix_(list(s.inputs), list(s.outputs))] = True
    return mask


def plant_from_model(model: ContinuousModel, subsystems: Sequence[Subsystem] | None = None) -> LinearPlant:
    """Linearize ``model`` at its operating point (continuous, H derived from A).

    Names come from the model's signal lists. Measured disturbances (the linearization's E and
    F) are not part of a :class:`LinearPlant`; take them from :func:`design.linearize.linearize`.
    """
    lm = linearize(model)
    return make_plant(
        model.name, lm.A, lm.B, lm.C, lm.D, subsystems=subsystems,
        state_names=[s.name for s in model.states],
        input_names=[s.name for s in model.inputs],
        output_names=[s.name for s in model.outputs],
    )


# The boiler-header partition, one subsystem per pairing (feedwater -> drum level, firing ->
# header pressure, spray -> steam temperature). Chosen so that each subsystem's own model
# (A_ii, B_ii, C_ii, D_ii) reproduces its paired loop's transfer function G_ii(s) of the full
# linearized plant; we compared all 3^7 assignments of x1..x7 (x8..x11 in the temperature
# subsystem) over 1e-4..1 rad/s:
# - Temperature {x8..x11}: the superheater chain. Spray drives it directly and only x8 is
#   measured; its only inflow from other states is fuel x5 in A, which spray does not excite,
#   so G_33 is reproduced exactly.
# - Pressure {x1, x2, x3, x4, x5, x6}: fuel x5, x6 (the firing dynamics), drum pressure x1 and
#   its spray term x4 (header = sqrt((x1 + x4)^2 - x2^2/900)), and the steam flow x2, x3.
#   Steam flow is generated by the fuel (22 kg/s per unit x5 at steady state, against -0.3 per
#   kg/s of feedwater) and sets the Bernoulli line drop: at steady state one unit of firing
#   raises the header pressure through drum pressure x1 by 1.68 MPa and lowers it through the
#   line drop of x2 by 1.48 MPa, so the net 0.19 MPa is a small difference of two paths.
#   Leaving x2, x3 with the level loop (the obvious "drum" grouping) leaves the pressure
#   subsystem only the direct fuel path, 1.43 MPa: 7.4 times the real gain. With them, G_22
#   is exact. x4 is driven only by spray but enters only the drum
#   pressure, and A couples it to x1 (through r = 1e-4 x2 / (x1 + x4)): it stays here.
# - Level {x7}: the drum inventory integrates feedwater minus steam flow, the classic
#   three-element view in which steam flow is the level loop's measured disturbance. The
#   level subsystem alone misses the swell through x2 (C has 0.0045 m per kg/s): its G_11 is
#   24 % off at low frequency and at most 45 %, the smallest worst-case error of any partition.
BOILER_SUBSYSTEMS = (
    Subsystem(states=(6,), inputs=(0,), outputs=(0,)),
    Subsystem(states=(0, 1, 2, 3, 4, 5), inputs=(1,), outputs=(1,)),
    Subsystem(states=(7, 8, 9, 10), inputs=(2,), outputs=(2,)),
)


def boiler_header_plant() -> LinearPlant:
    """The boiler-header plant linearized at its operating point, in the three pairings."""
    return plant_from_model(BoilerHeader(), BOILER_SUBSYSTEMS)


# --- validation (shared by files and code; paths name the file's fields) -------------------


def _check_core(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> tuple[int, int, int]:
    for name, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        _check_finite_matrix(M, f"$.{name}")
    n = A.shape[0]
    if n == 0:
        raise PlantModelError("$.A", "a plant needs at least one state")
    if A.shape[1] != n:
        raise PlantModelError("$.A", f"must be square, got {A.shape[0]} x {A.shape[1]}")
    if B.shape[0] != n:
        raise PlantModelError("$.B", f"expected {n} rows (one per state), got {B.shape[0]}")
    m = B.shape[1]
    if m == 0:
        raise PlantModelError("$.B", "a plant needs at least one input")
    if C.shape[1] != n:
        raise PlantModelError("$.C", f"expected {n} columns (one per state), got {C.shape[1]}")
    p = C.shape[0]
    if p == 0:
        raise PlantModelError("$.C", "a plant needs at least one output")
    if D.shape != (p, m):
        raise PlantModelError("$.D", f"expected {p} x {m} (outputs x inputs), got {D.shape[0]} x {D.shape[1]}")
    return n, m, p


def _check_finite_matrix(M: np.ndarray, path: str) -> None:
    if M.ndim != 2:
        raise PlantModelError(path, f"must be a matrix, got {M.ndim} dimensions")
    bad = np.argwhere(~np.isfinite(M))
    if bad.size:
        r, c = bad[0]
        raise PlantModelError(f"{path}[{r}][{c}]", f"non-finite number {M[r, c]!r}")


def _check_partition(subsystems: tuple[Subsystem, ...], n: int, m: int, p: int) -> None:
    if not subsystems:
        raise PlantModelError("$.subsystems", "at least one subsystem is needed")
    sizes = {"n": n, "m": m, "p": p}
    for field, what, size_key in _ROLES:
        size = sizes[size_key]
        owner: dict[int, int] = {}
        for i, s in enumerate(subsystems):
            indices = getattr(s, field)
            if field == "states" and not indices:
                raise PlantModelError(f"$.subsystems[{i}].states", "a subsystem needs at least one state")
            for j, k in enumerate(indices):
                path = f"$.subsystems[{i}].{field}[{j}]"
                if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
                    raise PlantModelError(path, f"must be an integer index, got {k!r}")
                if not 0 <= k < size:
                    raise PlantModelError(path, f"{what} {k} out of range 0..{size - 1}")
                if k in owner:
                    raise PlantModelError(path, f"{what} {k} already belongs to subsystem {owner[k]}")
                owner[int(k)] = i
        missing = sorted(set(range(size)) - set(owner))
        if missing:
            raise PlantModelError("$.subsystems", f"{what} {missing[0]} belongs to no subsystem")


def _check_interconnection(G: np.ndarray, H: tuple[np.ndarray, ...], n: int, count: int) -> None:
    if len(H) != count:
        raise PlantModelError("$.H", f"expected {count} matrices (one per subsystem), got {len(H)}")
    for i, h in enumerate(H):
        _check_finite_matrix(h, f"$.H[{i}]")
        if h.shape[1] != n:
            raise PlantModelError(f"$.H[{i}]", f"expected {n} columns (one per state), got {h.shape[1]}")
    _check_finite_matrix(G, "$.G")
    if G.shape[0] != n:
        raise PlantModelError("$.G", f"expected {n} rows (one per state), got {G.shape[0]}")
    # The interconnection h (G's columns) and the bound rows H_i need not have the same size:
    # a two-dimensional h_i can be bounded by one scalar ||H_i x|| (the coupled pendula).


def _check_disturbance(d: DisturbanceChannel, n: int, m: int, p: int) -> None:
    q, r = d.Bw.shape[1], d.Cz.shape[0]
    for key, M, shape in (("Bw", d.Bw, (n, q)), ("Cz", d.Cz, (r, n)), ("Dzw", d.Dzw, (r, q)), ("K0", d.K0, (m, p))):
        path = f"$.disturbance.{key}"
        _check_finite_matrix(M, path)
        if M.shape != shape:
            raise PlantModelError(path, f"expected {shape[0]} x {shape[1]}, got {M.shape[0]} x {M.shape[1]}")


def _check_structure(mask: np.ndarray, m: int, p: int) -> None:
    if mask.shape != (m, p):
        raise PlantModelError(
            "$.structure", f"expected {m} x {p} (inputs x measurements), got {mask.shape[0]} x {mask.shape[1]}"
        )


def _check_time(time: str, Ts: float | None) -> None:
    if time not in TIMES:
        raise PlantModelError("$.time", f"must be 'continuous' or 'discrete', got {time!r}")
    if time == "continuous":
        if Ts is not None:
            raise PlantModelError("$.Ts", "a continuous plant has no sample period")
        return
    if Ts is None:
        raise PlantModelError("$.Ts", "missing field: a discrete plant needs its sample period")
    if not math.isfinite(Ts) or Ts <= 0:
        raise PlantModelError("$.Ts", f"sample period must be finite and > 0 s, got {Ts!r}")


def _check_names(names: tuple[str, ...], size: int, path: str) -> None:
    if len(names) != size:
        raise PlantModelError(path, f"expected {size} names, got {len(names)}")
    for k, name in enumerate(names):
        if not isinstance(name, str) or not name:
            raise PlantModelError(f"{path}[{k}]", "must be a non-empty string")
    if len(set(names)) != size:
        raise PlantModelError(path, "names must be unique")


def _frozen(a: Any) -> np.ndarray:
    a = np.array(a, dtype=float)  # a copy: the caller's array stays writable and unshared
    a.setflags(write=False)
    return a


def _frozen_mask(a: Any) -> np.ndarray:
    raw = np.asarray(a)
    if raw.ndim != 2:
        raise PlantModelError("$.structure", f"must be a matrix, got {raw.ndim} dimensions")
    values = raw.astype(float)
    bad = np.argwhere((values != 0) & (values != 1))
    if bad.size:
        r, c = bad[0]
        raise PlantModelError(f"$.structure[{r}][{c}]", f"must be 0 or 1, got {raw[r, c]!r}")
    mask = values.astype(bool)
    mask.setflags(write=False)
    return mask


# --- files ---------------------------------------------------------------------------------


def load_plant_file(path: str | Path) -> LinearPlant:
    """Read and validate a plant file: ``fieldloop.plant/1`` (schema: :func:`parse_plant`) or
    ``fieldloop.plant/2`` (:func:`plant_from_description`)."""
    return load_plant(path)[0]


def load_plant(path: str | Path) -> tuple[LinearPlant, PlantDescription | None]:
    """The plant in the file at ``path`` and, for a ``fieldloop.plant/2`` file, its description
    (None for format 1). Size bounded and strict JSON for both formats."""
    try:
        document = read_plant_document(path)
    except PlantFileError as exc:
        raise PlantModelError(exc.field, exc.reason) from exc
    return plant_from_document(document, source=str(path))


def plant_from_document(document: Any, source: str = "") -> tuple[LinearPlant, PlantDescription | None]:
    """:func:`load_plant` on a parsed document."""
    if not (isinstance(document, dict) and document.get("format") == FORMAT_V2):
        return parse_plant(document), None
    try:
        desc = parse_plant_description(document, source=source)
    except PlantFileError as exc:
        raise PlantModelError(exc.field, exc.reason) from exc
    return plant_from_description(desc, document), desc


def plant_from_description(desc: PlantDescription, document: dict[str, Any] | None = None) -> LinearPlant:
    """The :class:`LinearPlant` of a description, with the LMI fields of its file ``document``
    (None: the format's defaults): a linear one with its delays as states (module docstring),
    a callable one linearized at its operating point (:func:`linearize_described`)."""
    if not isinstance(desc.dynamics, LinearDynamics):
        lm = linearize_described(desc)
        fields = _lmi_fields(document or {}, len(desc.state_names), len(desc.inputs), len(desc.outputs), [])
        return make_plant(
            desc.name, lm.A, lm.B, lm.C, lm.D, time="continuous", state_names=desc.state_names,
            input_names=[s.name for s in desc.inputs], output_names=[s.name for s in desc.outputs], **fields,
        )
    dyn, state_names = delay_states(desc)
    n = len(desc.state_names)
    # Which input (j) or output (p + i) each delay state delays, in delay_states' order.
    delayed = [j for j, s in enumerate(desc.inputs) for _ in range(s.delay)]
    delayed += [len(desc.inputs) + i for i, s in enumerate(desc.outputs) for _ in range(s.delay)]
    fields = _lmi_fields(document or {}, n, len(desc.inputs), len(desc.outputs), delayed)
    return make_plant(
        desc.name, dyn.A, dyn.B, dyn.C, dyn.D, time=dyn.time,
        Ts=desc.Ts if dyn.time == "discrete" else None, state_names=state_names,
        input_names=[s.name for s in desc.inputs], output_names=[s.name for s in desc.outputs],
        **fields,
    )


# A callable plant's (x0, u0) must be a steady state: at most this drift per sample, relative to
# the state's size, and outputs within this fraction of their range of the declared y0.
STEADY_STATE_TOLERANCE = 1e-6
OUTPUT_TOLERANCE = 1e-4


def linearize_described(desc: PlantDescription) -> LinearModel:
    """The continuous linearization of a callable description at (x0, u0), after checking that
    (x0, u0) is a steady state whose outputs are the declared ``y0``."""
    try:
        model = continuous_model(desc)
        point = model.operating_point()
        lm = linearize(model, point)
    except PlantFileError as exc:  # a module:function that does not resolve
        raise PlantModelError(exc.field, exc.reason) from exc
    except (PlantDynamicsError, LinearizationError) as exc:
        raise PlantModelError("$.dynamics", str(exc)) from exc
    size = max(1.0, float(np.max(np.abs(desc.x0))))
    if point.residual * desc.Ts > STEADY_STATE_TOLERANCE * size:
        raise PlantModelError("$.x0", f"(x0, u0) is not a steady state: max |dx/dt| = {point.residual:.3g} per s "
                              f"(drift {point.residual * desc.Ts:.3g} per sample of {desc.Ts:g} s)")
    for i, (signal, y) in enumerate(zip(desc.outputs, point.y)):
        if abs(y - signal.nominal) > OUTPUT_TOLERANCE * (signal.maximum - signal.minimum):
            raise PlantModelError(f"$.outputs[{i}].y0", f"declared {signal.nominal!r}, but the output function "
                                  f"gives {y!r} {signal.unit} at (x0, u0)".rstrip())
    return lm


def _lmi_fields(document: dict[str, Any], n: int, m: int, p: int, delayed: list[int]) -> dict[str, Any]:
    """``make_plant``'s G, H, subsystems, structure and disturbance from a format-2 document,
    extended over the delay states (``delayed[k]``: input j, or output ``m + i``, that delay
    state ``n + k`` belongs to)."""
    extra = len(delayed)
    fields: dict[str, Any] = {}
    if "subsystems" in document:
        subsystems = _subsystems(document["subsystems"])
        _check_partition(subsystems, n, m, p)
        owner = {}
        for i, s in enumerate(subsystems):
            owner.update({("u", j): i for j in s.inputs})
            owner.update({("y", k): i for k in s.outputs})
        added: list[list[int]] = [[] for _ in subsystems]
        for k, signal in enumerate(delayed):
            key = ("u", signal) if signal < m else ("y", signal - m)
            added[owner[key]].append(n + k)
        fields["subsystems"] = tuple(
            Subsystem(tuple(s.states) + tuple(add), s.inputs, s.outputs) for s, add in zip(subsystems, added))
    if "G" in document:
        fields["G"] = _pad(_matrix(document["G"], "$.G"), rows=extra, n=n)
    if "H" in document:
        fields["H"] = tuple(_pad(h, cols=extra, n=n) for h in _matrix_list(document["H"], "$.H"))
    if "structure" in document:
        fields["structure"] = _matrix(document["structure"], "$.structure", mask=True)
    if "disturbance" in document:
        channel = _disturbance_fields(document["disturbance"])
        if "Bw" in channel:
            channel["Bw"] = _pad(channel["Bw"], rows=extra, n=n)
        if "Cz" in channel:
            channel["Cz"] = _pad(channel["Cz"], cols=extra, n=n)
        fields["disturbance"] = channel
    return fields


def _pad(M: np.ndarray, n: int, rows: int = 0, cols: int = 0) -> np.ndarray:
    """``M`` with zero rows (or columns) for the delay states when it has one per model state;
    any other shape is passed on for make_plant to refuse with its path."""
    if rows and M.shape[0] == n:
        return np.vstack([M, np.zeros((rows, M.shape[1]))])
    if cols and M.ndim == 2 and M.shape[1] == n:
        return np.hstack([M, np.zeros((M.shape[0], cols))])
    return M


def parse_plant(document: Any) -> LinearPlant:
    """Validate a parsed plant document::

        {"format": "fieldloop.plant/1", "name": str, "time": "continuous" | "discrete",
         "Ts": s (discrete only), "A", "B", "C": matrices (lists of rows),
         "D": p x m (default zeros), "G": n x r (default identity; only with H),
         "H": [r_i x n per subsystem] (default: derived from A),
         "subsystems": [{"states", "inputs", "outputs": [0-based indices]}] (default: one),
         "structure": m x p of 0/1 (default: block diagonal by subsystems),
         "state_names", "input_names", "output_names": [str] (default x1.., u1.., y1..),
         "disturbance": {"Bw": n x q, "Cz": r x n, "Dzw": r x q (default zeros),
                         "K0": m x p (default zeros)} (optional)}
    """
    if not isinstance(document, dict):
        raise PlantModelError("$", f"must be an object, got {type(document).__name__}")
    fmt = document.get("format")
    if fmt != FORMAT:
        raise PlantModelError("$.format", f"unknown format {fmt!r}; this reader reads {FORMAT!r}")
    _check_fields(document, _REQUIRED, _OPTIONAL, "$")
    name = document["name"]
    if not isinstance(name, str) or not name:
        raise PlantModelError("$.name", "must be a non-empty string")
    return make_plant(
        name,
        _matrix(document["A"], "$.A"),
        _matrix(document["B"], "$.B"),
        _matrix(document["C"], "$.C"),
        None if "D" not in document else _matrix(document["D"], "$.D"),
        G=None if "G" not in document else _matrix(document["G"], "$.G"),
        H=None if "H" not in document else _matrix_list(document["H"], "$.H"),
        subsystems=None if "subsystems" not in document else _subsystems(document["subsystems"]),
        structure=None if "structure" not in document else _matrix(document["structure"], "$.structure", mask=True),
        time=_string(document["time"], "$.time"),
        Ts=None if "Ts" not in document else _number(document["Ts"], "$.Ts"),
        state_names=_names(document, "state_names"),
        input_names=_names(document, "input_names"),
        output_names=_names(document, "output_names"),
        disturbance=None if "disturbance" not in document else _disturbance_fields(document["disturbance"]),
    )


def _check_fields(obj: dict, required: tuple[str, ...], optional: tuple[str, ...], path: str) -> None:
    for key in required:
        if key not in obj:
            raise PlantModelError(f"{path}.{key}", "missing field")
    for key in obj:
        if key not in required + optional:
            raise PlantModelError(f"{path}.{key}", "unknown field")


def _disturbance_fields(value: Any) -> dict[str, np.ndarray]:
    if not isinstance(value, dict):
        raise PlantModelError("$.disturbance", f"must be an object, got {type(value).__name__}")
    _check_fields(value, _DISTURBANCE_REQUIRED, _DISTURBANCE_OPTIONAL, "$.disturbance")
    return {key: _matrix(v, f"$.disturbance.{key}") for key, v in value.items()}


def plant_document(plant: LinearPlant) -> dict[str, Any]:
    """The file form of ``plant``; :func:`parse_plant` of it gives the same plant back.

    A plant whose H was derived is written with its nominal A and no H or G, so that reading
    it derives them again.
    """
    doc: dict[str, Any] = {"format": FORMAT, "name": plant.name, "time": plant.time}
    if plant.Ts is not None:
        doc["Ts"] = plant.Ts
    doc.update(A=plant.A_nominal.tolist(), B=plant.B.tolist(), C=plant.C.tolist(), D=plant.D.tolist())
    if not plant.derived_h:
        doc.update(G=plant.G.tolist(), H=[h.tolist() for h in plant.H])
    doc["subsystems"] = [
        {key: [int(k) for k in getattr(s, key)] for key in _SUBSYSTEM_FIELDS} for s in plant.subsystems
    ]
    if plant.structure is not None:
        doc["structure"] = plant.structure.astype(int).tolist()
    doc.update(
        state_names=list(plant.state_names), input_names=list(plant.input_names),
        output_names=list(plant.output_names),
    )
    if plant.disturbance is not None:
        d = plant.disturbance
        doc["disturbance"] = {"Bw": d.Bw.tolist(), "Cz": d.Cz.tolist(), "Dzw": d.Dzw.tolist(), "K0": d.K0.tolist()}
    return doc


def dump_plant_file(plant: LinearPlant, path: str | Path) -> None:
    """Write ``plant`` as a ``fieldloop.plant/1`` file (numbers as Python's shortest repr)."""
    text = json.dumps(plant_document(plant), indent=1, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlantModelError(path, f"must be a number, got {type(value).__name__}")
    try:
        out = float(value)
    except OverflowError:
        raise PlantModelError(path, "integer too large for a float") from None
    if not math.isfinite(out):
        raise PlantModelError(path, f"non-finite number {value!r}")
    return out


def _string(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise PlantModelError(path, f"must be a string, got {type(value).__name__}")
    return value


def _matrix(value: Any, path: str, mask: bool = False) -> np.ndarray:
    """A list of equally long rows of finite numbers (``[]`` is a matrix with no rows)."""
    if not isinstance(value, list):
        raise PlantModelError(path, "must be a list of rows (a list of lists of numbers)")
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise PlantModelError(f"{path}[{i}]", "must be a list of numbers")
        if rows and len(row) != len(rows[0]):
            raise PlantModelError(f"{path}[{i}]", f"expected {len(rows[0])} entries like row 0, got {len(row)}")
        rows.append([_entry(v, f"{path}[{i}][{j}]", mask) for j, v in enumerate(row)])
    return np.array(rows, dtype=float).reshape(len(rows), len(rows[0]) if rows else 0)


def _entry(value: Any, path: str, mask: bool) -> float:
    number = _number(value, path)
    if mask and number not in (0.0, 1.0):
        raise PlantModelError(path, f"must be 0 or 1, got {value!r}")
    return number


def _matrix_list(value: Any, path: str) -> tuple[np.ndarray, ...]:
    if not isinstance(value, list):
        raise PlantModelError(path, "must be a list of matrices, one per subsystem")
    return tuple(_matrix(h, f"{path}[{i}]") for i, h in enumerate(value))


def _subsystems(value: Any) -> tuple[Subsystem, ...]:
    if not isinstance(value, list):
        raise PlantModelError("$.subsystems", "must be a list of {states, inputs, outputs} objects")
    out = []
    for i, entry in enumerate(value):
        path = f"$.subsystems[{i}]"
        if not isinstance(entry, dict):
            raise PlantModelError(path, f"must be an object, got {type(entry).__name__}")
        for key in _SUBSYSTEM_FIELDS:
            if key not in entry:
                raise PlantModelError(f"{path}.{key}", "missing field")
        for key in entry:
            if key not in _SUBSYSTEM_FIELDS:
                raise PlantModelError(f"{path}.{key}", "unknown field")
        for key in _SUBSYSTEM_FIELDS:
            if not isinstance(entry[key], list):
                raise PlantModelError(f"{path}.{key}", "must be a list of 0-based indices")
        # Index types and ranges are checked with the partition (same paths, code or file).
        out.append(Subsystem(*(tuple(entry[key]) for key in _SUBSYSTEM_FIELDS)))
    return tuple(out)


def _names(document: dict[str, Any], key: str) -> tuple[str, ...]:
    """The listed names; () (the x1.. defaults) only when the field is absent."""
    if key not in document:
        return ()
    value, path = document[key], f"$.{key}"
    if not isinstance(value, list) or not value:
        raise PlantModelError(path, "must be a non-empty list of strings (omit it for the defaults)")
    return tuple(value)
