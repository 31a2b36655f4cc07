"""The report page as a reviewer sees it: opened from disk in headless Chromium, it loads
without errors or network requests, its plots are drawn at a readable size, and the checks
table says what passed and what was measured."""

import pytest

from fieldloop.html_report import write_html
from tests.chromium import render
from tests.test_html_report import sample_report


@pytest.fixture(scope="module")
def page_path(tmp_path_factory):
    return write_html(sample_report(), tmp_path_factory.mktemp("report"))


def test_the_page_loads_cleanly_and_fetches_nothing(page_path):
    with render(page_path) as shown:
        assert shown.problems == []


def test_every_figure_is_drawn_at_a_readable_size(page_path):
    with render(page_path) as shown:
        figures = shown.page.locator("figure svg")
        assert figures.count() == len(sample_report().figures)
        for i in range(figures.count()):
            box = figures.nth(i).bounding_box()
            assert box is not None and box["width"] > 100 and box["height"] > 100, box
            assert figures.nth(i).locator("path").count() > 0


def test_the_checks_table_has_one_row_per_check_with_its_verdict_and_measurement(page_path):
    shown_values = ["SENSOR_FAIL", "0.3761 bar", "AUTO"]
    with render(page_path) as shown:
        rows = shown.page.locator("#checks tbody tr")
        checks = sample_report().checks
        assert rows.count() == len(checks)
        for i, (check, value) in enumerate(zip(checks, shown_values)):
            row = rows.nth(i)
            assert row.get_attribute("class") == ("pass" if check.passed else "fail")
            assert check.what in row.inner_text() and value in row.inner_text()
            assert row.locator("td.result").inner_text() == ("PASS" if check.passed else "FAIL")


def test_the_title_and_verdict_are_visible(page_path):
    with render(page_path) as shown:
        heading = shown.page.locator("h1")
        assert heading.is_visible()
        assert sample_report().title in heading.inner_text()
        assert shown.page.locator("#verdict").inner_text() == "FAIL"
        assert shown.page.title() == sample_report().title


def test_the_helper_sees_errors_and_foreign_requests(tmp_path):
    """The checks above mean something only if the helper would have caught a broken page."""
    page = tmp_path / "broken.html"
    page.write_text('<img src="http://203.0.113.1/x.png"><script>console.error("boom"); undefined_call()</script>')
    with render(page) as shown:
        assert shown.foreign_requests == ["http://203.0.113.1/x.png"]
        assert any("boom" in message for message in shown.console_errors)
        assert any("undefined_call" in error for error in shown.page_errors)
