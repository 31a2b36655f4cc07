"""Plant I/O over Zenoh (peer, 127.0.0.1): the boiler loop closes over signal samples exactly as
over CAN, and corrupted samples reach the supervisor as integrity errors."""

import socket
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from protocol.coefficients import load_coefficients
from protocol.zenoh_sample import encode_sample
from runtime.can_io import CanIO
from runtime.clock import VirtualClock
from runtime.executor import Executor
from runtime.io_map import runtime_io
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from runtime.zenoh_bus import ZenohBus
from runtime.zenoh_link import peer_config
from simplant.node import LoadStep, PlantNode, Scenario

PI = Path(__file__).resolve().parents[2] / "examples" / "boiler_pi.json"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sessions():
    port = _free_port()
    a = zenoh.open(peer_config(listen=[f"tcp/127.0.0.1:{port}"]))
    b = zenoh.open(peer_config(connect=[f"tcp/127.0.0.1:{port}"]))
    time.sleep(0.3)
    yield a, b
    b.close()
    a.close()


def _closed_loop(db, sessions, cycles, meddle=None):
    """Plant and runtime over Zenoh in virtual time: each side waits for the other's frame."""
    plant_bus = ZenohBus(sessions[0], db, "zt", "Plant")
    runtime_bus = ZenohBus(sessions[1], db, "zt", "Runtime")
    time.sleep(0.3)  # declarations reach the peer
    try:
        plant = PlantNode(plant_bus, db, scenario=Scenario((LoadStep(300.0, 30.0),)))
        rio = runtime_io(db)
        sup = Supervisor(rio, {"pi": load_coefficients(PI, db=db)})
        io = CanIO(runtime_bus, db, rio)
        log = CycleLog(cycles, [n.split(".", 1)[1] for n in rio.inputs], list(rio.outputs))

        def advance(t):
            if t > 0:  # the runtime's actuator frame of the last cycle, before the plant moves on
                deadline = time.monotonic() + 2.0
                while not any(m.arbitration_id == 0x200 for m in list(plant_bus._queue)) and time.monotonic() < deadline:
                    time.sleep(0.0005)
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
        if 120.0 <= t <= 150.0:  # someone writes garbage on the plant's drum-level key
            intruder.put("fieldloop/zt/plant/DrumLevel", b"\x00" * 21)

    sup, io, log, _ = _closed_loop(db, sessions, 40, meddle)
    assert io.counters().integrity_errors >= 3
    faults = [e for e in sup.events if e.kind == "fault"]
    assert faults and "INTEGRITY" in faults[0].detail


def test_a_sample_replayed_under_another_key_is_refused(db, sessions):
    bus = ZenohBus(sessions[1], db, "zr", "Runtime")
    time.sleep(0.3)
    try:
        payload = encode_sample("fieldloop/zr/plant/SteamTemp", 500.0, 1, 0.0)
        for key in ("DrumLevel", "HeaderPressure", "SteamTemp", "HeaderLoad"):
            sessions[0].put(f"fieldloop/zr/plant/{key}", payload)
        deadline = time.monotonic() + 10.0  # loopback delivery time is the machine's, not ours
        while bus.bad_samples < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bus.bad_samples == 3  # only the SteamTemp key's CRC matches: never a fourth
    finally:
        bus.shutdown()
