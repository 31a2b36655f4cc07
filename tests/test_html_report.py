"""The report page as text: self-contained (nothing fetched from anywhere), every user text
escaped, the figures' SVG inlined without its XML prolog. tests/test_report_in_chromium.py
looks at the same page in a browser."""

import dataclasses
import io
import re
from html.parser import HTMLParser

import matplotlib
import pytest

from fieldloop.html_report import write_html
from fieldloop.report_model import Check, ControllerFile, Figure, RunReport, Table, TimelineEvent

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the headless backend)

ATTACK = "<script>alert(1)</script>"


def matplotlib_svg(title: str = "steam pressure") -> str:
    """A real plot as matplotlib writes it: XML prolog, DOCTYPE, namespaces, paths."""
    fig, ax = plt.subplots(figsize=(8, 3.5), layout="constrained")
    minutes = [i / 10 for i in range(301)]
    ax.plot(minutes, [8 + 0.4 * (1 - 0.9 ** (10 * m)) * (m > 5) for m in minutes], label="pressure")
    ax.axhline(8.5, color="tab:red", linestyle="--", label="bound")
    ax.set(title=title, xlabel="time (min)", ylabel="bar")
    ax.legend()
    text = io.StringIO()
    fig.savefig(text, format="svg")
    plt.close(fig)
    return text.getvalue()


def sample_report(**changes) -> RunReport:
    """A drill report with some of everything; ``changes`` replace fields."""
    report = RunReport(
        title="Boiler: steam sensor fails at 5 min",
        kind="drill",
        passed=False,
        summary=(("Plant", "boiler (examples/boiler_pi.json)"), ("Duration", "30.00 min"), ("Seed", "7")),
        checks=(
            Check("fault detected", True, "SENSOR_FAIL", "SENSOR_FAIL", at_s=312.0, detail="within 12 s"),
            Check("max deviation of steam pressure", True, 0.3761, "<= 0.5", "bar", 540.0),
            Check("mode after fault", False, "AUTO", "MANUAL", at_s=None, detail="stayed in AUTO"),
        ),
        tables=(Table("Loop performance", ("Loop", "IAE", "Max error"), (("pressure", "1.82", "0.376"),
                                                                          ("level", "0.41", "0.052"))),),
        figures=(Figure("Steam pressure against its bound", matplotlib_svg()),),
        events=(TimelineEvent(0.0, "mode", "pressure", "AUTO"),
                TimelineEvent(300.0, "fault", "pressure", "sensor_fail injected"),
                TimelineEvent(312.0, "fault", None, "SENSOR_FAIL detected")),
        controllers=(ControllerFile("boiler_pi", "examples/boiler_pi.json", "9f2c" * 16, "pi", "active at start"),),
        versions=(("fieldloop", "0.1.0"), ("numpy", "2.4.6")),
        source='[drill]\ntitle = "steam sensor fails"\n',
    )
    return dataclasses.replace(report, **changes)


class _Links(HTMLParser):
    """Every src/href value in the page, xlink:href included."""

    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.links += [value or "" for name, value in attrs if name in ("src", "href") or name.endswith(":href")]



def _page(tmp_path, report: RunReport | None = None) -> str:
    return write_html(report or sample_report(), tmp_path / "report").read_text(encoding="utf-8")


def test_the_page_references_nothing_off_the_machine(tmp_path):
    page = _page(tmp_path)
    parser = _Links()
    parser.feed(page)
    assert parser.links, "the SVG's xlink:href uses should have been seen"
    assert [link for link in parser.links if not link.startswith(("#", "data:"))] == []
    assert not re.search(r"url\(\s*['\"]?\s*(https?:)?//", page)


def test_the_page_loads_no_script(tmp_path):
    assert "<script" not in _page(tmp_path).lower()


@pytest.mark.parametrize("field, value", [
    ("title", ATTACK),
    ("summary", ((ATTACK, ATTACK),)),
    ("checks", (Check(ATTACK, False, ATTACK, ATTACK, ATTACK, 1.0, ATTACK),)),
    ("tables", (Table(ATTACK, (ATTACK,), ((ATTACK,),)),)),
    ("figures", (Figure(ATTACK, matplotlib_svg()),)),
    ("events", (TimelineEvent(1.0, ATTACK, ATTACK, ATTACK),)),
    ("controllers", (ControllerFile(ATTACK, ATTACK, ATTACK, ATTACK, ATTACK),)),
    ("versions", ((ATTACK, ATTACK),)),
    ("source", ATTACK),
])
def test_user_text_is_escaped_wherever_it_appears(tmp_path, field, value):
    page = _page(tmp_path, sample_report(**{field: value}))
    assert ATTACK not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page


def test_the_svg_is_inlined_without_its_prolog(tmp_path):
    prolog = '\ufeff<?xml version="1.0"?>\n<!-- made by hand -->\n<!DOCTYPE svg [ <!ENTITY e "x"> ]>\n'
    svg = '<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 10 10"><path d="M0 0 L10 10"/></svg>'
    page = _page(tmp_path, sample_report(figures=(Figure("real", matplotlib_svg()), Figure("hand", prolog + svg))))
    assert "<?xml" not in page and "made by hand" not in page and "ENTITY" not in page
    assert page.count("<!DOCTYPE") == 1 and page.startswith("<!DOCTYPE html>")
    assert f"<figure>\n{svg}\n<figcaption>hand</figcaption>" in page
    assert page.count("<svg") == 2


def test_a_run_without_criteria_has_no_badge(tmp_path):
    assert 'class="badge' in _page(tmp_path)
    assert 'class="badge' not in _page(tmp_path, sample_report(passed=None, checks=()))


def test_decided_at_is_in_minutes_or_never(tmp_path):
    rows = re.findall(r'<tr class="(pass|fail)">(.*?)</tr>', _page(tmp_path))
    assert [(css, re.findall(r"(\d+\.\d\d min|never)", row)) for css, row in rows] == [
        ("pass", ["5.20 min"]), ("pass", ["9.00 min"]), ("fail", ["never"])]


def test_an_undecodable_file_name_does_not_stop_the_report(tmp_path):
    name = b"boiler_\xff.json".decode("utf-8", "surrogateescape")
    report = sample_report(controllers=(ControllerFile(name, name, "0" * 64, "pi", "active at start"),))
    assert "boiler_\\udcff.json" in _page(tmp_path, report)
