"""Nonlinear described plants: ``dynamics`` f(t, x, u) -> dx/dt and ``output`` g(x, u) -> y,
Python callables named ``"package.module:function"``, in absolute units.

The callables are resolved once, with importlib, and checked at the operating point (x0, u0)
for the right shapes. The node integrates with classic RK4 at a fixed step (default
``Ts / 20``; RK4 is stable for h |lambda| < 2.78 on a real pole, so the default holds for
poles up to 55 / Ts), the inputs held over each step as the actuators hold them, like the
boiler. A derivative or an output that is not finite stops the run with
:class:`PlantDynamicsError` instead of sending NaN to the transmitters.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np
from cantools.database.can import Database

from protocol.bus_contract import BusContract
from protocol.plant_file import CallableDynamics, PlantDescription, PlantFileError
from simplant.described_node import DescribedNode, NodeOptions
from simplant.model import ContinuousModel, OperatingPoint, Signal

DEFAULT_STEPS_PER_TS = 20


class PlantCallableError(PlantFileError):
    """A ``module:function`` field that does not name a callable; ``field`` is its JSON path
    (``$.dynamics`` or ``$.output``)."""


class PlantDynamicsError(RuntimeError):
    """The plant's callables failed: they raised, or returned a wrong shape or a non-finite value."""


def _called(fn: Callable, spec: str, *args):
    """``fn(*args)``; whatever the user's code raises (a wrong signature included) becomes a
    PlantDynamicsError naming the callable, never a traceback from deep inside a run."""
    try:
        return fn(*args)
    except Exception as exc:
        raise PlantDynamicsError(f"{spec} raised {type(exc).__name__}: {exc}") from exc


def resolve_callable(spec: str, field: str) -> Callable:
    """The callable ``spec`` (``"package.module:function"``) names; PlantCallableError for
    ``field`` when the form is wrong, the module is missing or fails to import, or the
    function is missing or not callable."""
    module_name, colon, function_name = spec.partition(":")
    if not colon or not module_name or not function_name or ":" in function_name:
        raise PlantCallableError(field, f"expected 'package.module:function', got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (module_name == exc.name or module_name.startswith(exc.name + ".")):
            raise PlantCallableError(field, f"no module {module_name!r} (from {spec!r}) on the Python path "
                                            f"(sys.path: the working directory, PYTHONPATH, installed packages)") from exc
        raise PlantCallableError(field, f"importing {module_name!r} failed: {exc}") from exc
    except Exception as exc:  # the module's own code failed: say which field led there
        raise PlantCallableError(field, f"importing {module_name!r} failed: {exc!r}") from exc
    try:
        function = getattr(module, function_name)
    except AttributeError:
        raise PlantCallableError(field, f"module {module_name!r} has no {function_name!r}") from None
    if not callable(function):
        raise PlantCallableError(field, f"{spec!r} is a {type(function).__name__}, not callable")
    return function


@dataclass(frozen=True)
class PlantCallables:
    """The resolved, checked callables of one description."""

    dynamics_spec: str
    output_spec: str
    dynamics: Callable
    output: Callable
    n_states: int
    n_outputs: int

    @classmethod
    def resolve(cls, desc: PlantDescription) -> PlantCallables:
        """Resolve ``desc``'s callables and check their shapes at (t = 0, x0, u0)."""
        dyn = desc.dynamics
        if not isinstance(dyn, CallableDynamics):
            raise ValueError(f"plant {desc.name!r} is not a callable (nonlinear) plant")
        out = cls(
            dyn.dynamics, dyn.output,
            resolve_callable(dyn.dynamics, "$.dynamics"), resolve_callable(dyn.output, "$.output"),
            len(desc.state_names), len(desc.outputs),
        )
        x0, u0 = np.asarray(desc.x0, float), desc.u0
        out.derivative(0.0, x0, u0)
        out.outputs(x0, u0)
        return out

    def derivative(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt at plant time ``t``, checked: shape (n,) and finite."""
        value = _called(self.dynamics, self.dynamics_spec, t, x, u)
        return _checked(value, self.n_states, self.dynamics_spec, "derivative", t, x, u)

    def outputs(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """y = g(x, u), checked: shape (p,) and finite."""
        return _checked(_called(self.output, self.output_spec, x, u), self.n_outputs, self.output_spec, "output",
                        None, x, u)

    def rk4_step(self, t: float, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """One classic RK4 step of ``h`` seconds from (t, x), ``u`` held."""
        k1 = self.derivative(t, x, u)
        k2 = self.derivative(t + 0.5 * h, x + (0.5 * h) * k1, u)
        k3 = self.derivative(t + 0.5 * h, x + (0.5 * h) * k2, u)
        k4 = self.derivative(t + h, x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _checked(value, n: int, spec: str, what: str, t: float | None, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    at = f"at t = {t} s, " if t is not None else "at "
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PlantDynamicsError(f"{spec} returned {value!r}, not a numeric {what} vector") from exc
    if arr.shape != (n,):
        raise PlantDynamicsError(f"{spec} returned a {what} of shape {arr.shape}, expected ({n},)")
    if not np.isfinite(arr).all():
        raise PlantDynamicsError(f"{spec} returned a non-finite {what} {arr.tolist()} {at}x = {x.tolist()}, u = {u.tolist()}")
    return arr


class CallableNode(DescribedNode):
    """A callable plant on a bus, RK4 at a fixed step of at most ``step_s`` seconds."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        desc: PlantDescription,
        contract: BusContract,
        options: NodeOptions = NodeOptions(),
        step_s: float | None = None,
    ):
        """``step_s``: the RK4 step, s (default ``Ts / 20``)."""
        self.step_s = desc.Ts / DEFAULT_STEPS_PER_TS if step_s is None else step_s
        if not self.step_s > 0:
            raise ValueError(f"integration step must be > 0 s, got {self.step_s}")
        self.callables = PlantCallables.resolve(desc)
        self.x = np.array(desc.x0, dtype=float)
        super().__init__(bus, db, desc, contract, options)

    def _integrate_piece(self, t: float) -> None:
        u = self.plant_inputs(self.t)
        while self.t < t - 1e-12:
            h = min(self.step_s, t - self.t)
            self.x = self.callables.rk4_step(self.t, self.x, u, h)
            self.t += h

    def _model_outputs(self) -> np.ndarray:
        return self.callables.outputs(self.x, self.plant_inputs(self.t))


class CallableModel(ContinuousModel):
    """A callable description as a :class:`~simplant.model.ContinuousModel`, for design/'s
    linearization: time invariant (f evaluated at t = 0), no disturbances, operating point
    (x0, u0) with ``y = g(x0, u0)`` and the residual ``max |f(0, x0, u0)|``."""

    def __init__(self, desc: PlantDescription):
        self.callables = PlantCallables.resolve(desc)
        self._desc = desc
        self.name = desc.name
        self.states = tuple(Signal(n, "") for n in desc.state_names)
        self.inputs = tuple(Signal(s.name, s.unit, s.description) for s in desc.inputs)
        self.disturbances = ()
        self.outputs = tuple(Signal(s.name, s.unit, s.description) for s in desc.outputs)

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.callables.derivative(0.0, x, u)

    def h(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self.callables.outputs(x, u)

    def operating_point(self) -> OperatingPoint:
        x0, u0 = np.asarray(self._desc.x0, float), self._desc.u0
        residual = float(np.max(np.abs(self.f(x0, u0, np.zeros(0))), initial=0.0))
        y0 = self.h(x0, u0, np.zeros(0))
        return OperatingPoint(tuple(map(float, x0)), tuple(map(float, u0)), (), tuple(map(float, y0)), residual)
