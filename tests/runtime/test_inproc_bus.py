"""The in-process bus: every other node hears a frame, all share one read-only copy, queues are
bounded by dropping the oldest, frames are stamped once on the network's clock."""

import copy
import threading
import time

import can
import pytest

from fieldloop.hil import BusConfig
from runtime.inproc_bus import InProcNetwork, SharedFrame


def frame(i: int = 1) -> can.Message:
    return can.Message(arbitration_id=0x100 + i, data=[i, 2, 3], is_extended_id=False)


@pytest.fixture
def network():
    network = InProcNetwork()
    yield network
    network.shutdown()


def test_every_other_bus_on_the_channel_receives_the_same_frame_and_the_sender_none(network):
    a, b, c = network.open("ch"), network.open("ch"), network.open("ch")
    a.send(frame())
    got_b, got_c = b.recv(0), c.recv(0)
    assert got_b is got_c and isinstance(got_b, SharedFrame)
    assert (got_b.arbitration_id, bytes(got_b.data), got_b.is_rx) == (0x101, b"\x01\x02\x03", True)
    assert a.recv(0) is None


def test_a_received_frame_cannot_be_changed_but_its_copy_can(network):
    a, b = network.open("ch"), network.open("ch")
    a.send(frame())
    shared = b.recv(0)
    with pytest.raises(AttributeError, match="read-only"):
        shared.timestamp = 0.0
    assert isinstance(shared.data, bytes)
    mutable = copy.copy(shared)
    mutable.timestamp = 0.0
    assert mutable.arbitration_id == shared.arbitration_id


def test_a_full_queue_drops_its_oldest_frames_counts_them_and_never_blocks_the_sender(network):
    a, b = network.open("ch"), network.open("ch", queue_size=3)
    for i in range(5):
        a.send(frame(i))
    assert (b.dropped, b.pending) == (2, 3)
    assert [b.recv(0).arbitration_id for _ in range(3)] == [0x102, 0x103, 0x104]


def test_frames_are_stamped_when_sent_on_the_networks_clock():
    now = [12.5]
    network = InProcNetwork(clock=lambda: now[0])
    a, b = network.open("ch"), network.open("ch")
    a.send(frame())
    now[0] = 99.0
    assert b.recv(0).timestamp == 12.5
    network.shutdown()


def test_by_default_frames_are_stamped_like_python_cans_buses_on_time_time(network):
    a, b = network.open("ch"), network.open("ch")
    before = time.time()
    a.send(frame())
    assert before <= b.recv(0).timestamp <= time.time()


def test_buses_of_different_channels_or_networks_never_meet(network):
    elsewhere = InProcNetwork()
    a, other_channel, other_network = network.open("ch"), network.open("other"), elsewhere.open("ch")
    a.send(frame())
    assert other_channel.recv(0) is None and other_network.recv(0) is None
    elsewhere.shutdown()


def test_a_waiting_receiver_wakes_when_another_thread_sends(network):
    a, b = network.open("ch"), network.open("ch")
    sender = threading.Timer(0.05, lambda: a.send(frame(7)))
    sender.start()
    received = b.recv(timeout=5.0)
    sender.join()
    assert received is not None and received.arbitration_id == 0x107


def test_recv_times_out_with_none(network):
    b = network.open("ch")
    assert b.recv(timeout=0.01) is None


def test_a_shut_down_bus_leaves_the_channel(network):
    a, b = network.open("ch"), network.open("ch")
    b.shutdown()
    a.send(frame())  # nobody left to hear it: no error
    with pytest.raises(can.CanOperationError):
        b.recv(0.01)


def test_bus_config_inproc_opens_buses_that_hear_each_other_and_only_each_other():
    config, other = BusConfig("inproc", "fieldloop"), BusConfig("inproc", "fieldloop")
    a, b, stranger = config.open(), config.open(), other.open()
    a.send(frame())
    assert b.recv(0) is not None and stranger.recv(0) is None
    config.network.shutdown()
    other.network.shutdown()


def test_send_bytes_delivers_the_frame_send_would_deliver_for_a_standard_data_frame(network):
    a, b = network.open("ch"), network.open("ch")
    a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
    a.send_bytes(0x123, b"\x01\x02\x03")
    sent, fast = b.recv(0), b.recv(0)
    assert isinstance(fast, SharedFrame)
    assert fast.equals(sent, timestamp_delta=None)
    assert (fast.dlc, fast.is_rx, fast.channel) == (3, True, sent.channel)
    with pytest.raises(AttributeError):
        fast.is_extended_id = True
    assert copy.copy(fast).equals(sent, timestamp_delta=None)


def test_send_bytes_with_receive_own_messages_also_hands_the_sender_its_transmitted_frame(network):
    a, b = network.open("ch", receive_own_messages=True), network.open("ch")
    a.send_bytes(0x42, b"\xff")
    own, other = a.recv(0), b.recv(0)
    assert (own.is_rx, other.is_rx) == (False, True)
    assert bytes(own.data) == bytes(other.data) == b"\xff"


def test_send_bytes_on_a_shut_down_bus_is_refused(network):
    a = network.open("ch")
    a.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send_bytes(0x42, b"\x00")
