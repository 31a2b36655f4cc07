"""Plant I/O over Zenoh (peer, 127.0.0.1): the boiler loop closes over one sample per node and
cycle exactly as over CAN, corrupted samples reach the supervisor as integrity errors, and the
E2E checks refuse a frame sealed as another message's as on CAN."""

import contextlib
import datetime
import queue
import threading
import time
from pathlib import Path

import cantools
import numpy as np
import pytest
import zenoh

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from protocol.codec import MessageCodec
from protocol.coefficients import load_coefficients
from protocol.database import e2e_data_id
from protocol.e2e import protect
from protocol.zenoh_sample import MAX_SAMPLE_LENGTH, encode_cycle
from runtime.can_io import CanIO
from runtime.clock import VirtualClock, WallClock
from runtime.executor import Executor
from runtime.io_map import runtime_io
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from runtime.zenoh_bus import QUEUE_SAMPLES, ZenohBus
from runtime.zenoh_link import peer_config
from simplant.node import LoadStep, PlantNode, Scenario
from tests.conftest import free_port

PI = Path(__file__).resolve().parents[2] / "examples" / "boiler_pi.json"


def _until(condition, timeout_s=10.0):
    """Wait for ``condition`` (loopback delivery time is the machine's, not ours)."""
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)


@pytest.fixture
def sessions():
    port = free_port()
    a = zenoh.open(peer_config(listen=[f"tcp/127.0.0.1:{port}"]))
    b = zenoh.open(peer_config(connect=[f"tcp/127.0.0.1:{port}"]))
    _until(lambda: a.info.peers_zid() and b.info.peers_zid())
    yield a, b
    b.close()
    a.close()


def _closed_loop(db, sessions, cycles, meddle=None):
    """Plant and runtime over Zenoh in virtual time: each side waits for the other's frames.
    Returns the supervisor, the runtime's adapter, its log and both buses (shut down)."""
    plant_bus = ZenohBus(sessions[0], db, "zt", "Plant", batch_cycles=True)
    runtime_bus = ZenohBus(sessions[1], db, "zt", "Runtime", batch_cycles=True)
    _until(lambda: plant_bus.matched() and runtime_bus.matched())  # declarations reach the peer
    try:
        plant = PlantNode(plant_bus, db, scenario=Scenario((LoadStep(300.0, 30.0),)))
        rio = runtime_io(db)
        sup = Supervisor(rio, {"pi": load_coefficients(PI, db=db)})
        io = CanIO(runtime_bus, db, rio)
        log = CycleLog(cycles, [n.split(".", 1)[1] for n in rio.inputs], list(rio.outputs))

        def advance(t):
            if t > 0:  # the runtime's actuator frame of the last cycle, before the plant moves on
                plant_bus.wait_frame(0x200, 2.0)
            if meddle:
                meddle(t)
            plant.advance_to(t)

        Executor(sup, io, VirtualClock(advance), log, input_wait_s=2.0).run(cycles)
        return sup, io, log, (plant_bus, runtime_bus)
    finally:
        plant_bus.shutdown()
        runtime_bus.shutdown()


def test_the_boiler_loop_over_zenoh_matches_the_loop_over_can(db, sessions):
    _, io, log, _ = _closed_loop(db, sessions, 101)
    _, can_log = run_hil(load_coefficients(PI, db=db), db, BusConfig("virtual", "zenoh-vs-can"),
                         HilConfig(minutes=10.0, load_step_minute=5.0))
    assert io.counters().integrity_errors == 0
    assert np.array_equal(log.view("u"), can_log.view("u"))  # the same frames, other wires


def test_each_node_puts_one_sample_per_cycle(db, sessions):
    _, io, _, (plant_bus, runtime_bus) = _closed_loop(db, sessions, 20)
    assert runtime_bus.samples_sent == 20  # actuators, status and heartbeat of a cycle: one sample
    assert plant_bus.samples_sent == 20  # sensors, feedback and heartbeat of an exchange: one sample
    assert io.counters().frames_tx == 20 * 3 and io.counters().integrity_errors == 0
    assert runtime_bus.lost_samples == plant_bus.lost_samples == 0


def test_corrupted_samples_become_integrity_errors_on_their_loop(db, sessions):
    intruder = sessions[0]

    def meddle(t):
        if 120.0 <= t <= 150.0:  # someone writes garbage on the plant's cycle key
            intruder.put("fieldloop/zt/plant/cycle", b"\x00" * 42)

    sup, io, log, (_, runtime_bus) = _closed_loop(db, sessions, 40, meddle)
    assert io.counters().integrity_errors >= 3 and runtime_bus.bad_samples >= 3
    faults = [e for e in sup.events if e.kind == "fault"]
    assert faults and "INTEGRITY" in faults[0].detail


@contextlib.contextmanager
def _publisher(session, key):
    """A publisher on ``key`` once a subscriber for it is known (a put before is lost)."""
    publisher = session.declare_publisher(key)
    try:
        _until(lambda: publisher.matching_status.matching)
        yield publisher
    finally:
        publisher.undeclare()


def _put_once_heard(session, key, payload):
    """``payload`` on ``key`` once a subscriber for it is known."""
    with _publisher(session, key) as publisher:
        publisher.put(payload)


def _runtime_bus_receiving(db, sessions, bench, puts, frames_expected):
    """A runtime's bus after ``puts`` (key, payload) from the other peer have been delivered,
    and the first ``frames_expected`` frames it received."""
    bus = ZenohBus(sessions[1], db, bench, "Runtime")
    for key, payload in puts:
        _put_once_heard(sessions[0], key, payload)
    deadline = time.monotonic() + 10.0  # loopback delivery time is the machine's, not ours
    frames = []
    while len(frames) < frames_expected and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.05)
        if msg is not None:
            frames.append(msg)
    return bus, frames


PROTECTED_FROM_PLANT = [0x100, 0x101]  # BoilerSensors, BoilerActuatorFeedback (the heartbeat has no E2E)


def test_a_sample_sealed_for_another_key_is_refused_and_its_protected_frames_arrive_empty(db, sessions):
    payload = encode_cycle("fieldloop/other/plant/cycle", 1, [(0x100, bytes(8)), (0x101, bytes(8))])
    bus, frames = _runtime_bus_receiving(db, sessions, "zr", [("fieldloop/zr/plant/cycle", payload)], 2)
    try:
        assert bus.bad_samples == 1
        assert sorted(m.arbitration_id for m in frames) == PROTECTED_FROM_PLANT
        assert all(len(m.data) == 0 for m in frames)  # handed on as frames their E2E check refuses (BAD_LENGTH)
    finally:
        bus.shutdown()


def test_a_sample_holding_a_frame_its_node_does_not_send_is_refused_whole(db, sessions):
    key = "fieldloop/zn/plant/cycle"
    payload = encode_cycle(key, 1, [(0x100, bytes(8)), (0x200, bytes(8))])  # BoilerActuators: the runtime's
    bus, frames = _runtime_bus_receiving(db, sessions, "zn", [(key, payload)], 2)
    try:
        assert bus.bad_samples == 1 and [len(m.data) for m in frames] == [0, 0]
    finally:
        bus.shutdown()


def test_a_resealed_frame_of_another_message_fails_its_e2e_crc_as_on_can(db, sessions):
    # A sender that seals the feedback frame's bytes as a sensor frame passes the sample's own
    # check (its CRC is no MAC); the runtime's E2E check, under the sensor message's data ID, is
    # what refuses it, exactly as for a frame sent under the wrong CAN ID.
    data = protect(bytes(8), e2e_data_id(db.get_message_by_name("BoilerActuatorFeedback")), 1)
    key = "fieldloop/zm/plant/cycle"
    bus = ZenohBus(sessions[1], db, "zm", "Runtime")
    try:
        io = CanIO(bus, db, runtime_io(db))
        y, fb = np.zeros(len(io.io.inputs)), np.zeros(len(io.io.outputs))
        _put_once_heard(sessions[0], key, encode_cycle(key, 1, [(0x100, data)]))
        deadline = time.monotonic() + 10.0
        while io.counters().frames_rx == 0 and time.monotonic() < deadline:
            io.read(y, fb, wait_s=0.05)
        assert bus.bad_samples == 0 and io.counters().integrity_errors == 1
    finally:
        bus.shutdown()


def test_lost_samples_are_counted_by_the_gap_in_their_sequence(db, sessions):
    key = "fieldloop/zl/plant/cycle"
    puts = [(key, encode_cycle(key, seq, [(0x701, b"\x05")])) for seq in (1, 2, 5)]  # 3 and 4 never came
    bus, frames = _runtime_bus_receiving(db, sessions, "zl", puts, 3)
    try:
        assert len(frames) == 3 and bus.lost_samples == 2 and bus.bad_samples == 0
    finally:
        bus.shutdown()


def _flood(sessions, key, samples, first_seq=1):
    """``samples`` two-frame samples on ``key`` from ``sessions[0]``, every one delivered to
    ``sessions[1]`` when this returns (Zenoh's BLOCK congestion control: on a loaded machine it
    would drop some of the flood itself otherwise; then a marker on another key, which the link
    delivers after them, is waited for)."""
    publisher = sessions[0].declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    marker = sessions[0].declare_publisher(f"{key}-marker", congestion_control=zenoh.CongestionControl.BLOCK)
    delivered = threading.Event()
    heard = sessions[1].declare_subscriber(f"{key}-marker", lambda _: delivered.set())
    _until(lambda: publisher.matching_status.matching and marker.matching_status.matching)
    for seq in range(first_seq, first_seq + samples):
        publisher.put(encode_cycle(key, seq, [(0x100, bytes([seq & 0xFF] * 8)), (0x101, bytes(8))]))
    marker.put(b"done")
    assert delivered.wait(20.0)
    for declared in (heard, marker, publisher):
        declared.undeclare()


def _drain(bus) -> list:
    frames = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        frames.append(msg)
    return frames


def test_a_flooding_peer_costs_the_oldest_samples_in_the_channel_and_they_count_as_lost(db, sessions):
    key = "fieldloop/zf/plant/cycle"
    bus = ZenohBus(sessions[1], db, "zf", "Runtime")
    try:
        _flood(sessions, key, 1)
        assert bus.wait_frame(0x101, 10.0) and len(_drain(bus)) == 2  # sample 1: the counter's start
        flood = QUEUE_SAMPLES + 100
        _flood(sessions, key, flood, first_seq=2)  # nothing read meanwhile
        last = bytes([(flood + 1) & 0xFF] * 8)
        frames = _drain(bus)
        assert len(frames) == 2 * QUEUE_SAMPLES  # the newest samples, whole
        assert frames[-2].data == last
        assert bus.lost_samples == flood - QUEUE_SAMPLES and bus.bad_samples == 0
    finally:
        bus.shutdown()


def test_a_flooding_peer_costs_the_oldest_frames_of_the_callbacks_queue_never_the_receivers_memory(db, sessions):
    key = "fieldloop/zq/plant/cycle"
    wakeup = threading.Condition()
    bus = ZenohBus(sessions[1], db, "zq", "Runtime", wakeup)
    try:
        flood = QUEUE_SAMPLES + 100
        _flood(sessions, key, flood)
        _until(lambda: bus.overflowed + 2 * QUEUE_SAMPLES >= 2 * flood)  # the callbacks' thread is done
        frames = _drain(bus)
        assert len(frames) == 2 * QUEUE_SAMPLES and bus.overflowed == 2 * (flood - QUEUE_SAMPLES)
    finally:
        bus.shutdown()


def test_an_oversized_sample_is_refused_before_it_is_read(db, sessions):
    puts = [("fieldloop/zo/plant/cycle", bytes(MAX_SAMPLE_LENGTH + 1))]
    bus, frames = _runtime_bus_receiving(db, sessions, "zo", puts, 2)
    try:
        assert bus.bad_samples == 1 and [len(m.data) for m in frames] == [0, 0]  # refused: BAD_LENGTH on its loops
    finally:
        bus.shutdown()


class _DrainedMeanwhile(queue.SimpleQueue):
    """A callbacks' queue whose first take finds nothing though it held a sample when the
    reader looked: a full queue's drop, on a Zenoh thread, took it in between."""

    def __init__(self):
        super().__init__()
        self.raced = False

    def get_nowait(self):
        if not self.raced and not self.empty():
            self.raced = True
            raise queue.Empty
        return super().get_nowait()


def test_the_reader_keeps_going_when_a_sample_it_saw_was_dropped_meanwhile(db, sessions):
    key = "fieldloop/zd/plant/cycle"
    bus = ZenohBus(sessions[1], db, "zd", "Runtime", threading.Condition())
    bus._arrived = _DrainedMeanwhile()  # the race, made certain
    try:
        _put_once_heard(sessions[0], key, encode_cycle(key, 1, [(0x100, bytes(8)), (0x101, bytes(8))]))
        _until(lambda: bus.holds(0x100, 0x101))
        assert bus.holds(0x100, 0x101) and [bus.recv().arbitration_id, bus.recv().arbitration_id] == [0x100, 0x101]
        assert bus.recv(0.0) is None
    finally:
        bus.shutdown()


def _in_a_thread(call, timeout_s=10.0):
    """``call()``'s result, from a daemon thread given ``timeout_s``: a wait that never ends fails the test, not the run."""
    result = []
    thread = threading.Thread(target=lambda: result.append(call()), daemon=True)
    thread.start()
    thread.join(timeout_s)
    assert not thread.is_alive(), "the wait did not end"
    return result[0]


def test_a_wait_on_a_silent_channel_ends_at_its_timeout_and_its_wake_up_stays_in_its_session(db, sessions):
    heard = []
    listener = sessions[0].declare_subscriber("fieldloop/zw/plant/cycle", heard.append)  # the wake-up's key
    bus = ZenohBus(sessions[1], db, "zw", "Runtime")
    try:
        start = time.monotonic()
        assert _in_a_thread(lambda: bus.recv(timeout=0.2)) is None
        assert 0.2 <= time.monotonic() - start  # woken by its own deadline, not by a frame
        start = time.monotonic()
        assert not _in_a_thread(lambda: bus.wait_frame(0x100, 0.2))
        assert 0.2 <= time.monotonic() - start
        time.sleep(0.2)
        assert heard == [] and bus.bad_samples == 0
    finally:
        bus.shutdown()
        listener.undeclare()


def test_a_stale_wake_up_in_the_channel_does_not_end_a_later_wait_early(db, sessions):
    bus = ZenohBus(sessions[1], db, "zy", "Runtime")

    def stale_once_armed():  # an earlier wait's wake-up, arriving while this one waits
        _until(lambda: bus._timer._key is not None)
        sessions[1].delete("fieldloop/zy/plant/cycle", allowed_destination=zenoh.Locality.SESSION_LOCAL)

    stale = threading.Thread(target=stale_once_armed, daemon=True)
    try:
        start = time.monotonic()
        stale.start()
        assert _in_a_thread(lambda: bus.recv(timeout=0.4)) is None
        assert 0.4 <= time.monotonic() - start and bus.bad_samples == 0
    finally:
        stale.join(10.0)
        bus.shutdown()


def test_a_wait_ends_when_the_frame_comes_long_before_its_timeout(db, sessions):
    key = "fieldloop/zv/plant/cycle"
    bus = ZenohBus(sessions[1], db, "zv", "Runtime")
    try:
        assert bus.recv(timeout=0.05) is None  # the timer has run once: its stale deadline is past
        got, waited = _recv_with_a_put_after(bus, sessions[0], key, 0x100, 0.1, lambda: bus.wait_frame(0x100, 60.0))
        assert got and waited < 30.0
        assert bus.recv().arbitration_id == 0x100
    finally:
        bus.shutdown()


def test_a_delete_carries_no_frames_and_is_no_bad_sample_but_an_empty_put_is_one(db, sessions):
    key = "fieldloop/ze/plant/cycle"
    bus = ZenohBus(sessions[1], db, "ze", "Runtime")
    try:
        with _publisher(sessions[0], key) as publisher:
            publisher.delete()
            publisher.put(encode_cycle(key, 1, [(0x100, bytes(8))]))
            assert bus.wait_frame(0x100, 10.0) and [m.arbitration_id for m in _drain(bus)] == [0x100]
            assert bus.bad_samples == 0
            publisher.put(b"")
            assert bus.wait_frame(0x100, 10.0) and bus.bad_samples == 1  # refused: its protected frames come empty
    finally:
        bus.shutdown()


def test_a_frame_that_waited_in_the_channel_carries_when_it_was_sent_not_when_it_was_read(db, sessions):
    plant = ZenohBus(sessions[0], db, "zs", "Plant")
    bus = ZenohBus(sessions[1], db, "zs", "Runtime")
    try:
        _until(plant.matched)
        sent_at = time.time()
        plant.send_bytes(0x100, bytes(8))
        time.sleep(0.5)  # the reader stalls; the sample waits in its channel
        msg = bus.recv(timeout=5.0)
        assert msg is not None and sent_at <= msg.timestamp <= sent_at + 0.25 <= time.time() - 0.25
    finally:
        plant.shutdown()
        bus.shutdown()


def _listening(session, key) -> threading.Event:
    """Set once a sample on ``key`` has reached ``session``: a second subscriber's callback, which
    Zenoh runs after it has handed the sample to every subscriber's channel; the bus unread."""
    heard = threading.Event()
    session.declare_subscriber(key, lambda _: heard.set())
    return heard


def _put_after_a_look(bus, session, publisher, **put_options):
    """(before, looked, frame): ``bus`` looks at its channels between ``before`` and ``looked``
    (time.time()) and finds nothing; then ``publisher`` (matched) puts one sensor frame, which
    reaches ``session`` (the bus's) before the bus takes it."""
    key = str(publisher.key_expr)
    heard = _listening(session, key)
    before = time.time()
    assert bus.recv(timeout=0.0) is None
    looked = time.time()
    publisher.put(encode_cycle(key, 1, [(0x100, bytes(8))]), **put_options)
    assert heard.wait(10.0)
    return before, looked, bus.recv(timeout=0.0)


def _unstamping(config):
    config.insert_json5("timestamping/enabled", "false")  # a session that is not fieldloop's
    return config


@pytest.mark.parametrize("own_stamps", [True, False])
def test_a_frame_from_a_sender_that_does_not_stamp_is_stamped_on_arrival_or_with_the_readers_last_look(db, own_stamps):
    port = free_port()
    receiving = peer_config(connect=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(_unstamping(peer_config(listen=[f"tcp/127.0.0.1:{port}"]))) as foreign, \
            zenoh.open(receiving if own_stamps else _unstamping(receiving)) as own:
        key = "fieldloop/zu/plant/cycle"
        bus = ZenohBus(own, db, "zu", "Runtime")
        try:
            with _publisher(foreign, key) as publisher:
                before, looked, msg = _put_after_a_look(bus, own, publisher)
            assert msg is not None
            if own_stamps:  # this node's session stamps what reaches it unstamped: its arrival
                assert looked <= msg.timestamp <= looked + 0.25
            else:  # nobody stamps: the earliest it can have come
                assert before <= msg.timestamp <= looked
        finally:
            bus.shutdown()


def test_a_stamp_from_a_clock_ahead_of_this_hosts_is_not_used(db, sessions):
    key = "fieldloop/zl2/plant/cycle"
    bus = ZenohBus(sessions[1], db, "zl2", "Runtime")
    try:
        now = sessions[0].new_timestamp()
        ahead = zenoh.Timestamp(now.get_time() + datetime.timedelta(seconds=0.3), now.get_id())
        with _publisher(sessions[0], key) as publisher:
            before, looked, msg = _put_after_a_look(bus, sessions[1], publisher, timestamp=ahead)
        assert msg is not None and before <= msg.timestamp <= looked  # its age cannot be told: the earliest instead
    finally:
        bus.shutdown()


def test_after_a_stall_the_backlog_that_waited_in_the_channel_is_not_taken_for_fresh(db, sessions):
    sensors = MessageCodec(db, "BoilerSensors")
    plant = ZenohBus(sessions[0], db, "zk", "Plant")
    bus = ZenohBus(sessions[1], db, "zk", "Runtime")
    rio = runtime_io(db)
    level = rio.input_index("DrumLevel")
    io = CanIO(bus, db, rio, timeout_cycles=3)
    io.use_clock(WallClock(), 0.1)  # the timeout: 0.3 s
    y, fb = np.zeros(len(rio.inputs)), np.zeros(len(rio.outputs))

    def send(value, counter):
        values = {"DrumLevel": value, "HeaderPressure": 6.3, "SteamTemp": 500.0, "HeaderLoad": 400.0}
        plant.send_bytes(sensors.frame_id, sensors.encode(values, counter))

    try:
        _until(plant.matched)
        send(1.30, 0)
        assert bus.wait_frame(sensors.frame_id, 10.0)
        io.read(y, fb)
        assert io.input_valid[level] and y[level] == pytest.approx(1.30, abs=1e-3)
        for counter, value in enumerate((0.90, 0.92, 0.94), start=1):  # sent, then the runtime stalls
            send(value, counter)
        time.sleep(1.0)
        io.read(y, fb)
        assert not io.input_valid[level] and io.counters().frames_aged >= 1
        send(1.35, 4)  # the first frame after the stall, fresh
        assert bus.wait_frame(sensors.frame_id, 10.0)
        io.read(y, fb)
        assert io.input_valid[level] and y[level] == pytest.approx(1.35, abs=1e-3)
    finally:
        plant.shutdown()
        bus.shutdown()


def _recv_with_a_put_after(bus, session, key, frame_id, delay_s, recv):
    """What ``recv()`` returns while ``session`` puts a sample of one ``frame_id`` frame on
    ``key`` after ``delay_s``, and how long it took, s."""
    with _publisher(session, key) as publisher:
        sender = threading.Timer(delay_s, publisher.put, (encode_cycle(key, 1, [(frame_id, bytes(8))]),))
        start = time.monotonic()
        sender.start()
        msg = _in_a_thread(recv)
        waited = time.monotonic() - start
        sender.join()
        return msg, waited


def test_a_wait_for_the_plant_hands_on_what_the_operator_sent_meanwhile(db, sessions):
    key = "fieldloop/zo2/operator/cycle"
    bus = ZenohBus(sessions[1], db, "zo2", "Runtime")
    command = db.get_message_by_name("RuntimeCommand").frame_id
    try:
        # The wait blocks on the plant's channel, which stays silent.
        msg, _ = _recv_with_a_put_after(bus, sessions[0], key, command, 0.05, lambda: bus.recv(timeout=0.5))
        assert msg is not None and msg.arbitration_id == command
    finally:
        bus.shutdown()


def test_a_reader_blocked_in_a_wait_returns_when_the_bus_shuts_down(db, sessions):
    bus = ZenohBus(sessions[1], db, "zs", "Runtime")
    result = []
    reader = threading.Thread(target=lambda: result.append(bus.wait_frame(0x100, 60.0)), daemon=True)
    reader.start()
    _until(lambda: bus._timer._key is not None)  # armed: the reader is in its wait
    bus.shutdown()
    reader.join(10.0)
    assert not reader.is_alive() and result == [False]


@pytest.mark.parametrize("wakeup", [None, threading.Condition()], ids=["channels", "callbacks"])
def test_recv_without_a_timeout_waits_for_a_frame_as_python_cans_does(db, sessions, wakeup):
    key = "fieldloop/zn/plant/cycle"
    bus = ZenohBus(sessions[1], db, "zn", "Runtime", wakeup)
    try:
        msg, waited = _recv_with_a_put_after(bus, sessions[0], key, 0x100, 0.3, bus.recv)
        assert msg is not None and msg.arbitration_id == 0x100 and waited >= 0.3
    finally:
        bus.shutdown()


@pytest.mark.parametrize("timeout", [None, 60.0], ids=["no timeout", "a long one"])
def test_a_long_wait_for_the_plant_returns_soon_with_what_the_operator_sent(db, sessions, timeout):
    key = "fieldloop/zo3/operator/cycle"
    bus = ZenohBus(sessions[1], db, "zo3", "Runtime")
    command = db.get_message_by_name("RuntimeCommand").frame_id
    try:  # blocked on the plant's channel, which stays silent
        msg, waited = _recv_with_a_put_after(bus, sessions[0], key, command, 0.05, lambda: bus.recv(timeout))
        assert msg is not None and msg.arbitration_id == command and waited < 5.0
    finally:
        bus.shutdown()


def test_recv_takes_a_timeout_longer_than_a_thread_can_wait_as_none(db, sessions):
    bus = ZenohBus(sessions[1], _ALONE, "zq2", "Runtime")
    result = []
    reader = threading.Thread(target=lambda: result.append(bus.recv(1e300)), daemon=True)
    reader.start()
    time.sleep(0.2)
    assert reader.is_alive()
    bus.shutdown()
    reader.join(10.0)
    assert not reader.is_alive() and result == [None]


def test_a_wait_ends_when_the_session_closes_under_the_bus(db):
    session = zenoh.open(peer_config(listen=[f"tcp/127.0.0.1:{free_port()}"]))
    bus = ZenohBus(session, db, "zc", "Runtime")
    result = []
    reader = threading.Thread(target=lambda: result.append(bus.recv()), daemon=True)
    reader.start()
    time.sleep(0.2)
    session.close()  # not bus.shutdown(): its subscribers go with the session
    reader.join(10.0)
    assert not reader.is_alive() and result == [None]
    start = time.monotonic()
    assert bus.recv(1.0) is None and time.monotonic() - start < 0.9  # no wait on a dead channel, nor a spin on it
    bus.shutdown()


# A bus on which only the reader itself sends.
_ALONE = cantools.database.load_string('''VERSION ""
BU_: Runtime
BO_ 512 Command: 8 Runtime
 SG_ Value : 0|8@1+ (1,0) [0|255] "" Vector__XXX
''', database_format="dbc")


@pytest.mark.parametrize("wakeup", [None, threading.Condition()], ids=["channels", "callbacks"])
@pytest.mark.parametrize("alone", [False, True], ids=["with senders", "with nobody sending to it"])
def test_recv_without_a_timeout_returns_none_when_the_bus_shuts_down(db, sessions, wakeup, alone):
    bus = ZenohBus(sessions[1], _ALONE if alone else db, "zq", "Runtime", wakeup)
    result = []
    reader = threading.Thread(target=lambda: result.append(bus.recv()), daemon=True)
    reader.start()
    time.sleep(0.2)
    assert reader.is_alive()  # waiting, not returned at once
    bus.shutdown()
    reader.join(10.0)
    assert not reader.is_alive() and result == [None]
