"""`fieldloop run` and `fieldloop plant` say what they did when they exit (end of --minutes,
SIGTERM): the library returns a frozen summary, the command prints it. Wall time on a virtual
bus, alone (no plant for the runtime: its loops fall back): counts are never asserted exactly."""

import dataclasses
import json
import re
import signal
import threading
import time

import pytest
from click.testing import CliRunner

from fieldloop.hil import BusConfig
from fieldloop.nodes import (PlantProcessConfig, PlantSummary, RuntimeProcessConfig, RuntimeSummary, run_plant,
                             run_runtime)
from fieldloop_cli.main import cli
from tests.conftest import BASELINE
from tests.runtime_process import running_runtime

FAST = ["--minutes", "1", "--rate", "50"]  # 11 cycles of 6 s in about a quarter of a wall second
LOOPS = ("FeedwaterFlow", "FiringRate", "SprayFlow")
RUNTIME_LINES = [
    r"runtime: \d+ cycles, \d+ overruns \(\d+ deadlines skipped\), "
    r"lateness p50 -?\d+ us  p99 -?\d+ us  max -?\d+ us",
    r"frames tx \d+  rx \d+  integrity errors \d+  faults \d+  mode changes \d+",
    r"final modes: FeedwaterFlow FALLBACK, FiringRate FALLBACK, SprayFlow FALLBACK",
]


@pytest.fixture
def signal_handlers():
    """The commands install SIGINT/SIGTERM handlers (their clean stop): give pytest its own back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def _invoke(args: list[str]) -> list[str]:
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    return result.output.splitlines()


def test_run_prints_cycles_lateness_frames_faults_and_final_modes_at_the_end(signal_handlers, request):
    lines = _invoke(["run", str(BASELINE), "--zenoh", "off", "--channel", request.node.name, *FAST])
    assert len(lines) == 3
    for line, pattern in zip(lines, RUNTIME_LINES):
        assert re.fullmatch(pattern, line), line


def test_run_says_where_it_wrote_its_files(signal_handlers, request, tmp_path):
    report = tmp_path / "runtime.json"
    lines = _invoke(["run", str(BASELINE), "--zenoh", "off", "--channel", request.node.name, *FAST,
                     "--capture-dir", str(tmp_path / "capture"), "--report", str(report)])
    files = [tmp_path / "capture" / name for name in ("cycles.csv", "bus.asc", "bus.log")] + [report]
    assert lines[-1] == "wrote " + ", ".join(str(f) for f in files)
    assert all(f.stat().st_size > 0 for f in files)


def test_the_runtime_summary_is_frozen_and_agrees_with_the_report(db, request):
    report, summary = run_runtime(BASELINE, BusConfig("virtual", request.node.name), db,
                                  RuntimeProcessConfig(rate_hz=50.0, minutes=1.0), threading.Event())
    assert isinstance(summary, RuntimeSummary)
    with pytest.raises(dataclasses.FrozenInstanceError):
        summary.cycles = 0
    assert (summary.cycles, summary.overruns, summary.lateness_max_s) == (
        report["cycles"], report["overruns"], report["lateness_max_s"])
    assert summary.frames_tx == report["counters"]["frames_tx"] > 0 and summary.frames_rx == 0
    assert summary.faults == sum(e["kind"] == "fault" for e in report["events"]) >= 1  # no plant: timeouts
    assert summary.mode_changes == sum(e["kind"] == "mode" for e in report["events"])
    assert summary.final_modes == tuple((loop, "FALLBACK") for loop in LOOPS) and summary.files == ()


def test_plant_prints_exchanges_frames_faults_and_plant_time_at_the_end(signal_handlers, request, tmp_path):
    report = tmp_path / "plant.json"
    lines = _invoke(["plant", "--channel", request.node.name, *FAST, "--report", str(report)])
    assert len(lines) == 2
    assert re.fullmatch(r"plant: \d+ exchanges, plant time \d+\.\d -> \d+\.\d s, frames tx \d+  rx 0, "
                        r"faults injected 0 \(0 frames corrupted\), watchdog trips \d+", lines[0]), lines[0]
    assert lines[1] == f"wrote {report}" and json.loads(report.read_text())["node"] == "plant"


def test_the_plant_summary_is_frozen_and_agrees_with_the_report(db, request):
    report, summary = run_plant(BusConfig("virtual", request.node.name), db,
                                PlantProcessConfig(rate_hz=50.0, minutes=1.0), threading.Event())
    assert isinstance(summary, PlantSummary)
    with pytest.raises(dataclasses.FrozenInstanceError):
        summary.exchanges = 0
    assert summary.exchanges == len(report["t"]) > 0
    assert summary.frames_tx == report["counters"]["frames_tx"] and summary.plant_time_s == report["t"][-1]
    assert summary.start_s < summary.plant_time_s <= 60.0


def test_run_stopped_by_sigterm_still_prints_its_summary(tmp_path):
    with running_runtime(tmp_path, "sigterm-summary") as proc:
        time.sleep(0.5)  # a few cycles at 20 Hz
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30.0)
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert re.fullmatch(RUNTIME_LINES[0], lines[0]) and re.fullmatch(RUNTIME_LINES[1], lines[1]), out
    assert lines[2].startswith("final modes: FeedwaterFlow ")
