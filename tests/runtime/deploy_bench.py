"""A plant and a runtime over a virtual CAN bus in virtual time, stepped by the test, with a
Zenoh link on a free loopback port: the bench the deployment tests share."""

import threading
from pathlib import Path

import can

from fieldloop.remote import RuntimeClient
from protocol.coefficients import load_coefficients
from runtime.can_io import CanIO
from runtime.clock import VirtualClock
from runtime.executor import Executor
from runtime.io_map import runtime_io
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from runtime.zenoh_link import ZenohLink
from simplant.node import LoadStep, PlantNode, Scenario
from tests.conftest import free_port

PI = Path(__file__).resolve().parents[2] / "examples" / "boiler_pi.json"


class DeployBench:
    """The shipped PI as controller ``name``; ``scenario`` the plant's (default: the main job's
    30 kpph step at minute 10); ``zenoh`` False for a bench without a link."""

    def __init__(self, db, channel: str, cycles: int = 400, zenoh: bool = True, name: str = "pi",
                 scenario: Scenario = Scenario((LoadStep(600.0, 30.0),)), bench: str = "test",
                 timeout_s: float = 10.0):
        self.db = db
        self.timeout_s = timeout_s
        self.buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
        self.plant = PlantNode(self.buses[0], db, scenario=scenario)
        rio = runtime_io(db)
        self.sup = Supervisor(rio, {name: load_coefficients(PI, db=db)})
        self.log = CycleLog(cycles, [n.split(".", 1)[1] for n in rio.inputs], list(rio.outputs))
        self.executor = Executor(self.sup, CanIO(self.buses[1], db, rio), VirtualClock(self.plant.advance_to),
                                 self.log)
        self.link = self.client = None
        if zenoh:
            port = free_port()
            self.link = ZenohLink(self.sup, db, bench, listen=[f"tcp/127.0.0.1:{port}"])
            self.client = RuntimeClient(bench, connect=[f"tcp/127.0.0.1:{port}"], timeout_s=timeout_s)

    def step(self, n: int = 1) -> None:
        self.executor.run(n)

    def ask_during_cycles(self, request) -> dict:
        """Send a request that needs the loop (from a thread); step exactly one cycle once it
        is queued, so the cycle of its effect is deterministic."""
        answer = {}
        thread = threading.Thread(target=lambda: answer.update(request()))
        thread.start()
        while self.sup.pending() == 0 and thread.is_alive():
            thread.join(0.001)
        if thread.is_alive():
            self.step(1)
        thread.join(self.timeout_s)
        return answer

    def close(self) -> None:
        if self.client:
            self.client.close()
            self.link.close()
        for bus in self.buses:
            bus.shutdown()
