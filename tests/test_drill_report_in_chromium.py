"""A real drill's report as a reviewer opens it: headless Chromium draws its plot, lists every
check with its verdict and measured value, and the page loads with no error and no request."""

import pytest

from fieldloop.drill_file import load_drill
from fieldloop.drills import report, run_drill
from fieldloop.html_report import write_html
from fieldloop.run_report import drill_run_report
from tests.chromium import render
from tests.conftest import REPO


@pytest.fixture(scope="module")
def drill_page(tmp_path_factory, db):
    run = run_drill(load_drill(REPO / "drills" / "level_sensor_fail.toml"), db)
    page = drill_run_report(run, report(run))
    return page, write_html(page, tmp_path_factory.mktemp("drill-report"))


def test_a_drill_report_renders_its_plot_checks_and_timeline_cleanly(drill_page):
    page, path = drill_page
    with render(path) as shown:
        assert shown.problems == []
        svg = shown.page.locator("figure svg")
        box = svg.first.bounding_box()
        assert svg.count() == 1 and box["width"] > 600 and box["height"] > 400, box
        assert svg.first.locator("path").count() > 50  # traces, limits, mode bars, event lines
        rows = shown.page.locator("#checks tbody tr")
        assert rows.count() == len(page.checks)
        for i, check in enumerate(page.checks):
            assert rows.nth(i).get_attribute("class") == "pass"
            assert check.what in rows.nth(i).inner_text()
        assert shown.page.locator("#events tbody tr").count() == len(page.events)
        assert page.controllers[0].sha256 in shown.page.locator("#controllers").inner_text()
