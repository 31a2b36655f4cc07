"""A progress bar for long work (LMI iterations, mu candidate searches, MPC tuning, HIL runs).

The library reports progress through a plain ``report(done, total)`` callback so it never
imports a terminal library; this module turns that callback into click's progress bar on
stderr, so stdout stays clean (``--json`` output is parsed by scripts). click is loaded by
every command already; rich's bar cost each ``fieldloop hil`` about 30 ms of imports (rich
stays in the monitor, whose live table needs it).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import click


def _ignore(done: int, total: int) -> None:
    """The disabled report: prints nothing."""


def _elapsed(start: float) -> str:
    """``elapsed H:MM:SS`` since ``start`` (``time.monotonic()``, s)."""
    minutes, seconds = divmod(int(time.monotonic() - start), 60)
    return f"elapsed {minutes // 60}:{minutes % 60:02d}:{seconds:02d}"


@contextmanager
def _final_line(description: str) -> Iterator[Callable[[int, int], None]]:
    """Off a terminal nothing is drawn live (click's bar would print its label only): one line
    at the end says how far the work got, spaced as the bar's fields: ``description  done/total
    elapsed H:MM:SS``."""
    last = [0, 0]
    start = time.monotonic()

    def report(done: int, total: int) -> None:
        last[:] = max(0, done), max(0, total)

    try:
        yield report
    finally:
        click.echo(f"{description}  {last[0]}/{last[1]}  {_elapsed(start)}", err=True)


@contextmanager
def progress(description: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A progress bar on stderr (description, bar, done/total, ETA, elapsed); yields
    report(done, total). enabled=False (e.g. --json): yields a no-op, prints nothing."""
    if not enabled:
        yield _ignore
        return
    stream = sys.stderr  # looked up per call: tests swap it
    if not stream.isatty():
        with _final_line(description) as report_line:
            yield report_line
        return
    start = time.monotonic()
    with click.progressbar(length=0, label=description, file=stream, show_pos=True,
                           item_show_func=lambda _: _elapsed(start)) as bar:

        def report(done: int, total: int) -> None:
            """Move the bar to ``done`` of ``total`` (the total may change between calls)."""
            bar.length = max(0, total)
            bar.update(max(0, done) - bar.pos)

        yield report
