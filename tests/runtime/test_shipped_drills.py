"""Every drill under drills/ runs in virtual time and meets its own stated expectations,
and together they cover every fault kind on every boiler loop."""

from pathlib import Path

from html import escape as html_escape
from xml.etree import ElementTree

import pytest

from fieldloop.html_report import write_html
from fieldloop.junit import write_junit
from fieldloop.run_report import drill_run_report

from fieldloop.drill_file import load_drill
from fieldloop.drills import report, run_drill

DRILLS = sorted((Path(__file__).resolve().parents[2] / "drills").glob("*.toml"))
SENSORS = {"DrumLevel": "FeedwaterFlow", "HeaderPressure": "FiringRate", "SteamTemp": "SprayFlow"}


@pytest.mark.parametrize("path", DRILLS, ids=[p.stem for p in DRILLS])
def test_shipped_drill_passes_and_reports_as_html_and_junit(db, path, tmp_path):
    run = run_drill(load_drill(path), db)
    rep = report(run)
    failed = [c.sentence() for c in rep.checks if not c.passed]
    assert rep.checks, "a drill without expectations cannot fail"
    assert rep.passed, failed
    page = drill_run_report(run, rep)
    html = write_html(page, tmp_path / "html").read_text(encoding="utf-8")
    assert html.count("<svg") == 1 and all(html_escape(c.what) in html for c in rep.checks)
    suites = ElementTree.parse(write_junit([page], tmp_path / "junit.xml")).getroot()
    cases = suites.findall("testsuite/testcase")
    assert [c.get("name") for c in cases] == [c.what for c in rep.checks]
    assert not suites.findall("testsuite/testcase/failure")


def test_the_drills_cover_every_fault_kind_on_every_loop():
    drills = [load_drill(p) for p in DRILLS]
    windows = [w for d in drills for w in d.faults.windows]
    for sensor, actuator in SENSORS.items():
        for kind in ("sensor_fail", "sensor_frozen"):
            assert any(w.kind == kind and w.target == sensor for w in windows), (kind, sensor)
        for kind in ("actuator_stuck", "output_frozen"):
            assert any(w.kind == kind and w.target == actuator for w in windows), (kind, actuator)
    for kind in ("frame_loss", "frame_frozen", "corrupt"):
        assert any(w.kind == kind for w in windows), kind
    ops = {type(a.payload).__name__ for d in drills for a in d.actions if a.kind == "command"}
    assert {"SetMode", "SetManualOutput", "SelectController", "Acknowledge", "SetSetpoint"} <= ops
