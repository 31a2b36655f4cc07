"""`fieldloop drill SCENARIO.toml`: report, CSV, plot, and the exit status follows the checks."""

import json
from pathlib import Path

from click.testing import CliRunner

from fieldloop_cli.main import cli

DRILL = Path(__file__).resolve().parents[2] / "drills" / "level_sensor_fail.toml"


def test_a_passing_drill_writes_its_report_and_exits_zero(tmp_path):
    result = CliRunner().invoke(cli, ["drill", str(DRILL), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "level_sensor_fail.json").read_text())
    assert report["passed"] and report["detection_latency_cycles"][0]["latency_cycles"] == 0
    assert (tmp_path / "level_sensor_fail.png").stat().st_size > 10_000
    assert "PASS" in result.output and "OUT_OF_RANGE" in result.output


def test_a_drill_whose_expectation_fails_exits_one(tmp_path):
    strict = tmp_path / "strict.toml"
    text = DRILL.read_text().replace("max_deviation = {DrumLevel = 0.3", "max_deviation = {DrumLevel = 0.001")
    strict.write_text(text.replace('"../examples/', f'"{DRILL.parents[1]}/examples/'))
    result = CliRunner().invoke(cli, ["drill", str(strict), "--out", str(tmp_path), "--no-plot"])
    assert result.exit_code == 1 and "[FAIL] DrumLevel peak |setpoint - y|" in result.output


def test_the_timing_drill_is_still_a_subcommand():
    result = CliRunner().invoke(cli, ["drill", "timing", "--help"])
    assert result.exit_code == 0 and "--rate" in result.output
