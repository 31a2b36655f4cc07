"""A progress bar for long work (LMI iterations, mu candidate searches, MPC tuning, HIL runs).

The library reports progress through a plain ``report(done, total)`` callback so it never
imports rich; this module turns that callback into a ``rich.progress`` bar on stderr, so
stdout stays clean (``--json`` output is parsed by scripts).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def _ignore(done: int, total: int) -> None:
    """The disabled report: prints nothing."""


def _stderr_console() -> Console:
    """A console on the current ``sys.stderr`` (looked up per call: tests swap it)."""
    return Console(file=sys.stderr)


@contextmanager
def progress(description: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A rich.progress bar on stderr (description, bar, done/total, elapsed, ETA); yields
    report(done, total). enabled=False (e.g. --json): yields a no-op, prints nothing."""
    if not enabled:
        yield _ignore
        return
    # On a non-terminal stderr rich draws nothing live and prints the final bar once at exit.
    bar = Progress(
        SpinnerColumn(),
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=_stderr_console(),
        transient=False,
    )
    with bar:
        task = bar.add_task(description, total=None)

        def report(done: int, total: int) -> None:
            """Move the bar to ``done`` of ``total`` (the total may change between calls)."""
            bar.update(task, completed=max(0, done), total=max(0, total))

        yield report
