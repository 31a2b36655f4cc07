"""Plants for the described-plant tests, and the runtime's side of their bus."""

from __future__ import annotations

from collections.abc import Mapping

import can
import numpy as np

from protocol.bus_contract import BusContract
from protocol.codec import MessageCodec
from protocol.plant_file import CallableDynamics, LinearDynamics, PlantDescription, PlantSignal


def linear_2x2() -> PlantDescription:
    """Continuous, lower triangular so its step response has a closed form (see the tests):
    dx1 = -0.5 dx1 + du1, dx2 = 0.2 dx1 - 0.25 dx2 + 0.5 du2, y = y0 + dx + (0, 0.1 du2)."""
    return PlantDescription(
        name="triangular_2x2",
        Ts=1.0,
        inputs=(PlantSignal("u1", "kg/s", 0.0, 5.0, 1.0), PlantSignal("u2", "kg/s", 0.0, 5.0, 2.0)),
        outputs=(PlantSignal("y1", "m", 0.0, 10.0, 3.0), PlantSignal("y2", "m", 0.0, 10.0, 4.0)),
        x0=np.zeros(2),
        state_names=("x1", "x2"),
        dynamics=LinearDynamics(
            A=np.array(((-0.5, 0.0), (0.2, -0.25))),
            B=np.array(((1.0, 0.0), (0.0, 0.5))),
            C=np.eye(2),
            D=np.array(((0.0, 0.0), (0.0, 0.1))),
            time="continuous",
        ),
    )


def delayed_discrete(input_delay: int = 2, output_delay: int = 3) -> PlantDescription:
    """Discrete, diagonal: x1(k+1) = 0.5 x1(k) + du1(k - d_in), x2(k+1) = 0.8 x2(k) + du2(k),
    y1 = x1, y2 = x2 reported ``output_delay`` samples late; Ts = 2 s."""
    return PlantDescription(
        name="delayed_2x2",
        Ts=2.0,
        inputs=(PlantSignal("u1", "", -5.0, 5.0, 0.0, delay=input_delay), PlantSignal("u2", "", -5.0, 5.0, 0.0)),
        outputs=(PlantSignal("y1", "", -20.0, 20.0, 0.0), PlantSignal("y2", "", -20.0, 20.0, 0.0, delay=output_delay)),
        x0=np.zeros(2),
        state_names=("x1", "x2"),
        dynamics=LinearDynamics(
            A=np.diag((0.5, 0.8)), B=np.eye(2), C=np.eye(2), D=np.zeros((2, 2)), time="discrete"
        ),
    )


def two_tanks(dynamics: str = "tests.simplant.two_tanks:dynamics",
              output: str = "tests.simplant.two_tanks:output") -> PlantDescription:
    """The cascade of tests/simplant/two_tanks.py at its operating point; Ts = 2 s."""
    return PlantDescription(
        name="two_tanks",
        Ts=2.0,
        inputs=(PlantSignal("Inflow", "m3/s", 0.0, 0.2, 0.05), PlantSignal("Valve", "1", 0.0, 1.0, 0.5)),
        outputs=(PlantSignal("Level1", "m", 0.0, 2.0, 0.25), PlantSignal("Level2", "m", 0.0, 4.0, 1.0)),
        x0=np.array((0.25, 1.0)),
        state_names=("h1", "h2"),
        dynamics=CallableDynamics(dynamics, output),
    )


class Controller:
    """The runtime's side of a described plant's bus: E2E-protected commands out, sensor,
    feedback and heartbeat frames in, everything by plant signal name."""

    def __init__(self, bus: can.BusABC, db, desc: PlantDescription, contract: BusContract):
        self.bus = bus
        self.desc = desc
        self._commands = _by_message(db, contract.actuators, [s.name for s in desc.inputs])
        self._sensors = _by_message(db, contract.sensors, [s.name for s in desc.outputs])
        fb = [(q, s.name) for q, s in zip(contract.feedback, desc.inputs) if q]
        self._feedback = _by_message(db, [q for q, _ in fb], [n for _, n in fb])
        self._counter = 0
        self.frames: list[can.Message] = []  # every frame received, in order

    def command(self, values: Mapping[str, float]) -> np.ndarray:
        """Send a command for every input (``values`` by input name, the others at u0);
        returns the inputs as the plant decodes them."""
        decoded = dict(zip([s.name for s in self.desc.inputs], self.desc.u0))
        for codec, slots in self._commands:
            payload = {signal: float(values.get(name, decoded[name])) for signal, name in slots}
            frame = codec.encode(payload, self._counter)
            decoded.update((name, codec.decode(frame)[signal]) for signal, name in slots)
            self.bus.send(can.Message(arbitration_id=codec.frame_id, data=frame, is_extended_id=False))
        self._counter += 1
        return np.array([decoded[s.name] for s in self.desc.inputs])

    def receive(self) -> list[can.Message]:
        """The frames that arrived since the last call (also appended to ``frames``)."""
        out = []
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            out.append(msg)
        self.frames += out
        return out

    def readings(self, frames: list[can.Message]) -> dict[str, float]:
        """Sensor values by output name, from the last sensor frames among ``frames``."""
        return self._decode(self._sensors, frames)

    def feedback(self, frames: list[can.Message]) -> dict[str, float]:
        """Feedback positions by input name, from the last feedback frames among ``frames``."""
        return self._decode(self._feedback, frames)

    @staticmethod
    def _decode(messages, frames: list[can.Message]) -> dict[str, float]:
        out = {}
        for codec, slots in messages:
            last = [f for f in frames if f.arbitration_id == codec.frame_id]
            if last:
                values = codec.decode(bytes(last[-1].data))
                out.update((name, values[signal]) for signal, name in slots)
        return out


def _by_message(db, qualified: list[str], names: list[str]) -> list[tuple[MessageCodec, list[tuple[str, str]]]]:
    grouped: dict[str, list[tuple[str, str]]] = {}
    for q, name in zip(qualified, names):
        message, _, signal = q.partition(".")
        grouped.setdefault(message, []).append((signal, name))
    return [(MessageCodec(db, message), slots) for message, slots in grouped.items()]
