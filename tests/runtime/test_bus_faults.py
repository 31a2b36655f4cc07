"""The runtime over a real python-can virtual bus: corrupted, stale and missing frames."""

import can
import numpy as np
import pytest

from protocol.codec import MessageCodec
from runtime.can_io import CanIO
from runtime.clock import VirtualClock
from runtime.core import LoopCore
from runtime.executor import Executor
from runtime.modes import Fault, LoopMode
from runtime.record import CycleLog


class ScriptedSensor:
    """Sends BoilerSensors frames at the setpoints, with scripted faults per cycle."""

    def __init__(self, bus, db, coeffs, faults):
        self.bus, self.codec, self.faults = bus, MessageCodec(db, "BoilerSensors"), faults
        self.values = dict(zip(("DrumLevel", "HeaderPressure", "SteamTemp"), map(float, coeffs.setpoints)))
        self.values["HeaderLoad"] = 438.5
        self.counter = 0
        self.cycle = 0

    def advance(self, t):
        fault = self.faults.get(self.cycle)
        self.cycle += 1
        if fault == "silent":
            return
        data = bytearray(self.codec.encode(self.values, self.counter))
        if fault == "flip":
            data[3] ^= 0x10
        if fault == "repeat":
            data = bytearray(self.codec.encode(self.values, self.counter - 1))
        if fault == "short":
            data = data[:7]
        self.bus.send(can.Message(arbitration_id=self.codec.frame_id, data=bytes(data), is_extended_id=False))
        self.counter = (self.counter + 1) & 0xF


def _run(db, coeffs, faults, cycles, channel, max_delta_counter=1):
    sensor_bus = can.Bus(interface="virtual", channel=channel)
    runtime_bus = can.Bus(interface="virtual", channel=channel)
    try:
        sensor = ScriptedSensor(sensor_bus, db, coeffs, faults)
        io = CanIO(runtime_bus, db, coeffs, timeout_cycles=3, max_delta_counter=max_delta_counter)
        log = CycleLog(cycles, [b.name for b in coeffs.inputs], [b.name for b in coeffs.outputs])
        Executor(LoopCore(coeffs), io, VirtualClock(sensor.advance), log).run(cycles)
        return io, log
    finally:
        sensor_bus.shutdown()
        runtime_bus.shutdown()


@pytest.mark.parametrize("fault", ["flip", "repeat", "short"])
def test_a_corrupted_sensor_frame_is_counted_and_not_used(db, baseline_coeffs, fault):
    # With max_delta_counter = 1 the frame after a lost one is a sequence gap (WRONG_SEQUENCE)
    # and is discarded too; the checker resynchronizes on it, so the third frame is OK.
    io, log = _run(db, baseline_coeffs, {5: fault}, 10, f"faults-{fault}")
    assert io.counters().integrity_errors == 2
    flagged = log.view("input_integrity").all(axis=1)
    assert flagged.tolist() == [k in (5, 6) for k in range(10)]
    assert log.view("faults")[5].tolist() == [Fault.INTEGRITY] * 3
    # One bad frame is not a timeout: the loops keep running on the last good value.
    assert (log.view("mode") == LoopMode.AUTO).all()


def test_a_corrupted_frame_costs_one_frame_when_one_loss_is_tolerated(db, baseline_coeffs):
    io, log = _run(db, baseline_coeffs, {5: "flip"}, 10, "faults-delta2", max_delta_counter=2)
    assert io.counters().integrity_errors == 1


def test_silence_beyond_the_timeout_holds_every_loop_and_recovers(db, baseline_coeffs):
    silent = {k: "silent" for k in range(10, 16)}
    io, log = _run(db, baseline_coeffs, silent, 25, "faults-silence")
    modes, u = log.view("mode"), log.view("u")
    assert (modes[10:12] == LoopMode.AUTO).all()  # two silent cycles: still within timeout
    assert (modes[12:16] == LoopMode.FALLBACK).all()
    assert (log.view("faults")[12:16] & Fault.SENSOR_TIMEOUT).all()
    assert np.array_equal(u[12], u[15])  # outputs held
    assert (modes[16:] == LoopMode.AUTO).all()  # back with the first good frame
    assert io.counters().timeouts == 4


def test_a_flooded_bus_is_drained_at_a_bounded_rate(db, baseline_coeffs):
    flood_bus = can.Bus(interface="virtual", channel="faults-flood")
    runtime_bus = can.Bus(interface="virtual", channel="faults-flood")
    try:
        for _ in range(200):
            flood_bus.send(can.Message(arbitration_id=0x123, data=b"\x00" * 8, is_extended_id=False))
        io = CanIO(runtime_bus, db, baseline_coeffs, max_frames_per_cycle=64)
        y = np.zeros(3)
        io.read(y)
        assert io.counters().frames_rx == 64
        io.read(y)
        assert io.counters().frames_rx == 128
    finally:
        flood_bus.shutdown()
        runtime_bus.shutdown()
