"""Progress reports of long design work as plain ``progress(done, total)`` callbacks.

The library draws nothing (it must not depend on a terminal library); a caller passes a
callback, e.g. the command line's bar (``fieldloop_cli/progress.py``) or a test's list.
``done`` and ``total`` count work units (iterations, frequency points, candidate tunings);
``total`` is fixed for one run, and a run that stops early reports ``done == total`` last, so
a bar always completes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

Progress = Callable[[int, int], None]


def report(progress: Progress | None, done: int, total: int) -> None:
    """``progress(done, total)`` unless ``progress`` is None."""
    if progress is not None:
        progress(done, total)


@contextmanager
def counting(progress: Progress | None, total: int) -> Iterator[Callable[[int], None]]:
    """Yields ``step(done)``, which reports ``done`` of ``total``. Leaving the block without an
    exception (an early ``break`` or ``return`` included) reports ``total`` of ``total``."""

    def step(done: int) -> None:
        report(progress, min(done, total), total)

    yield step
    report(progress, total, total)


def stages(progress: Progress | None, sizes: Sequence[int]) -> tuple[Progress | None, ...]:
    """One callback per consecutive stage of ``sizes`` units, reporting onto one fixed total
    ``sum(sizes)``; each stage's own ``done / total`` is rescaled onto its units (so a stage
    may count in any unit). All None when ``progress`` is None."""
    if progress is None:
        return (None,) * len(sizes)
    total = sum(sizes)
    offsets = [sum(sizes[:k]) for k in range(len(sizes))]
    return tuple(_stage(progress, offset, size, total) for offset, size in zip(offsets, sizes))


def _stage(progress: Progress, offset: int, size: int, total: int) -> Progress:
    def stage(done: int, stage_total: int) -> None:
        filled = size if stage_total <= 0 else size * min(max(done, 0), stage_total) // stage_total
        progress(offset + filled, total)

    return stage
