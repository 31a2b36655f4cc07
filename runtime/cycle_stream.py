"""The cycle log streamed to a CSV file while the run goes on, flushed every ``flush_s``.

A thread of its own takes the rows the cycle thread has completed (:class:`runtime.record.
CycleLog` counts a row only once it is written), formats them and appends them to the file,
then flushes it to the operating system: a process killed with SIGKILL loses at most the
rows of the last ``flush_s``; nothing in the cycle thread waits for the disk. The formatting
is cut into chunks of a few rows (about 70 us of interpreter lock each here) with a pause after
each (:func:`runtime.lock_pacing.pause_until_next`): a cycle thread that wakes waits at most
one chunk for the lock, never a whole drain. Should the writer fall a whole ring behind (the disk stalls for longer
than the log holds), the rows it missed are counted in ``lost`` and noted in the file as a
comment line; the run itself is never held up.
"""

from __future__ import annotations

import csv
import threading
from pathlib import Path

from runtime.lock_pacing import pause_until_next
from runtime.record import CycleLog

FLUSH_S = 0.5  # well inside the "at most one second lost" promise, whatever the scheduler does
_CHUNK_ROWS = 4  # rows formatted per hold of the interpreter lock (about 70 us here)


class CycleStream:
    """Append ``log``'s rows to ``path`` (header first) from a background thread; a context
    manager, and :meth:`close` writes what is left."""

    def __init__(self, log: CycleLog, path: str | Path, flush_s: float = FLUSH_S):
        self.log = log
        self.path = Path(path)
        self.flush_s = flush_s
        self.written = log.rows  # the run's next row to write
        self.lost = 0
        self._file = open(self.path, "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(log.header())
        self._file.flush()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cycle-stream", daemon=True)
        self._thread.start()

    def __enter__(self) -> CycleStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            self._drain()

    def _drain(self, final: bool = False) -> None:
        """Write every completed row not written yet, then flush."""
        log = self.log
        stop = log.rows
        # Rows this close to being overwritten may change while a chunk is formatted: skip them.
        margin = log.capacity // 8
        while self.written < stop:
            oldest_safe = log.rows - log.capacity + margin
            if self.written < oldest_safe:
                missed = min(oldest_safe, stop) - self.written
                self.lost += missed
                self._file.write(f"# {missed} cycles not written: the writer fell a ring behind the log\n")
                self.written += missed
                continue
            end = min(stop, self.written + _CHUNK_ROWS)
            self._csv.writerows(log.csv_rows(self.written, end))
            self.written = end
            if not final and self.written < stop:
                pause_until_next(self._rows, log.rows)
        self._file.flush()

    def _rows(self) -> int:
        return self.log.rows

    def close(self) -> None:
        """Stop the thread and write the rows left; idempotent."""
        if self._file.closed:
            return
        self._stop.set()
        self._thread.join()
        self._drain(final=True)
        self._file.close()
