"""Detection latency per fault kind, on the boiler over the virtual CAN bus (virtual time).

The latencies asserted here are the ones runtime/detection.py states, in cycles counted from
the first cycle in which the fault is on the bus.
"""

from pathlib import Path

import pytest

from fieldloop.drill_file import parse_drill
from fieldloop.drills import report, run_drill

PI = str(Path(__file__).resolve().parents[2] / "examples" / "boiler_pi.json")
FAULT_AT = 12.0  # min; two minutes into the response to a 30 kpph load step


def _latency(db, fault: dict, expected: str, supervisor: dict | None = None, controllers=None):
    """The drill of ``fault`` expecting it detected as ``expected`` (within the fault window)."""
    drill = parse_drill({
        "minutes": 20, "controllers": controllers or {"pi": PI}, "supervisor": supervisor or {},
        "events": [{"at_min": 10, "load_step_kpph": 30}, dict(fault, at_min=FAULT_AT, until_min=FAULT_AT + 3)],
        "expect": {"detected": [{"fault": expected, "within_cycles": 30}]},
    })
    rep = report(run_drill(drill, db))
    (lat,) = rep.detection_latency_cycles
    return lat, rep


@pytest.mark.parametrize("timeout_cycles", [1, 3, 5])
def test_sensor_timeout_is_detected_timeout_cycles_minus_one_after_the_first_silent_cycle(db, timeout_cycles):
    lat, _ = _latency(db, {"fault": "frame_loss"}, "SENSOR_TIMEOUT", {"detection": {"timeout_cycles": timeout_cycles}})
    assert lat["detected_as"] == "SENSOR_TIMEOUT"
    assert lat["latency_cycles"] == timeout_cycles - 1


@pytest.mark.parametrize("burst", [1, 2])
def test_an_integrity_burst_is_detected_in_the_cycle_of_its_last_bad_frame(db, burst):
    lat, _ = _latency(db, {"fault": "corrupt", "rate": 1.0}, "INTEGRITY",
                      {"detection": {"integrity_errors": burst, "timeout_cycles": 5}})
    assert lat["detected_as"] == "INTEGRITY"
    assert lat["latency_cycles"] == burst - 1


def test_a_frozen_gateway_repeating_frames_is_an_integrity_fault(db):
    lat, _ = _latency(db, {"fault": "frame_frozen"}, "INTEGRITY", {"detection": {"integrity_errors": 2, "timeout_cycles": 5}})
    assert lat["detected_as"] == "INTEGRITY" and lat["latency_cycles"] == 1


@pytest.mark.parametrize(("sensor", "loop"), [("DrumLevel", "FeedwaterFlow"), ("HeaderPressure", "FiringRate"),
                                              ("SteamTemp", "SprayFlow")])
def test_a_failed_transmitter_is_out_of_range_in_the_same_cycle_on_its_loop_only(db, sensor, loop):
    lat, rep = _latency(db, {"fault": "sensor_fail", "target": sensor}, "OUT_OF_RANGE")
    assert (lat["detected_as"], lat["loop"], lat["latency_cycles"]) == ("OUT_OF_RANGE", loop, 0)
    assert {e["loop"] for e in rep.events if e["kind"] == "fault"} == {loop}


@pytest.mark.parametrize("mismatch_cycles", [1, 3])
def test_a_stuck_actuator_is_a_mismatch_after_mismatch_cycles(db, mismatch_cycles):
    lat, _ = _latency(db, {"fault": "actuator_stuck", "target": "SprayFlow", "position": 0.5}, "ACTUATOR_MISMATCH",
                      {"detection": {"mismatch_cycles": mismatch_cycles}})
    assert (lat["detected_as"], lat["loop"]) == ("ACTUATOR_MISMATCH", "SprayFlow")
    # The actuator takes (or ignores) a command at the next plant exchange: the feedback
    # disagrees from one cycle after the fault on.
    assert lat["latency_cycles"] == mismatch_cycles


def test_a_frozen_pressure_transmitter_is_stale_once_the_firing_rate_has_travelled(db):
    lat, _ = _latency(db, {"fault": "sensor_frozen", "target": "HeaderPressure"}, "STALE",
                      {"detection": {"stale_cycles": 5}})
    assert (lat["detected_as"], lat["loop"]) == ("STALE", "FiringRate")
    assert lat["latency_cycles"] >= 5 - 1


def test_no_fault_is_reported_on_a_clean_run(db):
    drill = parse_drill({"minutes": 30, "controllers": {"pi": PI},
                         "events": [{"at_min": 10, "load_step_kpph": 30}],
                         "expect": {"always_auto": ["FeedwaterFlow", "FiringRate", "SprayFlow"]}})
    rep = report(run_drill(drill, db))
    assert [e for e in rep.events if e["kind"] in ("fault", "mode")] == []
