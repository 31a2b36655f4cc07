"""Run reports as JUnit XML, the test-result file Jenkins, GitLab and GitHub CI all read.

One ``<testsuite>`` per report, one ``<testcase>`` per check; a failed check is a
``<failure>`` whose message is :meth:`Check.sentence`. The file is written with
:mod:`xml.etree.ElementTree` rather than the junit-xml package: ElementTree writes this
small schema in a few lines, and escapes markup itself.
"""

from __future__ import annotations

import re
import unicodedata
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from fieldloop.report_model import Check, RunReport

# Characters XML 1.0 cannot carry at all, not even as character references: C0 controls
# except tab/newline/carriage return, lone surrogates, U+FFFE and U+FFFF. ANSI colour codes
# (ESC) in a detail or a NUL in a file name would otherwise make the whole file unparseable.
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


def _xml_text(text: str) -> str:
    """``text`` with every character XML 1.0 forbids replaced by a visible ``\\xNN`` / ``\\uNNNN``."""
    return _NOT_XML.sub(_escape_char, text)


def _escape_char(match: re.Match[str]) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def _slug(title: str) -> str:
    """A classname segment from a title: lower case ASCII letters, digits and underscores
    (accents dropped, not the letters: "Überdruck" -> "uberdruck")."""
    ascii_title = unicodedata.normalize("NFKD", title).encode("ascii", "ignore").decode()
    return re.sub(r"[^a-z0-9]+", "_", ascii_title.lower()).strip("_") or "run"


def write_junit(reports: Sequence[RunReport], path: str | Path) -> Path:
    """Write ``reports`` as one JUnit XML file at ``path`` (creating its directory); return the path."""
    root = _junit_tree(reports)
    ET.indent(root)
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(target, encoding="utf-8", xml_declaration=True)
    return target


def _junit_tree(reports: Sequence[RunReport]) -> ET.Element:
    """The ``<testsuites>`` element for ``reports``."""
    suites = [_suite(report) for report in reports]
    root = ET.Element("testsuites", name="fieldloop", tests=str(sum(int(s.get("tests", 0)) for s in suites)),
                      failures=str(sum(int(s.get("failures", 0)) for s in suites)), errors="0", time="0")
    root.extend(suites)
    return root


def _suite(report: RunReport) -> ET.Element:
    classname = f"fieldloop.{'hil' if report.kind == 'hil' else 'drill'}.{_slug(report.title)}"
    cases = [_case(check, classname) for check in report.checks] or [_ran(report, classname)]
    failures = sum(case.find("failure") is not None for case in cases)
    suite = ET.Element("testsuite", name=_xml_text(report.title), tests=str(len(cases)), failures=str(failures),
                       errors="0", skipped="0", time="0")
    suite.extend(cases)
    return suite


def _case(check: Check, classname: str) -> ET.Element:
    case = ET.Element("testcase", classname=classname, name=_xml_text(check.what), time="0")
    if not check.passed:
        failure = ET.SubElement(case, "failure", message=_xml_text(check.sentence()), type="AssertionError")
        failure.text = _xml_text(_failure_text(check))
    return case


def _failure_text(check: Check) -> str:
    """The check's fields one per line, for the CI page that shows a failure's body."""
    when = "never" if check.at_s is None else f"{check.at_s:.3f} s ({check.at_s / 60.0:.2f} min)"
    # Full precision here (the message rounds to 4 digits), for whoever reruns the numbers.
    measured = "none" if check.measured is None else str(check.measured)
    unit = f" {check.unit}" if check.unit and check.measured is not None else ""
    lines = [f"measured: {measured}{unit}", f"bound: {check.bound}", f"decided at: {when}"]
    return "\n".join(lines + ([f"detail: {check.detail}"] if check.detail else []))


def _ran(report: RunReport, classname: str) -> ET.Element:
    """The one test case of a report without checks, so that CI still lists the run; it
    fails only if the report itself says the run failed."""
    case = ET.Element("testcase", classname=classname, name="ran", time="0")
    if report.passed is False:
        ET.SubElement(case, "failure", message=_xml_text(f"{report.title}: failed"), type="AssertionError")
    return case
