"""The main job: boiler plant + baseline PI over the virtual CAN bus, in virtual time."""

import json
import threading
import time

import pytest
from click.testing import CliRunner

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from fieldloop_cli.main import cli
from tests.conftest import free_port

# Documented bounds for the 30 kpph load step at minute 10 (README, "The main job").
BOUNDS = {"drum_level": 0.10, "header_pressure": 0.005, "steam_temperature": 5.0}  # m, MPa, degC
SIGNALS = {"DrumLevel": "drum_level", "HeaderPressure": "header_pressure", "SteamTemp": "steam_temperature"}
FINAL = {"drum_level": 0.005, "header_pressure": 0.0005, "steam_temperature": 0.5}


@pytest.fixture(scope="module")
def standard_run(db, baseline_coeffs):
    return run_hil(baseline_coeffs, db, BusConfig("virtual", "test-hil-a"), HilConfig())


def test_hil_holds_every_output_within_its_bound_after_the_load_step(standard_run):
    report, log = standard_run
    after = log.view("t") >= 600.0
    errors = log.view("setpoint")[after] - log.view("y")[after]
    for signal, name in SIGNALS.items():
        i = log.input_names.index(signal)
        assert abs(errors[:, i]).max() <= BOUNDS[name], name


def test_hil_returns_every_output_to_its_setpoint(standard_run):
    report, _ = standard_run
    for loop in report.loops:
        assert abs(loop.final_error) <= FINAL[loop.name], loop.name


def test_hil_load_step_actually_disturbs_the_loops(standard_run):
    # Guards the two tests above against a scenario that never fires.
    report, _ = standard_run
    worst = {loop.name: loop.max_abs_error for loop in report.loops}
    assert worst["drum_level"] > 0.01
    assert worst["header_pressure"] > 0.001
    assert worst["steam_temperature"] > 1.0


def test_hil_runs_the_whole_hour_clean(standard_run):
    report, _ = standard_run
    assert report.cycles == 601
    assert report.plant_time_s == 3600.0
    assert report.overruns == 0
    assert report.integrity_errors == 0
    assert report.frames_tx == 3 * 601  # actuator, status, heartbeat per cycle
    assert report.frames_rx == 3 * 601  # sensor, actuator feedback and plant heartbeat per cycle


def test_hil_figures_are_identical_across_two_runs(db, baseline_coeffs, standard_run):
    again, log = run_hil(baseline_coeffs, db, BusConfig("virtual", "test-hil-b"), HilConfig())
    first = standard_run[0].as_dict()
    second = again.as_dict()
    first.pop("wall_time_s")
    second.pop("wall_time_s")
    assert first == second
    assert (log.view("u") == standard_run[1].view("u")).all()


def test_hil_json_output_has_the_documented_keys(tmp_path):
    result = CliRunner().invoke(
        cli, ["hil", "--json", "--minutes", "20", "--out", str(tmp_path), "--channel", "test-hil-cli",
              "--zenoh", f"tcp/127.0.0.1:{free_port()}"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)  # stderr carries the warning that signatures are not enforced
    for key in ("cycles", "overruns", "integrity_errors", "frames_tx", "frames_rx", "plant_time_s",
                "wall_time_s", "coeffs_sha256", "loops"):
        assert key in report
    assert [loop["name"] for loop in report["loops"]] == ["drum_level", "header_pressure", "steam_temperature"]
    assert set(report["loops"][0]) == {"name", "setpoint", "iae", "max_abs_error", "final_error"}
    assert (tmp_path / "cycles.csv").read_text().count("\n") == report["cycles"] + 1
    assert (tmp_path / "hil.png").stat().st_size > 10_000


def test_hil_refuses_a_bad_coefficient_file_with_the_field_named(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "fieldloop.coeffs/9"}')
    result = CliRunner().invoke(cli, ["hil", "--coeffs", str(bad), "--out", str(tmp_path), "--zenoh", "off"])
    assert result.exit_code != 0
    assert "$.format" in result.output


def test_wall_clock_mode_runs_200_cycles_at_50_hz_and_reports_lateness(db, baseline_coeffs):
    # No timing assertion: this machine's wake-up latency is noise. Behaviour only.
    config = HilConfig(minutes=199 * 6.0 / 60.0, clock="wall", rate_hz=50.0, load_step_minute=5.0)
    report, log = run_hil(baseline_coeffs, db, BusConfig("virtual", "test-hil-wall"), config)
    assert report.clock == "wall"
    # Every one of the 200 deadlines is either run or, after an overrun, skipped by policy.
    assert report.cycles + report.skipped_deadlines == 200
    assert report.lateness_max_s >= report.lateness_p99_s >= report.lateness_p50_s >= 0.0
    assert report.frames_rx > 0
    assert log.view("input_valid").any()


def test_hil_figures_come_from_the_plant_not_from_what_the_runtime_saw(standard_run, db, baseline_coeffs):
    # A dead sensor would freeze the runtime's view at zero error; the report must not.
    report, log = standard_run
    seen = log.view("setpoint") - log.view("y")
    for i, loop in enumerate(report.loops):
        # Sensor quantization makes the two differ slightly; both exist and are close.
        assert loop.max_abs_error == pytest.approx(abs(seen[:, i]).max(), rel=0.05, abs=1e-3)
    assert report.fallback_cycles == 0


def test_hil_serves_status_over_zenoh_while_it_runs_in_wall_time(db, baseline_coeffs):
    from fieldloop.remote import RuntimeClient

    port = free_port()
    config = HilConfig(minutes=20.0, clock="wall", rate_hz=50.0, zenoh_listen=(f"tcp/127.0.0.1:{port}",),
                       bench="hil")
    answers = {}

    def ask():
        with RuntimeClient("hil", connect=[f"tcp/127.0.0.1:{port}"], timeout_s=5.0) as client:
            for _ in range(50):  # until the runtime's session is up
                try:
                    answers.update(client.status())
                    return
                except Exception:
                    time.sleep(0.05)

    thread = threading.Thread(target=ask)
    thread.start()
    run_hil(baseline_coeffs, db, BusConfig("virtual", "test-hil-zenoh"), config)
    thread.join(10.0)
    assert [loop["mode"] for loop in answers["loops"]] == ["AUTO", "AUTO", "AUTO"]
    assert answers["controllers"][0]["sha256"] == baseline_coeffs.sha256
