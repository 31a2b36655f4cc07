"""Frames are judged by their receive time: one older than the detection timeout when it is read
is never a fresh measurement, however few cycles the runtime ran meanwhile (a stall)."""

import time

import can
import numpy as np
import pytest

from protocol.codec import MessageCodec
from protocol.database import load_database
from runtime.can_io import CanIO
from runtime.clock import VirtualClock, WallClock
from runtime.inproc_bus import InProcNetwork
from runtime.io_map import runtime_io

DB = load_database()
RIO = runtime_io(DB)
SENSORS = MessageCodec(DB, "BoilerSensors")
LEVEL = RIO.input_index("DrumLevel")
TIMEOUT_CYCLES = 3


class Bench:
    """A sensor node and the runtime's adapter on one in-process bus."""

    def __init__(self, network: InProcNetwork):
        self.plant, bus = network.open("ch"), network.open("ch")
        self.io = CanIO(bus, DB, RIO, timeout_cycles=TIMEOUT_CYCLES)
        self.counter = 0
        self.y, self.fb = np.zeros(len(RIO.inputs)), np.zeros(len(RIO.outputs))

    def send_level(self, level: float) -> None:
        values = {"DrumLevel": level, "HeaderPressure": 6.3, "SteamTemp": 500.0, "HeaderLoad": 400.0}
        self.plant.send(can.Message(arbitration_id=SENSORS.frame_id, data=SENSORS.encode(values, self.counter),
                                    is_extended_id=False))
        self.counter += 1

    def cycle(self) -> tuple[bool, float]:
        self.io.read(self.y, self.fb)
        return bool(self.io.input_valid[LEVEL]), float(self.y[LEVEL])


@pytest.fixture
def bench_on():
    """Bench(network), with every network shut down after the test."""
    networks = []

    def make(network: InProcNetwork) -> Bench:
        networks.append(network)
        return Bench(network)

    yield make
    for network in networks:
        network.shutdown()


def test_after_a_real_stall_the_backlog_is_not_taken_for_fresh_measurements(bench_on):
    bench = bench_on(InProcNetwork())
    period = 0.1  # s of wall time a cycle: the timeout is 0.3 s
    bench.io.use_clock(WallClock(), period)
    for level in (1.30, 1.31, 1.32):
        bench.send_level(level)
        assert bench.cycle() == (True, pytest.approx(level, abs=1e-3))
    for level in (0.90, 0.92, 0.94):  # sent, then the runtime stalls for 1 s before its next read
        bench.send_level(level)
    time.sleep(1.0)
    valid, _ = bench.cycle()
    assert not valid
    assert bench.io.counters().frames_aged == 1  # the first checks OK; the two behind it are EARLY
    assert bench.io.input_timeout[LEVEL]
    bench.send_level(1.35)  # the first frame after the stall, fresh
    assert bench.cycle() == (True, pytest.approx(1.35, abs=1e-3))
    assert bench.io.counters().integrity_errors == 0  # the counter followed the backlog


def test_a_value_held_from_before_a_stall_is_invalid_after_it(bench_on):
    bench = bench_on(InProcNetwork())
    bench.io.use_clock(WallClock(), 0.1)
    bench.send_level(1.2)
    assert bench.cycle()[0]
    time.sleep(1.0)  # no frame at all: the runtime ran one cycle less than the timeout
    assert bench.cycle()[0] is False


def test_in_virtual_time_age_is_exact_on_a_bus_stamped_in_loop_time(bench_on):
    loop_time = [0.0]
    bench = bench_on(InProcNetwork(clock=lambda: loop_time[0]))
    bench.io.judge_age(lambda: loop_time[0], TIMEOUT_CYCLES * 6.0)
    bench.send_level(1.0)  # stamped at 0 s
    loop_time[0] = 18.0  # exactly the timeout old: still fresh
    assert bench.cycle()[0] is True
    bench.send_level(1.1)  # stamped at 18 s
    loop_time[0] = 36.0 + 1e-9  # a nanosecond past the timeout: stale
    assert bench.cycle()[0] is False


def test_a_virtual_clock_judges_no_wall_time_age(bench_on):
    bench = bench_on(InProcNetwork(clock=lambda: -1e9))  # stamps far in the past on any wall clock
    bench.io.use_clock(VirtualClock(lambda t: None), 6.0)
    bench.send_level(1.0)
    assert bench.cycle() == (True, pytest.approx(1.0, abs=1e-3))


def test_without_a_clock_no_frame_is_judged_by_age(bench_on):
    bench = bench_on(InProcNetwork(clock=lambda: -1e9))
    bench.send_level(1.0)
    assert bench.cycle()[0] is True
