"""The plant-model description shared by design/ (linearization) and simplant/ (simulation).

A model is continuous time: ``dx/dt = f(x, u, d)``, ``y = h(x, u, d)`` with states ``x``,
manipulated inputs ``u``, measured disturbances ``d`` and outputs ``y``, all in the units
named by the model's signal lists. Design and simulation use the same ``f`` and ``h``, so a
linearization is always of the plant that is simulated.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Signal:
    """A named model variable with its unit."""

    name: str
    unit: str
    description: str = ""


@dataclass(frozen=True)
class OperatingPoint:
    """A steady state: ``f(x, u, d) = 0`` with outputs ``y = h(x, u, d)``."""

    x: tuple[float, ...]
    u: tuple[float, ...]
    d: tuple[float, ...]
    y: tuple[float, ...]
    residual: float  # max |f(x, u, d)| at this point, in state units per second

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (np.array(self.x), np.array(self.u), np.array(self.d), np.array(self.y))


class ContinuousModel(ABC):
    """A nonlinear continuous-time plant model."""

    name: str
    states: tuple[Signal, ...]
    inputs: tuple[Signal, ...]
    disturbances: tuple[Signal, ...]
    outputs: tuple[Signal, ...]

    @abstractmethod
    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """State derivative dx/dt in state units per second."""

    @abstractmethod
    def h(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Outputs in the units of ``outputs``."""

    @abstractmethod
    def operating_point(self) -> OperatingPoint:
        """The documented nominal operating point."""
