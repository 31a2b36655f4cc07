"""Open a local page in headless Chromium and record what went wrong: any test can render a
report page (a synthetic one, a real drill's) and look at it as a reviewer's browser does.

Use::

    with render(tmp_path / "index.html") as shown:
        assert not shown.problems
        assert shown.page.locator("#checks tbody tr").count() == 3

or, for one value::

    value, problems = inspect_page(path, "document.querySelectorAll('figure svg').length")

``render`` skips the calling test (pytest.skip) only when there is no Chromium binary or
playwright is not importable; every other failure is the test's failure.
"""

from __future__ import annotations

import importlib
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

# Debian's Chromium, not a playwright download: the machine runs offline. The flags keep
# the browser itself off the network (no component updates, sync, QUIC probes), so that any
# request seen is one the page made.
LAUNCH_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]
LOCAL_SCHEMES = ("file:", "data:")


def chromium_path() -> str | None:
    """The Chromium binary to drive, or None if there is none."""
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else shutil.which("chromium")


@dataclass
class Rendered:
    """A loaded page and what the browser reported while loading it. ``page`` is a playwright
    ``Page``, usable only inside the ``with render(...)`` block."""

    page: Any
    console_errors: list[str] = field(default_factory=list)  # console messages of type error or warning
    page_errors: list[str] = field(default_factory=list)  # uncaught exceptions
    foreign_requests: list[str] = field(default_factory=list)  # URLs not file: or data: (all aborted)

    @property
    def problems(self) -> list[str]:
        """Everything above in one list, empty for a clean page."""
        return ([f"console: {m}" for m in self.console_errors] + [f"page error: {e}" for e in self.page_errors]
                + [f"request: {url}" for url in self.foreign_requests])


def _require_chromium() -> str:
    executable = chromium_path()
    if executable is None:
        pytest.skip("no Chromium binary (/usr/bin/chromium or chromium on PATH) to render the page")
    try:
        importlib.import_module("playwright.sync_api")
    except ImportError:
        pytest.skip("playwright is not installed (pip install playwright)")
    return executable


@contextmanager
def render(path: str | Path, width: int = 1000, height: int = 800) -> Iterator[Rendered]:
    """Load ``path`` from disk in a fresh headless Chromium (its own empty profile) with a
    ``width`` x ``height`` viewport, once the page and anything it fetches have loaded."""
    executable = _require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=LAUNCH_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            shown = Rendered(page)
            page.on("console", lambda message: _console(shown, message))
            page.on("pageerror", lambda error: shown.page_errors.append(str(error)))
            page.on("request", lambda request: _request(shown, request.url))
            # A foreign request is recorded above and never leaves the machine.
            page.route("**/*", lambda route: route.continue_() if route.request.url.startswith(LOCAL_SCHEMES)
                       else route.abort())
            page.goto(Path(path).resolve().as_uri(), wait_until="networkidle")
            yield shown
        finally:
            browser.close()


def inspect_page(path: str | Path, script: str) -> tuple[Any, list[str]]:
    """The value of the JavaScript expression ``script`` on the loaded page, and its problems."""
    with render(path) as shown:
        return shown.page.evaluate(script), shown.problems


def _console(shown: Rendered, message: Any) -> None:
    if message.type in ("error", "warning"):
        shown.console_errors.append(f"{message.type}: {message.text}")


def _request(shown: Rendered, url: str) -> None:
    if not url.startswith(LOCAL_SCHEMES):
        shown.foreign_requests.append(url)
