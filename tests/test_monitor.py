"""fieldloop monitor: the view model folds telemetry and events; the command shows a live bench."""

import json
import threading
import time

import can
import numpy as np
import pytest
from click.testing import CliRunner
from rich.console import Console

from fieldloop_cli.monitor import MonitorModel, monitor, render, signal_units
from runtime.can_io import CanIO
from runtime.clock import VirtualClock
from runtime.commands import SetMode
from runtime.executor import Executor
from runtime.io_map import runtime_io
from runtime.modes import LoopMode
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from runtime.telemetry import TelemetryPublisher, TelemetryRing
from runtime.zenoh_link import ZenohLink
from simplant.node import LoadStep, PlantNode, Scenario
from tests.conftest import free_port

LOOPS = ("FeedwaterFlow", "FiringRate", "SprayFlow")
INPUTS = ("DrumLevel", "HeaderPressure", "SteamTemp", "HeaderLoad")


def _sample(k, lateness=0.0, modes=None, faults=None, integrity=0, timeouts=0, valid=True):
    """A sample in the format of runtime.telemetry.TelemetryPublisher."""
    modes = modes or {}
    faults = faults or {}
    return {
        "k": k, "t": 6.0 * k, "lateness_s": lateness, "compute_s": lateness / 10, "io_s": 0.0,
        "y": {n: 1.0 + i for i, n in enumerate(INPUTS)},
        "valid": {n: valid for n in INPUTS},
        "u": {n: 0.5 + i for i, n in enumerate(LOOPS)},
        "modes": {n: modes.get(n, "AUTO") for n in LOOPS},
        "faults": {n: faults.get(n, []) for n in LOOPS},
        "integrity_errors": integrity, "timeouts": timeouts,
    }


@pytest.fixture(scope="module")
def units(db):
    return signal_units(db)


def test_units_come_from_the_dbc(units):
    assert units["DrumLevel"] == "m" and units["HeaderPressure"] == "MPa"
    assert units["FeedwaterFlow"] == "kg/s" and units["SteamTemp"] == "degC"


def test_lateness_statistics_cover_only_the_last_window_of_samples(units):
    model = MonitorModel("b", units, window=50)
    lateness = np.arange(1, 101) * 1e-6
    for k, value in enumerate(lateness):
        model.add_sample(_sample(k, lateness=float(value)), now=float(k))
    view = model.view(now=100.0)
    last = lateness[-50:]
    assert view.window == 50 and view.samples == 100
    assert view.lateness.p50 == pytest.approx(np.percentile(last, 50))
    assert view.lateness.p99 == pytest.approx(np.percentile(last, 99))
    assert view.lateness.max == pytest.approx(100e-6)
    assert view.compute.max == pytest.approx(10e-6)


def test_without_samples_the_statistics_are_empty(units):
    view = MonitorModel("b", units).view(now=0.0)
    assert view.cycle is None and view.lateness.p50 is None and view.inputs == () and view.loops == ()


def test_loop_rows_show_the_mode_since_when_and_the_faults(units):
    model = MonitorModel("b", units)
    for k in range(5):
        model.add_sample(_sample(k), now=k)
    for k in range(5, 8):
        model.add_sample(_sample(k, modes={"SprayFlow": "FALLBACK"}, faults={"SprayFlow": ["SENSOR_TIMEOUT"]}), now=k)
    view = model.view(now=8.0)
    rows = {row.name: row for row in view.loops}
    assert rows["SprayFlow"].mode == "FALLBACK" and rows["SprayFlow"].since == 5 and rows["SprayFlow"].since_seen
    assert rows["SprayFlow"].faults == ("SENSOR_TIMEOUT",)
    assert rows["FiringRate"].mode == "AUTO" and rows["FiringRate"].faults == ()
    # AUTO since before the first sample: the monitor did not see it begin.
    assert rows["FiringRate"].since == 0 and not rows["FiringRate"].since_seen
    assert rows["FeedwaterFlow"].unit == "kg/s" and rows["FeedwaterFlow"].output == 0.5
    assert view.fallback_samples == 3


def test_signal_rows_carry_value_unit_and_validity(units):
    model = MonitorModel("b", units)
    model.add_sample(_sample(0, valid=False), now=0.0)
    rows = {row.name: row for row in model.view(now=0.0).inputs}
    assert [r for r in rows] == list(INPUTS)
    assert rows["DrumLevel"].value == 1.0 and rows["DrumLevel"].unit == "m" and not rows["DrumLevel"].valid


def test_integrity_counters_report_the_total_and_the_increase_over_the_window(units):
    model = MonitorModel("b", units, window=3)
    for k, (integrity, timeouts) in enumerate([(0, 0), (1, 0), (2, 1), (5, 1), (6, 4)]):
        model.add_sample(_sample(k, integrity=integrity, timeouts=timeouts), now=k)
    view = model.view(now=5.0)
    assert (view.integrity_errors, view.timeouts) == (6, 4)
    assert (view.integrity_errors_window, view.timeouts_window) == (6 - 2, 4 - 1)


def test_gaps_in_the_cycle_count_are_missed_samples_and_a_step_back_is_a_restart(units):
    model = MonitorModel("b", units, window=10)
    for k in (0, 1, 4, 5):
        model.add_sample(_sample(k, lateness=1.0), now=k)
    assert model.view(now=6.0).missed_samples == 2
    model.add_sample(_sample(0, lateness=2.0, modes={"FiringRate": "MANUAL"}), now=7.0)
    view = model.view(now=7.0)
    assert view.restarts == 1 and view.cycle == 0
    assert view.window == 1 and view.lateness.max == 2.0  # statistics start again
    assert {row.name: row.since for row in view.loops}["FiringRate"] == 0


def test_malformed_payloads_are_counted_and_change_nothing_else(units):
    model = MonitorModel("b", units)
    model.add_sample(_sample(3), now=0.0)
    broken = [b"not json", b"[1, 2]", json.dumps({"k": 4}).encode(), {**_sample(4), "k": "4"},
              {**_sample(4), "modes": ["AUTO"]}, {**_sample(4), "lateness_s": None}]
    assert not any(model.add_sample(p, now=1.0) for p in broken)
    assert not model.add_event(b'{"kind": "mode"}')
    view = model.view(now=1.0)
    assert view.malformed == len(broken) + 1 and view.cycle == 3 and view.samples == 1
    assert view.last_error.startswith("event:")


def test_only_the_last_events_are_kept_newest_last(units):
    model = MonitorModel("b", units, event_count=3)
    for c in range(5):
        model.add_event(json.dumps({"cycle": c, "kind": "mode", "loop": "FiringRate", "detail": f"e{c}"}))
    view = model.view(now=0.0)
    assert [e.detail for e in view.events] == ["e2", "e3", "e4"] and view.event_count == 5


def test_the_age_of_the_last_sample_is_wall_time_since_it_arrived(units):
    model = MonitorModel("b", units)
    model.add_sample(_sample(0), now=10.0)
    assert model.view(now=12.5).age_s == pytest.approx(2.5)


def _text(view) -> str:
    console = Console(width=140)
    with console.capture() as captured:
        console.print(render(view))
    return captured.get()


def test_a_rendered_frame_shows_values_units_modes_faults_and_events(units):
    model = MonitorModel("b", units)
    model.add_sample(_sample(7, lateness=42e-6, modes={"SprayFlow": "FALLBACK"},
                             faults={"SprayFlow": ["OUT_OF_RANGE"]}, integrity=3), now=0.0)
    model.add_event({"cycle": 7, "kind": "fault", "loop": "SprayFlow", "detail": "OUT_OF_RANGE"})
    text = _text(model.view(now=0.5))
    for piece in ("cycle 7", "DrumLevel", "degC", "kg/s", "FALLBACK", "OUT_OF_RANGE", "42", "fault"):
        assert piece in text, piece


def test_a_frame_before_any_sample_says_it_is_waiting(units):
    assert "waiting for telemetry" in _text(MonitorModel("b", units).view(now=0.0))


# --- end to end over Zenoh -------------------------------------------------------------------


class _Runtime:
    """Plant + runtime on a virtual bus in virtual time, publishing telemetry and events on
    Zenoh from a thread, one cycle every few ms; FiringRate toggles MANUAL/AUTO every 10."""

    def __init__(self, db, baseline, bench, endpoint):
        self.buses = [can.Bus(interface="virtual", channel=f"monitor-{bench}") for _ in range(2)]
        plant = PlantNode(self.buses[0], db, scenario=Scenario((LoadStep(60.0, 30.0),)))
        rio = runtime_io(db)
        self.core = Supervisor(rio, {"pi": baseline})
        self.link = ZenohLink(self.core, db, bench, listen=[endpoint])
        self.core.set_event_sink(self.link.publish_event)
        ring = TelemetryRing(rio)
        self.publisher = TelemetryPublisher(self.link.session, bench, rio, ring, period_s=0.005)
        self.executor = Executor(self.core, CanIO(self.buses[1], db, rio), VirtualClock(plant.advance_to),
                                 CycleLog(100_000, list(INPUTS), list(LOOPS)), telemetry=ring)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set() and self.executor.k < 100_000:
            k = self.executor.k
            if k and k % 10 == 0:
                mode = LoopMode.MANUAL if (k // 10) % 2 else LoopMode.AUTO
                self.core.submit(SetMode("FiringRate", mode), origin="test")
            self.executor.run(1)
            time.sleep(0.005)

    def close(self):
        self.stop.set()
        self.thread.join(10.0)
        self.publisher.close()
        self.link.close()
        for bus in self.buses:
            bus.shutdown()


def test_monitor_once_renders_a_live_runtime_seen_over_zenoh(db, baseline_coeffs):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    runtime = _Runtime(db, baseline_coeffs, "mon", endpoint)
    try:
        result = CliRunner().invoke(monitor, ["--bench", "mon", "--connect", endpoint, "--once",
                                              "--samples", "40", "--seconds", "30"])
    finally:
        runtime.close()
    assert result.exit_code == 0, result.output
    out = result.output
    for piece in ("bench mon", "DrumLevel", "HeaderPressure", "MPa", "degC", "kg/s", "FiringRate", "AUTO"):
        assert piece in out, piece
    assert "mode" in out and "MANUAL" in out  # the toggles arrived as events
    assert "waiting for telemetry" not in out


def test_monitor_once_fails_clearly_when_no_runtime_publishes(db):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = CliRunner().invoke(monitor, ["--bench", "nobody", "--connect", endpoint, "--once",
                                          "--seconds", "0.5"])
    assert result.exit_code == 1
    assert "0 of 10 telemetry samples within 0.5 s" in result.output
    assert "waiting for telemetry" in result.output


def test_monitor_without_once_runs_live_for_the_given_seconds(db, baseline_coeffs):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    runtime = _Runtime(db, baseline_coeffs, "live", endpoint)
    try:
        started = time.monotonic()
        result = CliRunner().invoke(monitor, ["--bench", "live", "--connect", endpoint, "--seconds", "1.5"])
        elapsed = time.monotonic() - started
    finally:
        runtime.close()
    assert result.exit_code == 0, result.output
    assert 1.5 <= elapsed < 10.0
    # Off a terminal, rich's Live prints its last frame when it stops.
    assert result.output.count("fieldloop monitor") == 1
    assert "DrumLevel" in result.output and "waiting for telemetry" not in result.output


def test_monitor_names_a_malformed_endpoint():
    result = CliRunner().invoke(monitor, ["--connect", "127.0.0.1:7447", "--once"])
    assert result.exit_code == 1
    assert result.output == ("Error: malformed Zenoh endpoint '127.0.0.1:7447': expected tcp/HOST:PORT, "
                             "PORT 1..65535 (e.g. tcp/127.0.0.1:7447)\n")


def test_monitor_refuses_a_bench_name_that_is_not_one_key_chunk():
    result = CliRunner().invoke(monitor, ["--bench", "a/b", "--once"])
    assert result.exit_code == 2 and "--bench" in result.output
