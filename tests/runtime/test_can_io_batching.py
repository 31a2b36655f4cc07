"""On a bus that gathers a cycle's frames (runtime.bus.CycleBatchingBus), the CAN adapter ends
each cycle's writing with one ``end_of_cycle``: after the actuator, status and heartbeat frames
of a write, and right after a SYNC (the plant waits for it); on any other bus nothing is called."""

import can
import numpy as np
import pytest

from fieldloop.buslog import TappedBus
from protocol.database import load_database
from runtime.bus import CycleBatchingBus
from runtime.can_io import CanIO
from runtime.inproc_bus import InProcNetwork
from runtime.io_map import runtime_io

DB = load_database()
RIO = runtime_io(DB)


class GatheringBus:
    """Holds what is sent until ``end_of_cycle``, and records each batch put on the wire."""

    def __init__(self, wire: can.BusABC):
        self._wire, self._held = wire, []
        self.batches: list[list[int]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._held.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._wire.recv(timeout=timeout)

    def end_of_cycle(self) -> None:
        self.batches.append([m.arbitration_id for m in self._held])
        for msg in self._held:
            self._wire.send(msg)
        self._held = []

    def shutdown(self) -> None:
        self._wire.shutdown()


@pytest.fixture
def network():
    net = InProcNetwork()
    yield net
    net.shutdown()


def _adapter(network: InProcNetwork) -> tuple[CanIO, GatheringBus, can.BusABC]:
    bus = GatheringBus(network.open("ch"))
    assert isinstance(bus, CycleBatchingBus)
    return CanIO(bus, DB, RIO), bus, network.open("ch")


def _write(io: CanIO, cycle: int) -> None:
    m = len(RIO.outputs)
    io.write(RIO.output_range[:, 0].copy(), np.ones(m, dtype=np.int8), np.zeros(m, dtype=np.int64), cycle)


def test_a_write_is_one_batch_of_the_actuator_status_and_heartbeat_frames(network):
    io, bus, plant = _adapter(network)
    _write(io, 0)
    _write(io, 1)
    ids = [DB.get_message_by_name(n).frame_id for n in ("BoilerActuators", "RuntimeStatus", "Heartbeat_Runtime")]
    assert bus.batches == [ids, ids]
    received = []
    while (msg := plant.recv(timeout=0.0)) is not None:
        received.append(msg.arbitration_id)
    assert received == ids + ids  # everything sent reached the wire, in order


def test_a_sync_goes_on_the_wire_at_once(network):
    io, bus, plant = _adapter(network)
    io.send_sync(7)
    assert bus.batches == [[DB.get_message_by_name("Sync").frame_id]]
    assert plant.recv(timeout=0.0).data == bytes([7])


def test_a_plain_bus_is_not_a_batching_one(network):
    assert not isinstance(network.open("ch"), CycleBatchingBus)


def test_a_capture_tap_over_a_batching_bus_still_ends_each_cycle(network, tmp_path):
    bus = GatheringBus(network.open("ch"))
    tapped = TappedBus(bus, [tmp_path / "bus.log"])
    io = CanIO(tapped, DB, RIO)
    _write(io, 0)
    _write(io, 1)
    tapped.shutdown()
    assert len(bus.batches) == 2 and all(len(b) == 3 for b in bus.batches)


def test_a_capture_tap_over_a_bus_that_takes_bytes_captures_what_the_adapter_sends(network, tmp_path):
    tapped = TappedBus(network.open("ch"), [tmp_path / "bus.log"])
    plant = network.open("ch")
    io = CanIO(tapped, DB, RIO)
    _write(io, 0)
    tapped.shutdown()
    sent = [line.split()[2].split("#")[0] for line in (tmp_path / "bus.log").read_text().splitlines()]
    ids = [f"{DB.get_message_by_name(n).frame_id:03X}" for n in ("BoilerActuators", "RuntimeStatus", "Heartbeat_Runtime")]
    assert sent == ids  # captured, as sent
    received = []
    while (msg := plant.recv(timeout=0.0)) is not None:
        received.append(msg.arbitration_id)
    assert [f"{i:03X}" for i in received] == ids  # and on the wire
