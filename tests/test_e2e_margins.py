"""E2E wire format 2: the CRC's margins on real frames, the freshness rules that refuse replayed
frames, and the benchmark that measures both (``python -m bench.e2e_margins``)."""

import io
import itertools
import random

import can
import numpy as np
import pytest

from bench import e2e_margins
from protocol.codec import MessageCodec
from protocol.crc import crc8_j1850, crc8_j1850_update
from protocol.database import load_database
from protocol.e2e import E2EChecker, E2EStatus, crc_ok, data_id_crc, protect_with_prefix
from runtime.can_io import CanIO
from runtime.io_map import runtime_io

DATA_ID = 0x0A01
SENSOR_VALUES = {"DrumLevel": 1.0, "HeaderPressure": 6.306, "SteamTemp": 500.0}
SENSORS = MessageCodec(load_database(), "BoilerSensors")


def _flipped(frame: bytes, bits) -> bytes:
    value = int.from_bytes(frame, "big")
    for bit in bits:
        value ^= 1 << bit
    return value.to_bytes(len(frame), "big")


@pytest.fixture(scope="module")
def frames():
    """Real frames: 24 random ones of every protected message of the fieldloop DBCs."""
    return e2e_margins.real_frames(random.Random(3), 24)


# --- the CRC ----------------------------------------------------------------------------------


def test_the_crc_detects_every_1_2_and_3_bit_error_of_real_frames(frames):
    for data_id, frame in frames[:6]:
        for weight in (1, 2, 3):
            for bits in itertools.combinations(range(64), weight):
                assert not crc_ok(_flipped(frame, bits), data_id), (frame.hex(), bits)


def test_the_old_polynomial_missed_3_bit_errors_that_the_new_one_catches(frames):
    rng = random.Random(5)
    old_missed = new_missed = 0
    samples = 20_000
    for _ in range(samples):
        data_id, frame = frames[rng.randrange(len(frames))]
        bad = _flipped(frame, rng.sample(range(64), 3))
        new_missed += crc_ok(bad, data_id)
        prefix = crc8_j1850(bytes((data_id & 0xFF, data_id >> 8)))
        old_good = bytes((crc8_j1850_update(prefix, frame[1:]),)) + frame[1:]
        old_bad = bytes(a ^ b ^ c for a, b, c in zip(bad, frame, old_good))  # same error, old CRC
        old_missed += old_bad[0] == crc8_j1850_update(prefix, old_bad[1:])
    assert new_missed == 0
    assert 0.003 < old_missed / samples < 0.007  # 0.475 % exhaustively (bench.e2e_margins)


def test_a_frame_protected_by_wire_format_1_fails_the_format_2_check_nearly_always(frames):
    failed = 0
    for data_id, frame in frames:
        prefix = crc8_j1850(bytes((data_id & 0xFF, data_id >> 8)))
        format_1 = bytes((crc8_j1850_update(prefix, frame[1:]),)) + frame[1:]
        failed += not crc_ok(format_1, data_id)
    assert failed >= len(frames) - 1  # an old peer times out instead of being half understood


# --- the freshness rules, one stream --------------------------------------------------------


def _frame(counter: int, load: float = 400.0) -> bytes:
    return SENSORS.encode(dict(SENSOR_VALUES, HeaderLoad=load), counter)


def _periodic() -> E2EChecker:
    """A periodic checker that accepted counter 3 in the cycle just closed."""
    checker = E2EChecker(SENSORS.data_id, 8, periodic=True)
    assert checker.check(_frame(3)) is E2EStatus.OK
    checker.end_cycle()
    return checker


def test_a_frame_repeating_the_counter_with_other_content_is_stale():
    checker = _periodic()
    assert checker.check(_frame(3, load=100.0)) is E2EStatus.STALE


def test_a_frame_repeating_the_counter_and_the_content_is_still_repeated():
    checker = _periodic()
    assert checker.check(_frame(3)) is E2EStatus.REPEATED


def test_a_stale_frame_withdraws_the_ok_of_its_cycle_from_the_timeout():
    checker = _periodic()
    checker.check(_frame(4))
    checker.check(_frame(4, load=100.0))  # STALE: the cycle had no trustworthy frame
    assert [checker.end_cycle() for _ in range(3)] == [None, None, E2EStatus.TIMEOUT]


def test_a_periodic_stream_takes_one_counter_step_per_cycle():
    checker = _periodic()
    assert checker.check(_frame(4)) is E2EStatus.OK
    assert checker.check(_frame(5)) is E2EStatus.EARLY


def test_after_a_silent_cycle_two_frames_in_one_cycle_are_both_ok():
    checker = _periodic()
    checker.end_cycle()  # the frame was late: jitter
    assert [checker.check(_frame(4)), checker.check(_frame(5))] == [E2EStatus.OK, E2EStatus.OK]


def test_an_early_frame_moves_the_reference_so_a_stall_backlog_costs_no_error():
    checker = _periodic()
    statuses = [checker.check(_frame(c)) for c in (4, 5, 6, 7)]  # read after a stall
    checker.end_cycle()
    assert statuses == [E2EStatus.OK] + [E2EStatus.EARLY] * 3
    assert checker.check(_frame(8)) is E2EStatus.OK


def test_a_late_frame_grants_no_lasting_slack():
    checker = _periodic()
    checker.end_cycle()  # silent: the next cycle may take two steps ...
    checker.check(_frame(4))
    checker.end_cycle()
    checker.check(_frame(5))  # ... and every later one only one again
    assert checker.check(_frame(6)) is E2EStatus.EARLY


def test_an_event_driven_checker_takes_any_number_of_frames_between_cycles():
    checker = E2EChecker(DATA_ID, 8)  # the plant's actuator receivers: no end_cycle at all
    frames = [protect_with_prefix(bytes(8), data_id_crc(DATA_ID), c) for c in range(20)]
    assert {checker.check(f) for f in frames} == {E2EStatus.OK}


# --- a replayed sensor frame on a real bus --------------------------------------------------


@pytest.mark.parametrize(
    ("order", "replayed"),
    [("before", 24 - 16), ("after", 25 - 16)],  # aliases the frame it precedes / the next one
)
def test_a_replayed_16_frame_old_sensor_frame_is_refused(db, order, replayed):
    channel = f"e2e-replay-{order}"
    sensor = can.Bus(interface="virtual", channel=channel)
    attacker = can.Bus(interface="virtual", channel=channel)
    runtime = can.Bus(interface="virtual", channel=channel)
    try:
        rio = runtime_io(db)
        codec = MessageCodec(db, "BoilerSensors")
        stream = [codec.encode(dict(SENSOR_VALUES, HeaderLoad=100.0 + k), k) for k in range(32)]
        io = CanIO(runtime, db, rio)
        load = rio.inputs.index("BoilerSensors.HeaderLoad")
        y, fb = np.zeros(len(rio.inputs)), np.zeros(len(rio.outputs))
        seen = []
        for k in range(30):
            sends = [(sensor, stream[k])]
            if k == 24:
                injected = (attacker, stream[replayed])
                sends = [injected, *sends] if order == "before" else [*sends, injected]
            for bus, data in sends:
                bus.send(can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False))
            io.read(y, fb)
            seen.append(y[load])
        assert 100.0 + replayed not in seen[20:]  # the old value was never this cycle's input
        assert seen[27:] == [127.0, 128.0, 129.0]  # and the stream is fresh again
        assert io.counters().integrity_errors >= 1  # counted where the supervisor sees it
    finally:
        for bus in (sensor, attacker, runtime):
            bus.shutdown()


# --- the benchmark ----------------------------------------------------------------------------


def test_the_bench_quick_measures_the_margins_the_docs_quote():
    out = io.StringIO()
    result = e2e_margins.main(["--quick"], out=out)
    text = out.getvalue()
    assert "command: python -m bench.e2e_margins --quick" in text and "machine: " in text
    assert result["exhaustive"][(0x1D, "BoilerSensors")][3] == (198, 41_664)
    assert result["exhaustive"][(0x2F, "BoilerSensors")][3] == (0, 41_664)
    assert result["replays"]["format 2 E2EChecker(periodic=True)"]["replays_used"] == 0
    assert result["replays"]["format 1 counter rule"]["replays_used"] > 0
    assert result["genuine"]["errors"] == 0 and result["genuine"]["timeouts"] == 0
    assert {r["path"] for r in result["costs"]} >= {"SecOC verify (MAC + freshness, preallocated input)"}
