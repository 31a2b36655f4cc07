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
     "did you mean 'OUT_OF_RANGE'"),
    ("an unknown expectation", "final_error = {", "final_errors = {", "expect.final_errors", "'final_error'"),
    ("a bound that is no number", "HeaderPressure = 0.002", 'HeaderPressure = "tight"',
     "expect.final_error.HeaderPressure", "number"),
    ("a frame fault with a target", 'fault = "sensor_fail"', 'fault = "frame_loss"', "target", "takes no target"),
    ("an actuator fault on a transmitter", 'fault = "sensor_fail"', 'fault = "actuator_stuck"', "target",
     "actuator"),
    ("an event time in words", "at_min = 5", 'at_min = "five"', "events[0].at_min", "number"),
    ("a top-level key typo", "minutes = 30", "minuts = 30", "minuts", "'minutes'"),
    ("an event key typo", "until_min = 12", "untill_min = 12", "events[1].untill_min", "'until_min'"),
    ("a bound of nan", "HeaderPressure = 0.002", "HeaderPressure = nan", "expect.final_error.HeaderPressure",
     "finite"),
    ("an infinite run", "minutes = 30", "minutes = inf", "minutes", "finite"),
    ("a negative bound", "HeaderPressure = 0.002", "HeaderPressure = -0.002", "expect.final_error.HeaderPressure",
     "minimum"),
    ("two actions in one event", "load_step_kpph = 30", 'load_step_kpph = 30\nfault = "frame_loss"', "events[0]",
     "exactly one of"),
    ("a delta without a disturbance", "load_step_kpph = 30", "load_step_kpph = 30\ndelta = 1", "events[0].delta",
     "disturbance"),
    ("a fault kind typo", 'fault = "sensor_fail"', 'fault = "sensor_failure"', "events[1].fault", "'sensor_fail'"),
    ("a corruption rate above 1", 'fault = "sensor_fail"\ntarget = "DrumLevel"', 'fault = "corrupt"\nrate = 2',
     "events[1].rate", "maximum"),
    ("a fault after the end of the run", "at_min = 7", "at_min = 45", "events[1].at_min", "never act"),
    ("a mode check after the end", "at_min = 8, mode", "at_min = 80, mode", "expect.modes[0].at_min", "after the end"),
    ("empty expectations", 'detected = [{fault = "OUT_OF_RANGE", loop = "FeedwaterFlow", within_cycles = 0}]\n'
     'modes = [{loop = "FeedwaterFlow", at_min = 8, mode = "FALLBACK"}]\nalways_auto = ["FiringRate", "SprayFlow"]\n'
     'max_deviation = {HeaderPressure = 0.01}\nfinal_error = {HeaderPressure = 0.002}', "always_auto = []", "expect",
     "cannot fail"),
    ("a missing controller file", "boiler_pi.json", "boiler_pii.json", "controllers.pi", "no such file"),
    ("an active controller not listed", "[controllers]", '[controllers]\nactive = ["p1"]', "controllers.active[0]",
     "not a listed controller"),
    ("a supervisor key typo", "[controllers]", "[supervisor]\ndetection = {timeout_cycle = 3}\n[controllers]",
     "supervisor.detection", "timeout_cycle"),
    ("a command on a loop typo", "load_step_kpph = 30",
     'command = {op = "set_mode", loop = "FiringRat", mode = "MANUAL"}', "events[0].command.loop", "'FiringRate'"),
    ("a command selecting an unknown controller", "load_step_kpph = 30",
     'command = {op = "select_controller", name = "p"}', "events[0].command.name", "'pi'"),
    ("a setpoint on an unknown input", "load_step_kpph = 30",
     'command = {op = "set_setpoint", input = "HeaderPresure", value = 6.3}', "events[0].command.input",
     "'HeaderPressure'"),
    ("a command mode typo", "load_step_kpph = 30", 'command = {op = "set_mode", loop = "FiringRate", mode = "manual"}',
     "events[0].command.mode", "did you mean 'MANUAL'"),
    ("a deployment of a missing file", "load_step_kpph = 30", 'deploy = "nowhere.json"', "events[0].deploy",
     "no such file"),
    ("a TOML syntax error", "minutes = 30", "minutes = = 30", "drill.toml", "cannot read"),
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


def test_a_drill_without_expectations_is_refused(tmp_path):
    (tmp_path / "drill.toml").write_text(GOOD.split("[expect]")[0])
    result = CliRunner().invoke(cli, ["drill", str(tmp_path / "drill.toml"), "--out", str(tmp_path / "out")])
    assert result.exit_code != 0 and "expect: no criteria" in result.output and not (tmp_path / "out").exists()


def test_a_drill_larger_than_a_page_is_refused_unread(tmp_path):
    (tmp_path / "drill.toml").write_text(GOOD + "#" * (1 << 20))
    result = CliRunner().invoke(cli, ["drill", "--check", str(tmp_path / "drill.toml")])
    assert result.exit_code != 0 and "larger than" in result.output


def test_a_shipped_drill_copied_elsewhere_still_finds_the_shipped_controllers(tmp_path, monkeypatch):
    (tmp_path / "copy.toml").write_text((REPO / "drills" / "level_sensor_fail.toml").read_text())
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, ["drill", "--check", "copy.toml"])
    assert result.exit_code == 0, result.output


def test_the_published_schema_is_the_one_enforced():
    from fieldloop.drill_schema import schema_json

    assert (REPO / "docs" / "drill.schema.json").read_text() == schema_json(), \
        "regenerate: python -m fieldloop.drill_schema > docs/drill.schema.json"


def test_every_shipped_drill_checks():
    for path in sorted((REPO / "drills").glob("*.toml")):
        result = CliRunner().invoke(cli, ["drill", "--check", str(path)])
        assert result.exit_code == 0, f"{path.name}: {result.output}"
