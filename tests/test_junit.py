"""JUnit XML from run reports: what CI counts and shows, and that no text breaks the file."""

import xml.etree.ElementTree as ET

from hypothesis import given
from hypothesis import strategies as st

from fieldloop.junit import write_junit
from fieldloop.report_model import Check, RunReport

PASSING = Check("steam pressure stays in band", True, 0.31, "<= 0.5", "bar", 540.0)
FAILING = Check("sensor fault detected", False, None, "within 30 s", "s", None, "no SENSOR_FAIL event")


def _report(title: str = "boiler sensor drill", checks=(PASSING, FAILING), kind: str = "drill") -> RunReport:
    return RunReport(title=title, kind=kind, passed=all(c.passed for c in checks) if checks else None,
                     summary=(), checks=tuple(checks))


def _parsed(tmp_path, *reports: RunReport) -> ET.Element:
    return ET.parse(write_junit(reports, tmp_path / "junit.xml")).getroot()


def test_a_failing_check_is_one_failure_whose_message_is_its_sentence(tmp_path):
    suite = _parsed(tmp_path, _report()).find("testsuite")
    counts = [suite.get(name) for name in ("tests", "failures", "errors", "skipped")]
    assert counts == ["2", "1", "0", "0"]
    failures = suite.findall("testcase/failure")
    assert [f.get("message") for f in failures] == [FAILING.sentence()]
    assert failures[0].get("type") == "AssertionError"
    assert [case.get("classname") for case in suite.iter("testcase")] == ["fieldloop.drill.boiler_sensor_drill"] * 2


def test_each_report_is_one_suite_named_by_its_title_and_the_totals_add_up(tmp_path):
    root = _parsed(tmp_path, _report("drill one"), _report("hil run", (PASSING,), kind="hil"))
    assert root.tag == "testsuites" and (root.get("tests"), root.get("failures")) == ("3", "1")
    assert [s.get("name") for s in root.findall("testsuite")] == ["drill one", "hil run"]
    assert root.find("testsuite[2]/testcase").get("classname") == "fieldloop.hil.hil_run"


def test_a_report_without_checks_still_shows_as_one_case_that_ran(tmp_path):
    suite = _parsed(tmp_path, _report("plain HIL run", (), kind="hil")).find("testsuite")
    assert [(c.get("name"), c.find("failure")) for c in suite.iter("testcase")] == [("ran", None)]
    assert suite.get("tests") == "1" and suite.get("failures") == "0"


def test_hostile_text_round_trips_and_forbidden_controls_become_visible_escapes(tmp_path):
    hostile = 'a<b & "c" \'d\' </testcase> ]]> Überdruck 過圧 \U0001F525\ttab\nline'
    check = Check(hostile + "\x00\x1b[31m\udc80", False, "MANUAL", "AUTO", detail=hostile + "\x0c")
    suite = _parsed(tmp_path, _report(hostile + "\x1b", (check,))).find("testsuite")
    assert suite.get("name") == hostile + "\\x1b"
    case = suite.find("testcase")
    assert case.get("name") == hostile + "\\x00\\x1b[31m\\udc80"
    assert case.find("failure").get("message").endswith("; " + hostile + "\\x0c")
    assert case.find("failure").text.endswith("detail: " + hostile + "\\x0c")


# Any text at all, lone surrogates and every control character included.
ANY_TEXT = st.text(st.characters(codec=None, exclude_categories=()))


@given(whats=st.lists(ANY_TEXT, min_size=1, max_size=4), detail=ANY_TEXT, title=ANY_TEXT)
def test_any_text_yields_parseable_xml_with_one_case_per_check(tmp_path_factory, whats, detail, title):
    checks = [Check(what, i % 2 == 0, 1.5, "< 2", detail=detail) for i, what in enumerate(whats)]
    root = _parsed(tmp_path_factory.mktemp("junit"), _report(title, checks))
    assert len(root.findall("testsuite/testcase")) == len(checks)
    assert len(root.findall("testsuite/testcase/failure")) == len(checks) // 2
