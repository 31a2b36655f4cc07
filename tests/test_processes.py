"""Real HIL topology: CAN server, plant and runtime as separate processes on 127.0.0.1, in wall
time, and the node-loss drills. Wall-time bounds here are deliberately generous (this machine's
scheduling is noisy and a Python process takes seconds to start): what is asserted is
behaviour (detection, fallback, recovery, clean shutdown), with latencies in cycles."""

import json
from pathlib import Path

import pytest

from fieldloop import node_drills
from fieldloop.bench_file import load_bench_file
from fieldloop.process_bench import BenchSpec, run_process_bench
from protocol.coefficients import load_coefficients

REPO = Path(__file__).resolve().parents[1]
PI = REPO / "examples" / "boiler_pi.json"
HIGH = REPO / "examples" / "boiler_pi_high_load.json"

pytestmark = pytest.mark.slow  # real child processes in wall time: seconds each


def _spec(**kw):
    return BenchSpec(coeffs=PI, minutes=kw.pop("minutes", 30.0), rate_hz=20.0, load_steps=((2.0, 30.0),), **kw)


def _clean(report):
    assert report.cleanup == {"alive_children": [], "bound_ports": []}


def test_three_processes_run_the_main_job_and_leave_nothing_behind(tmp_path):
    report = run_process_bench(_spec(minutes=10.0), tmp_path)
    assert report["runtime_exit"] == 0
    assert report["cleanup"] == {"alive_children": [], "bound_ports": []}
    assert report["cycles"] + report["skipped_deadlines"] == 101 and report["counters"]["integrity_errors"] == 0
    peaks = {l["signal"]: l["peak_deviation"] for l in report["loops"]}
    assert peaks["HeaderPressure"] < 0.01 and peaks["DrumLevel"] < 0.3  # the load step is handled
    assert (tmp_path / "bus.asc").stat().st_size > 0 and (tmp_path / "bus.log").stat().st_size > 0
    assert (tmp_path / "cycles.csv").read_text().count("\n") == report["cycles"] + 1


def test_sync_mode_paces_the_plant_with_the_runtime(tmp_path):
    report = run_process_bench(_spec(minutes=5.0, sync=True), tmp_path)
    assert report["runtime_exit"] == 0 and report["cleanup"]["alive_children"] == []
    plant = json.loads((tmp_path / "plant.json").read_text())
    # One plant exchange per SYNC: plant time advanced by exactly Ts per runtime cycle.
    assert plant["t"][:5] == [6.0, 12.0, 18.0, 24.0, 30.0]
    assert report["counters"]["timeouts"] == 0


def test_the_shipped_bench_file_parses():
    spec = load_bench_file(REPO / "examples" / "benches" / "one_host.toml")
    assert spec.interface == "remote" and spec.coeffs.resolve() == PI.resolve()
    assert spec.load_steps == ((5.0, 30.0),)


def test_killing_the_plant_is_detected_within_the_timeout_and_the_loops_recover(tmp_path):
    r = node_drills.kill_plant(_spec(), tmp_path, at_min=8.0)
    _clean(r)
    assert r.detected_as == "SENSOR_TIMEOUT"
    assert r.detection_latency_cycles <= 3 + 2  # timeout_cycles - 1, plus scheduling slack
    assert r.fallback_cycles > 0 and r.all_auto_at_end
    assert r.max_held_output_change < 0.05  # held: at most what the last stale cycles moved


def test_pausing_the_plant_is_detected_and_recovered(tmp_path):
    r = node_drills.pause_plant(_spec(), tmp_path, at_min=8.0, seconds=1.0)
    _clean(r)
    assert r.detected_as == "SENSOR_TIMEOUT" and r.detection_latency_cycles <= 5
    assert r.fallback_cycles >= 10 and r.all_auto_at_end


def test_losing_the_bus_server_falls_back_and_reconnects(tmp_path):
    r = node_drills.stop_bus_server(_spec(), tmp_path, at_min=8.0, seconds=1.0)
    _clean(r)
    assert r.detected_as == "SENSOR_TIMEOUT" and r.all_auto_at_end
    runtime = json.loads((tmp_path / "runtime.json").read_text())
    assert runtime["bus_reconnects"] >= 1
    assert r.plant_watchdog_trips >= 1  # the actuators went to their safe values meanwhile


def test_a_killed_runtime_comes_back_on_the_last_deployed_file(tmp_path):
    spec = _spec(minutes=60.0, state_dir=tmp_path / "state")
    r = node_drills.kill_runtime(spec, tmp_path, at_min=8.0, deploy=HIGH)
    _clean(r)
    assert r.plant_watchdog_trips >= 1  # no commands while the runtime was dead
    assert r.runtime_started_from == "state"
    runtime = json.loads((tmp_path / "runtime.json").read_text())
    assert runtime["coeffs_sha256"] == load_coefficients(HIGH).sha256
    assert any(e["kind"] == "start" for e in runtime["events"])  # took over from the actuators' positions


def test_two_processes_with_plant_io_over_zenoh(tmp_path):
    report = run_process_bench(_spec(minutes=10.0, interface="zenoh"), tmp_path)
    assert report["runtime_exit"] == 0
    assert report["cleanup"] == {"alive_children": [], "bound_ports": []}
    assert report["cycles"] + report["skipped_deadlines"] == 101 and report["counters"]["integrity_errors"] == 0
    assert report["loops"][1]["peak_deviation"] < 0.01  # header pressure held through the load step
