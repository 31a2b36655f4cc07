"""Fault injection for a plant node: what fails, when, in plant time.

Each :class:`FaultWindow` is active for ``start_s <= t < end_s`` (``end_s`` None: to the end).
Kinds, and what a real installation would show:

``sensor_fail``      one transmitter dies: its value reads at the bottom of its range
                     (NAMUR NE 43 failure current), frames keep coming
``sensor_frozen``    one transmitter's value freezes, frames keep coming (counter counts)
``frame_loss``       the sensor node goes silent: no sensor and no feedback frames
``frame_frozen``     a hung gateway repeats the last sensor frame byte for byte
``corrupt``          sensor frames get one payload bit flipped with probability ``rate``
``actuator_stuck``   one actuator ignores its commands: it stays where it was, or moves to
                     ``position``; its feedback reports where it really is
``output_frozen``    the loop's output freezes (the actuator holds its last value): an
                     ``actuator_stuck`` at the last position, the loop-failure case of the
                     independent-design studies
"""

from __future__ import annotations

from dataclasses import dataclass

KINDS = ("sensor_fail", "sensor_frozen", "frame_loss", "frame_frozen", "corrupt", "actuator_stuck",
         "output_frozen")
_TARGETED = ("sensor_fail", "sensor_frozen", "actuator_stuck", "output_frozen")


@dataclass(frozen=True)
class FaultWindow:
    kind: str
    start_s: float
    end_s: float | None = None
    target: str | None = None  # sensor or actuator signal name, for targeted kinds
    rate: float = 0.0  # corrupt: probability per frame
    position: float | None = None  # actuator_stuck: where it sticks (None: where it is)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"fault kind {self.kind!r} unknown; known: {', '.join(KINDS)}")
        if self.kind in _TARGETED and not self.target:
            raise ValueError(f"fault {self.kind} needs a target signal")
        if self.end_s is not None and not self.end_s > self.start_s:
            raise ValueError(f"fault {self.kind}: end {self.end_s} s must be after start {self.start_s} s")
        if self.kind == "corrupt" and not 0 < self.rate <= 1:
            raise ValueError(f"fault corrupt: rate must be in (0, 1], got {self.rate}")

    def active(self, t: float) -> bool:
        return self.start_s <= t and (self.end_s is None or t < self.end_s)


@dataclass(frozen=True)
class FaultSchedule:
    windows: tuple[FaultWindow, ...] = ()
    seed: int = 0  # for the corruption draws: a drill is reproducible

    def quiet(self, t: float) -> bool:
        """No fault is active at ``t`` (one pass over the windows; a node asks this first and
        looks up each kind only when it is False)."""
        return not any(w.active(t) for w in self.windows)

    def _any(self, kind: str, t: float, target: str | None = None) -> FaultWindow | None:
        for w in self.windows:
            if w.kind == kind and w.active(t) and (target is None or w.target == target):
                return w
        return None

    def sensor_failed(self, name: str, t: float) -> bool:
        return self._any("sensor_fail", t, name) is not None

    def sensor_frozen(self, name: str, t: float) -> bool:
        return self._any("sensor_frozen", t, name) is not None

    def frame_lost(self, t: float) -> bool:
        return self._any("frame_loss", t) is not None

    def frame_frozen(self, t: float) -> bool:
        return self._any("frame_frozen", t) is not None

    def corruption_rate(self, t: float) -> float:
        w = self._any("corrupt", t)
        return w.rate if w else 0.0

    def actuator_held(self, name: str, t: float) -> bool:
        return (self._any("actuator_stuck", t, name) or self._any("output_frozen", t, name)) is not None

    def stuck_position(self, name: str, t: float) -> float | None:
        w = self._any("actuator_stuck", t, name)
        return w.position if w else None
