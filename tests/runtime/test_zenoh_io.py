"""Plant I/O over Zenoh (peer, 127.0.0.1): the boiler loop closes over frame samples exactly as
over CAN, corrupted samples reach the supervisor as integrity errors, and the E2E checks refuse
a frame under another message's key as on CAN."""

import socket
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from protocol.coefficients import load_coefficients
from protocol.database import e2e_data_id
from protocol.e2e import protect
from protocol.zenoh_sample import encode_frame
from runtime.can_io import CanIO
from runtime.clock import VirtualClock
from runtime.executor import Executor
from runtime.io_map import runtime_io
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from runtime.zenoh_bus import QUEUE_FRAMES, ZenohBus
from runtime.zenoh_link import peer_config
from simplant.node import LoadStep, PlantNode, Scenario

PI = Path(__file__).resolve().parents[2] / "examples" / "boiler_pi.json"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(condition, timeout_s=10.0):
    """Wait for ``condition`` (loopback delivery time is the machine's, not ours)."""
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)


@pytest.fixture
def sessions():
    port = _free_port()
    a = zenoh.open(peer_config(listen=[f"tcp/127.0.0.1:{port}"]))
    b = zenoh.open(peer_config(connect=[f"tcp/127.0.0.1:{port}"]))
    _until(lambda: a.info.peers_zid() and b.info.peers_zid())
    yield a, b
    b.close()
    a.close()


def _closed_loop(db, sessions, cycles, meddle=None):
    """Plant and runtime over Zenoh in virtual time: each side waits for the other's frame."""
    plant_bus = ZenohBus(sessions[0], db, "zt", "Plant")
    runtime_bus = ZenohBus(sessions[1], db, "zt", "Runtime")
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
        return sup, io, log, plant
    finally:
        plant_bus.shutdown()
        runtime_bus.shutdown()


def test_the_boiler_loop_over_zenoh_matches_the_loop_over_can(db, sessions):
    _, io, log, _ = _closed_loop(db, sessions, 101)
    _, can_log = run_hil(load_coefficients(PI, db=db), db, BusConfig("virtual", "zenoh-vs-can"),
                         HilConfig(minutes=10.0, load_step_minute=5.0))
    assert io.counters().integrity_errors == 0
    assert np.array_equal(log.view("u"), can_log.view("u"))  # the same frames, other wires


def test_corrupted_samples_become_integrity_errors_on_their_loop(db, sessions):
    intruder = sessions[0]

    def meddle(t):
        if 120.0 <= t <= 150.0:  # someone writes garbage on the plant's sensor key
            intruder.put("fieldloop/zt/plant/BoilerSensors", b"\x00" * 22)

    sup, io, log, _ = _closed_loop(db, sessions, 40, meddle)
    assert io.counters().integrity_errors >= 3
    faults = [e for e in sup.events if e.kind == "fault"]
    assert faults and "INTEGRITY" in faults[0].detail


def _put_once_heard(session, key, payload):
    """``payload`` on ``key`` once a subscriber for it is known (a put before is lost)."""
    publisher = session.declare_publisher(key)
    _until(lambda: publisher.matching_status.matching)
    publisher.put(payload)
    publisher.undeclare()


def _runtime_bus_receiving(db, sessions, bench, puts):
    """A runtime's bus after ``puts`` (key, payload) from the other peer have been delivered."""
    bus = ZenohBus(sessions[1], db, bench, "Runtime")
    for key, payload in puts:
        _put_once_heard(sessions[0], key, payload)
    deadline = time.monotonic() + 10.0  # loopback delivery time is the machine's, not ours
    frames = []
    while len(frames) < len(puts) and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.05)
        if msg is not None:
            frames.append(msg)
    return bus, frames


def test_a_sample_replayed_under_another_key_is_refused(db, sessions):
    feedback_key = "fieldloop/zr/plant/BoilerActuatorFeedback"
    payload = encode_frame(feedback_key, 0x101, 1, bytes(8))
    puts = [(f"fieldloop/zr/plant/{m}", payload) for m in ("BoilerSensors", "BoilerActuatorFeedback")]
    bus, frames = _runtime_bus_receiving(db, sessions, "zr", puts)
    try:
        assert bus.bad_samples == 1  # only the feedback key's CRC matches
        refused = next(m for m in frames if m.arbitration_id == 0x100)
        assert len(refused.data) == 0  # handed on as a frame its E2E check refuses (BAD_LENGTH)
    finally:
        bus.shutdown()


def test_a_resealed_frame_of_another_message_fails_its_e2e_crc_as_on_can(db, sessions):
    # A sender that seals the feedback frame's bytes as a sensor frame passes the sample's own
    # check (its CRC is no MAC); the runtime's E2E check, under the sensor message's data ID, is
    # what refuses it, exactly as for a frame sent under the wrong CAN ID.
    data = protect(bytes(8), e2e_data_id(db.get_message_by_name("BoilerActuatorFeedback")), 1)
    key = "fieldloop/zm/plant/BoilerSensors"
    bus = ZenohBus(sessions[1], db, "zm", "Runtime")
    try:
        io = CanIO(bus, db, runtime_io(db))
        y, fb = np.zeros(len(io.io.inputs)), np.zeros(len(io.io.outputs))
        _put_once_heard(sessions[0], key, encode_frame(key, 0x100, 1, data))
        deadline = time.monotonic() + 10.0
        while io.counters().frames_rx == 0 and time.monotonic() < deadline:
            io.read(y, fb, wait_s=0.05)
        assert bus.bad_samples == 0 and io.counters().integrity_errors == 1
    finally:
        bus.shutdown()


def test_a_flooding_peer_costs_the_oldest_frames_never_the_receivers_memory(db, sessions):
    key = "fieldloop/zf/plant/BoilerSensors"
    bus = ZenohBus(sessions[1], db, "zf", "Runtime")
    try:
        flood = QUEUE_FRAMES + 200
        # BLOCK: Zenoh itself drops none of the flood on a loaded machine, so every frame reaches the queue.
        publisher = sessions[0].declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        _until(lambda: publisher.matching_status.matching)
        for seq in range(1, flood + 1):
            publisher.put(encode_frame(key, 0x100, seq, bytes(8)))
        _until(lambda: bus.overflowed + QUEUE_FRAMES >= flood, timeout_s=20.0)
        held = 0
        while bus.recv(timeout=0.0) is not None:
            held += 1
        assert held == QUEUE_FRAMES and bus.overflowed > 0  # full, and what it let go is counted
        publisher.undeclare()
    finally:
        bus.shutdown()


def test_an_oversized_sample_is_refused_before_it_is_read(db, sessions):
    bus, frames = _runtime_bus_receiving(db, sessions, "zo", [("fieldloop/zo/plant/BoilerSensors", bytes(4096))])
    try:
        assert bus.bad_samples == 1 and [len(m.data) for m in frames] == [0]  # refused: BAD_LENGTH on its loops
    finally:
        bus.shutdown()
