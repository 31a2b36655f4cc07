"""Broken drill files are refused before anything runs, naming the key and the nearest valid
name; none of them runs, let alone passes (fieldloop/drill_check.py)."""

import pytest
from click.testing import CliRunner

from fieldloop_cli.main import cli
from tests.conftest import REPO

GOOD = f"""
name = "level transmitter fails"
minutes = 30
[controllers]
pi = "{REPO / 'examples' / 'boiler_pi.json'}"
[[events]]
at_min = 5
load_step_kpph = 30
[[events]]
at_min = 7
fault = "sensor_fail"
target = "DrumLevel"
until_min = 12
[expect]
detected = [{{fault = "OUT_OF_RANGE", loop = "FeedwaterFlow", within_cycles = 0}}]
modes = [{{loop = "FeedwaterFlow", at_min = 8, mode = "FALLBACK"}}]
always_auto = ["FiringRate", "SprayFlow"]
max_deviation = {{HeaderPressure = 0.01}}
final_error = {{HeaderPressure = 0.002}}
"""

BROKEN = [  # (what, replace this, with this, the key named, a word of the suggestion or reason)
    ("a fault target typo", 'target = "DrumLevel"', 'target = "drumlevel"', "target", "'DrumLevel'"),
    ("minutes in words", "minutes = 30", 'minutes = "thirty"', "minutes", "number"),
    ("always_auto typo", '["FiringRate", "SprayFlow"]', '["FiringRat", "SprayFlow"]', "expect.always_auto[0]",
     "'FiringRate'"),
    ("max_deviation typo", "max_deviation = {HeaderPressure", "max_deviation = {HeaderPresure",
     "expect.max_deviation.HeaderPresure", "'HeaderPressure'"),
    ("a loop name typo", 'modes = [{loop = "FeedwaterFlow"', 'modes = [{loop = "Feedwater"', "expect.modes[0].loop",
     "'FeedwaterFlow'"),
    ("a mode that does not exist", 'mode = "FALLBACK"', 'mode = "AUTOMATIC"', "expect.modes[0].mode", "'AUTO'"),
    ("a fault kind in lower case", 'fault = "OUT_OF_RANGE"', 'fault = "out_of_range"', "expect.detected[0].fault",
     "OUT_OF_RANGE"),
    ("an unknown expectation", "final_error = {", "final_errors = {", "expect.final_errors", "'final_error'"),
    ("a bound that is no number", "HeaderPressure = 0.002", 'HeaderPressure = "tight"',
     "expect.final_error.HeaderPressure", "number"),
    ("a frame fault with a target", 'fault = "sensor_fail"', 'fault = "frame_loss"', "target", "takes no target"),
    ("an actuator fault on a transmitter", 'fault = "sensor_fail"', 'fault = "actuator_stuck"', "target",
     "actuator"),
    ("an event time in words", "at_min = 5", 'at_min = "five"', "events[0].at_min", "number"),
]


@pytest.mark.parametrize("what, old, new, field, hint", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_drill_is_refused_before_it_runs(tmp_path, what, old, new, field, hint):
    assert old in GOOD
    (tmp_path / "drill.toml").write_text(GOOD.replace(old, new))
    result = CliRunner().invoke(cli, ["drill", str(tmp_path / "drill.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code != 0, result.output
    assert field in result.output and hint in result.output, result.output
    assert "PASS" not in result.output and not (tmp_path / "out").exists()  # nothing ran


def test_the_good_drill_checks_without_running(tmp_path):
    (tmp_path / "drill.toml").write_text(GOOD)
    result = CliRunner().invoke(cli, ["drill", "--check", str(tmp_path / "drill.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0 and "valid" in result.output and not (tmp_path / "out").exists()


def test_every_shipped_drill_checks():
    for path in sorted((REPO / "drills").glob("*.toml")):
        result = CliRunner().invoke(cli, ["drill", "--check", str(path)])
        assert result.exit_code == 0, f"{path.name}: {result.output}"
