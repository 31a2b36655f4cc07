"""Where a ZenohBus puts a cycle's frames on the wire: one sample per cycle when its sender says
where cycles end (``batch_cycles``), one per frame otherwise, and never a frame held back for
good. The session is a stand-in that records puts: what is tested is what the bus hands Zenoh."""

import can
import numpy as np
import pytest

from protocol.zenoh_sample import MAX_FRAMES, decode_cycle
from runtime.bus import CycleBatchingBus
from runtime.can_io import CanIO
from runtime.io_map import runtime_io
from runtime.zenoh_bus import ZenohBus
from simplant.node import PlantNode

PLANT_KEY, RUNTIME_KEY = "fieldloop/zb/plant/cycle", "fieldloop/zb/runtime/cycle"


class _Publisher:
    def __init__(self, key, puts):
        self.key, self._puts = key, puts

    def put(self, payload, **_):
        self._puts.append((self.key, payload))

    def undeclare(self):
        pass


class _NoSamples:
    """A subscriber's channel that nothing arrives in."""

    def try_recv(self):
        return None


class _Subscriber:
    handler = _NoSamples()

    def undeclare(self):
        pass


class RecordingSession:
    """The parts of a zenoh.Session a ZenohBus uses; ``puts``: (key, payload) in order."""

    def __init__(self):
        self.puts: list[tuple[str, bytes]] = []
        self.subscribed: list[str] = []

    def declare_publisher(self, key, **_):
        return _Publisher(key, self.puts)

    def declare_subscriber(self, key, _callback):
        self.subscribed.append(key)
        return _Subscriber()


def _frames(puts):
    return [decode_cycle(key, payload).frames for key, payload in puts]


def _msg(frame_id, data=bytes(8)):
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def test_a_node_puts_on_its_cycle_key_and_listens_to_every_other_senders(db):
    session = RecordingSession()
    ZenohBus(session, db, "zb", "Runtime").send(_msg(0x200))
    assert [key for key, _ in session.puts] == [RUNTIME_KEY]
    assert sorted(session.subscribed) == ["fieldloop/zb/operator/cycle", PLANT_KEY]


def test_without_batching_every_frame_is_a_sample_at_once(db):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Plant")
    bus.send(_msg(0x100))
    bus.send(_msg(0x101))
    assert _frames(session.puts) == [((0x100, bytes(8)),), ((0x101, bytes(8)),)]
    bus.end_of_cycle()  # nothing gathered: nothing more to put
    assert len(session.puts) == 2


def test_a_batching_bus_puts_a_cycles_frames_as_one_sample_at_its_end(db):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Plant", batch_cycles=True)
    for frame_id, data in ((0x100, bytes(8)), (0x101, bytes(range(8))), (0x701, b"\x05")):
        bus.send(_msg(frame_id, data))
    assert session.puts == []
    bus.end_of_cycle()
    bus.end_of_cycle()  # an empty cycle puts nothing
    assert _frames(session.puts) == [((0x100, bytes(8)), (0x101, bytes(range(8))), (0x701, b"\x05"))]
    assert bus.samples_sent == 1


def test_each_sample_carries_the_next_sequence_number(db):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Plant", batch_cycles=True)
    for _ in range(3):
        bus.send(_msg(0x701, b"\x05"))
        bus.end_of_cycle()
    assert [decode_cycle(key, payload).seq for key, payload in session.puts] == [1, 2, 3]


def test_a_batch_that_reaches_its_bound_goes_out_without_waiting_for_the_cycles_end(db):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Plant", batch_cycles=True)
    for _ in range(MAX_FRAMES + 1):
        bus.send(_msg(0x100))
    assert [len(frames) for frames in _frames(session.puts)] == [MAX_FRAMES]
    bus.end_of_cycle()
    assert [len(frames) for frames in _frames(session.puts)] == [MAX_FRAMES, 1]


def test_frames_gathered_when_the_bus_shuts_down_are_put_not_dropped(db):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Plant", batch_cycles=True)
    bus.send(_msg(0x100))
    bus.shutdown()
    assert _frames(session.puts) == [((0x100, bytes(8)),)]


def test_a_frame_sent_after_shutdown_is_refused_to_its_sender(db):
    bus = ZenohBus(RecordingSession(), db, "zb", "Plant", batch_cycles=True)
    bus.shutdown()
    with pytest.raises(can.CanError, match="shut down"):
        bus.send(_msg(0x100))


@pytest.mark.parametrize(("frame_id", "data", "says"), [
    (0x200, bytes(8), "Plant does not send frame 0x200"),  # BoilerActuators: the runtime's
    (0x100, bytes(65), "frame 0x100 of 65 bytes, at most 64"),
], ids=["not-its-message", "too-long"])
def test_a_frame_no_receiver_would_accept_is_refused_to_its_sender(db, frame_id, data, says):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Plant", batch_cycles=True)
    with pytest.raises(can.CanError, match=says):
        bus.send(_msg(frame_id, data))
    bus.end_of_cycle()
    assert session.puts == []


def test_the_runtimes_adapter_ends_each_cycle_with_one_sample(db):
    session = RecordingSession()
    bus = ZenohBus(session, db, "zb", "Runtime", batch_cycles=True)
    assert isinstance(bus, CycleBatchingBus)
    io = CanIO(bus, db, runtime_io(db))
    io.write(np.zeros(len(io.io.outputs)), np.zeros(3, dtype=int), np.zeros(3, dtype=int), 1)
    assert [[frame_id for frame_id, _ in frames] for frames in _frames(session.puts)] == [[0x200, 0x300, 0x702]]


def test_the_plant_node_ends_each_exchange_with_one_sample(db):
    session = RecordingSession()
    plant = PlantNode(ZenohBus(session, db, "zb", "Plant", batch_cycles=True), db)
    plant.advance_to(6.0)
    plant.advance_to(12.0)
    assert [[frame_id for frame_id, _ in frames] for frames in _frames(session.puts)] == [[0x100, 0x101, 0x701]] * 2
