"""Linear described plants on the bus, in deviation variables about (x0, u0, y0).

**Continuous** (:class:`LinearContinuousNode`): integrated exactly. With the input held over
an interval of ``h`` seconds (zero-order hold, as the actuator holds it)::

    dx(t + h) = Phi(h) dx(t) + Gamma(h) du,   [Phi Gamma; 0 I] = expm([A B; 0 0] h)

which has no step-size error and no stability limit (a stiff plant with a pole far faster
than the exchange rate costs nothing extra, where RK4 would need h |lambda| < 2.8), and is
the discretization design/ uses, so the simulated plant and a design check agree. ``Phi`` and
``Gamma`` are computed once per distinct interval length and cached: exchanges come at a
fixed period, so there are few. Lengths equal to 9 significant digits share one entry, the
exponential of the rounded length: exchange times computed as ``k Ts`` make ``(k + 1) Ts -
k Ts`` differ in its last bits from one k to the next (by more as k grows), and treating
them as one costs a timing error of at most 5e-9 of the interval, far below any clock's.

**Discrete** (:class:`LinearDiscreteNode`): steps exactly at the multiples of ``Ts``. The
input held over ``[k Ts, (k + 1) Ts)`` is ``u(k)`` (the command sent at the exchange at
``k Ts`` acts from ``k Ts`` on, as in the runtime's virtual time); at ``(k + 1) Ts`` the state
becomes ``x(k + 1) = A x(k) + B u_d(k)``. Input ``j`` reaches the plant ``inputs[j].delay``
samples late and output ``i`` is reported ``outputs[i].delay`` samples late (fixed-length
FIFOs, :class:`~simplant.delay_line.DelayLines`). Between samples the output holds
``y(k) = y0 + C x(k) + D u_d(k)``, with ``u(k)`` the input applied now until the sample
latches it.
"""

from __future__ import annotations

import math

import can
import numpy as np
import scipy.linalg
from cantools.database.can import Database

from protocol.bus_contract import BusContract
from protocol.plant_file import LinearDynamics, PlantDescription
from simplant.delay_line import DelayLines
from simplant.described_node import DescribedNode, NodeOptions
from simplant.model import ContinuousModel, OperatingPoint, Signal

_ZOH_ENTRIES = 32  # distinct interval lengths kept; a run uses a handful


class ZohCache:
    """``Phi(h)``, ``Gamma(h)`` of ``dx/dt = A dx + B du`` per interval length ``h`` (s)."""

    def __init__(self, A: np.ndarray, B: np.ndarray):
        self._A, self._B = A, B
        self._entries: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def __call__(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        key = float(f"{h:.9g}")
        entry = self._entries.get(key)
        if entry is None:
            if len(self._entries) >= _ZOH_ENTRIES:
                self._entries.pop(next(iter(self._entries)))  # oldest first
            entry = self._entries[key] = zoh(self._A, self._B, key)
        return entry


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi = e^(A h)`` and ``Gamma = integral_0^h e^(A s) ds B``, one matrix exponential."""
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A, B
    E = scipy.linalg.expm(block * h)
    return E[:n, :n].copy(), E[:n, n:].copy()


def _linear(desc: PlantDescription, time: str) -> LinearDynamics:
    dyn = desc.dynamics
    if not isinstance(dyn, LinearDynamics) or dyn.time != time:
        raise ValueError(f"plant {desc.name!r} is not a linear {time}-time plant")
    return dyn


class LinearContinuousNode(DescribedNode):
    """A continuous linear plant, integrated exactly between input changes (module docstring)."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        desc: PlantDescription,
        contract: BusContract,
        options: NodeOptions = NodeOptions(),
    ):
        self._lin = _linear(desc, "continuous")
        self._zoh = ZohCache(np.asarray(self._lin.A, float), np.asarray(self._lin.B, float))
        self.dx = np.zeros(len(desc.state_names))  # state deviation from x0
        super().__init__(bus, db, desc, contract, options)

    @property
    def x(self) -> np.ndarray:
        """The state, absolute."""
        return self.description.x0 + self.dx

    def _integrate_piece(self, t: float) -> None:
        h = t - self.t
        if h <= 0:
            return
        phi, gamma = self._zoh(h)
        self.dx = phi @ self.dx + gamma @ (self.plant_inputs(self.t) - self._u0)

    def _model_outputs(self) -> np.ndarray:
        du = self.plant_inputs(self.t) - self._u0
        return self._y0 + self._lin.C @ self.dx + self._lin.D @ du


class LinearDiscreteNode(DescribedNode):
    """A discrete linear plant with whole-sample input and output delays (module docstring)."""

    def __init__(
        self,
        bus: can.BusABC,
        db: Database,
        desc: PlantDescription,
        contract: BusContract,
        options: NodeOptions = NodeOptions(),
    ):
        self._lin = _linear(desc, "discrete")
        self.Ts = float(desc.Ts)
        self._eps = 1e-9 * self.Ts  # exchange times computed elsewhere land a hair off k Ts
        self.dx = np.zeros(len(desc.state_names))  # x(k) - x0
        self.k = 0  # the sample the state belongs to
        self._latched: np.ndarray | None = None  # u(k) - u0 once the sample's input is known
        self._input_delays = DelayLines([s.delay for s in desc.inputs])
        self._output_delays = DelayLines([s.delay for s in desc.outputs])
        super().__init__(bus, db, desc, contract, options)

    @property
    def x(self) -> np.ndarray:
        """The state x(k), absolute."""
        return self.description.x0 + self.dx

    def start_at(self, t: float) -> None:
        super().start_at(t)
        self.k = math.floor(t / self.Ts + 1e-9)
        self._latched = None

    def _integrate_piece(self, t: float) -> None:
        while True:
            if self._latched is None and self.k * self.Ts < t - self._eps:
                self._latched = self.plant_inputs(self.k * self.Ts) - self._u0  # held from k Ts on
            if self._latched is None or (self.k + 1) * self.Ts > t + self._eps:
                return
            self._sample()

    def _sample(self) -> None:
        """Sample k is over: x(k + 1) from x(k) and the latched input."""
        du = self._input_delays.delayed(self._latched)
        self._output_delays.push(self._lin.C @ self.dx + self._lin.D @ du)
        self._input_delays.push(self._latched)
        self.dx = self._lin.A @ self.dx + self._lin.B @ du
        self.k += 1
        self._latched = None

    def _model_outputs(self) -> np.ndarray:
        now = self._latched if self._latched is not None else self.plant_inputs(self.t) - self._u0
        du = self._input_delays.delayed(now)
        return self._y0 + self._output_delays.delayed(self._lin.C @ self.dx + self._lin.D @ du)


class LinearContinuousModel(ContinuousModel):
    """A continuous linear description as a :class:`~simplant.model.ContinuousModel` in
    absolute variables: ``f = A (x - x0) + B (u - u0)``, ``h = y0 + C (x - x0) + D (u - u0)``;
    no disturbances."""

    def __init__(self, desc: PlantDescription):
        self._lin = _linear(desc, "continuous")
        self._desc = desc
        self.name = desc.name
        self.states = tuple(Signal(n, "") for n in desc.state_names)
        self.inputs = tuple(Signal(s.name, s.unit, s.description) for s in desc.inputs)
        self.disturbances = ()
        self.outputs = tuple(Signal(s.name, s.unit, s.description) for s in desc.outputs)

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self._lin.A @ (x - self._desc.x0) + self._lin.B @ (u - self._desc.u0)

    def h(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self._desc.y0 + self._lin.C @ (x - self._desc.x0) + self._lin.D @ (u - self._desc.u0)

    def operating_point(self) -> OperatingPoint:
        x0, u0 = self._desc.x0, self._desc.u0
        residual = float(np.max(np.abs(self.f(x0, u0, np.zeros(0))), initial=0.0))
        return OperatingPoint(tuple(map(float, x0)), tuple(map(float, u0)), (), tuple(map(float, self._desc.y0)), residual)
