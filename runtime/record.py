"""The per-cycle record: preallocated columns, a ring once a run outgrows them, and its CSV.

The cycle thread writes row :meth:`CycleLog.slot` and then counts it (``rows``); nothing is
allocated per row. A run longer than the log's ``capacity`` keeps its newest ``capacity`` rows
(:meth:`CycleLog.view` returns them in order): memory is bounded for a run of any length, and
:class:`runtime.cycle_stream.CycleStream` streams every row to disk meanwhile."""

from __future__ import annotations

import csv
import functools
from collections.abc import Callable
from pathlib import Path

import numpy as np

from protocol.errors import ConfigurationError
from runtime.modes import Fault, LoopMode
from runtime.qp.base import QpStatus


MAX_LOG_BYTES = 2 * 2**30  # a cycle log is preallocated: refuse one that would not fit
RING_BYTES = 256 * 2**20  # what a runtime keeps in memory of a long run (its newest cycles)


def row_bytes(p: int, m: int) -> int:
    """Bytes of one logged cycle with ``p`` inputs and ``m`` outputs (the columns below)."""
    return 8 + 8 + 8 + 8 + 8 + 1 + p * (8 + 8 + 1 + 1) + m * (8 + 1 + 2 + 2 + 4 + 8)


def ring_rows(cycles: int, p: int, m: int) -> int:
    """Rows a runtime keeps in memory for a run of ``cycles``: all of them, or as many of the
    newest as :data:`RING_BYTES` holds (at least one)."""
    return max(1, min(cycles, RING_BYTES // row_bytes(p, m)))


class CycleLog:
    """Fixed-capacity columns; one row per executed cycle, the newest ``capacity`` kept. No
    allocation per row. ``rows``: cycles recorded so far (it keeps counting past capacity)."""

    def __init__(self, capacity: int, input_names: list[str], output_names: list[str]):
        p, m = len(input_names), len(output_names)
        need = capacity * row_bytes(p, m)
        if need > MAX_LOG_BYTES:
            raise ConfigurationError("cycles", f"{capacity} cycles need a {need / 2**30:.1f} GiB cycle log, more than "
                                               f"{MAX_LOG_BYTES / 2**30:.0f} GiB; keep fewer in memory (a runtime "
                                               "keeps the newest, runtime.record.ring_rows, and streams the rest)")
        self.capacity = capacity
        self.input_names, self.output_names = list(input_names), list(output_names)
        self.k = np.zeros(capacity, dtype=np.int64)
        self.t = np.zeros(capacity)  # loop time of the deadline, s
        self.lateness = np.zeros(capacity)  # wall s
        self.compute = np.zeros(capacity)  # wall s, controller and limits
        self.io = np.zeros(capacity)  # wall s, read + write
        self.overrun = np.zeros(capacity, dtype=bool)
        self.y = np.zeros((capacity, p))
        self.setpoint = np.zeros((capacity, p))
        self.input_valid = np.zeros((capacity, p), dtype=bool)
        self.input_integrity = np.zeros((capacity, p), dtype=bool)
        self.u = np.zeros((capacity, m))
        self.mode = np.zeros((capacity, m), dtype=np.int8)
        self.faults = np.zeros((capacity, m), dtype=np.int16)
        self.solver_status = np.zeros((capacity, m), dtype=np.int16)  # QP of the loop's kernel
        self.solver_iterations = np.zeros((capacity, m), dtype=np.int32)
        self.solve_time = np.zeros((capacity, m))  # wall s
        self.rows = 0

    def slot(self) -> int:
        """The index the next row is written at."""
        return self.rows % self.capacity

    @property
    def kept(self) -> int:
        """Rows held: the newest ``min(rows, capacity)``."""
        return min(self.rows, self.capacity)

    @property
    def first_row(self) -> int:
        """The run's row number of the oldest row held."""
        return self.rows - self.kept

    def view(self, name: str) -> np.ndarray:
        """The rows held of a column, oldest first (a view until the ring wraps, then a copy)."""
        column = getattr(self, name)
        if self.rows <= self.capacity:
            return column[: self.rows]
        head = self.rows % self.capacity
        return np.concatenate((column[head:], column[:head]))

    def header(self) -> list[str]:
        """The CSV column names (:meth:`write_csv`)."""
        return [name for names, _, _ in self._blocks() for name in names]

    def csv_rows(self, start: int, stop: int) -> list[list]:
        """CSV cells of the run's rows ``start`` to ``stop`` (half open, all still held)."""
        if not self.first_row <= start <= stop <= self.rows:
            raise ValueError(f"rows {start}..{stop} are not held (held: {self.first_row}..{self.rows})")
        first = start % self.capacity
        # A slice where the rows do not wrap: a view, where an index array would copy each block
        # (the copies were most of a few rows' cost, and CycleStream formats a few at a time).
        rows = (slice(first, first + stop - start) if first + stop - start <= self.capacity
                else np.arange(start, stop) % self.capacity)
        blocks = [_cells(values[rows], cell) for _, values, cell in self._blocks()]
        return [[c for part in row for c in part] for row in zip(*blocks)]

    def write_csv(self, path: str | Path) -> None:
        """Write the log as CSV: one header row, then one row per executed cycle.

        Columns, per cycle (``<in>``: each input signal, ``<loop>``: each output signal):

        - ``k`` cycle index; ``t_s`` loop time of the deadline, s;
        - ``lateness_s`` wake-up after the deadline (0.0 in virtual time), ``compute_s``
          controller and limits, ``io_s`` bus read + write: wall s;
        - ``overrun`` 1 when the cycle overran its period, else 0;
        - ``y_<in>`` measurement and ``sp_<in>`` setpoint, the signal's DBC unit (``nan``: none);
        - ``valid_<in>`` 1 when the input was valid this cycle; ``integrity_error_<in>`` 1 when
          its frame failed the E2E checks;
        - ``u_<loop>`` output sent, the signal's DBC unit;
        - ``mode_<loop>`` one of OFF, MANUAL, AUTO, FALLBACK (:class:`runtime.modes.LoopMode`);
        - ``faults_<loop>`` the active :class:`runtime.modes.Fault` flags joined by ``+``
          (SENSOR_TIMEOUT, INTEGRITY, OUT_OF_RANGE, ACTUATOR_MISMATCH, NUMERICAL, SAFE_MOVE,
          STALE, in that order), ``NONE`` when none is;
        - ``qp_status_<loop>`` the loop's QP outcome (:class:`runtime.qp.base.QpStatus`:
          OPTIMAL, ITERATION_LIMIT, INFEASIBLE, NUMERICAL), ``NONE`` when no QP drove the loop
          this cycle; ``qp_iterations_<loop>``; ``qp_time_s_<loop>`` solve time, wall s.

        Floats are written shortest round-trip (``repr``): ``float(cell)`` gives back the
        logged value exactly.
        """
        with open(path, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(self.header())
            writer.writerows(self.csv_rows(self.first_row, self.rows))

    def _blocks(self) -> list[tuple[list[str], np.ndarray, Callable]]:
        """Per group of columns: their names, the array (rows x columns) and its cell format."""
        ins, outs = self.input_names, self.output_names
        return [
            (["k"], self.k, int), (["t_s"], self.t, repr), (["lateness_s"], self.lateness, repr),
            (["compute_s"], self.compute, repr), (["io_s"], self.io, repr), (["overrun"], self.overrun, int),
            ([f"y_{n}" for n in ins], self.y, repr), ([f"sp_{n}" for n in ins], self.setpoint, repr),
            ([f"valid_{n}" for n in ins], self.input_valid, int),
            ([f"integrity_error_{n}" for n in ins], self.input_integrity, int),
            ([f"u_{n}" for n in outs], self.u, repr),
            ([f"mode_{n}" for n in outs], self.mode, lambda v: _MODE_NAMES.get(v, str(v))),
            ([f"faults_{n}" for n in outs], self.faults, fault_names),
            ([f"qp_status_{n}" for n in outs], self.solver_status, lambda v: _QP_NAMES.get(v, str(v))),
            ([f"qp_iterations_{n}" for n in outs], self.solver_iterations, int),
            ([f"qp_time_s_{n}" for n in outs], self.solve_time, repr),
        ]


_MODE_NAMES = {int(m): m.name for m in LoopMode}
_QP_NAMES = {int(status): status.name for status in QpStatus} | {0: "NONE"}


@functools.lru_cache(maxsize=256)
def fault_names(bits: int) -> str:
    """A cycles.csv fault cell: the flags' names joined by ``+``, ``NONE`` for none (bits
    without a name, if any, as their integer)."""
    names = Fault.names(bits)
    unnamed = bits & ~sum(int(f) for f in Fault)
    return "+".join(names + ([str(unnamed)] if unnamed else [])) or "NONE"


def _cells(values: np.ndarray, cell: Callable) -> list[list]:
    """Per row of a column (1-D) or of a block of columns (2-D), its cells. ``tolist`` first:
    ``repr`` of a Python float is the shortest text that reads back as the same float."""
    rows = values[:, None] if values.ndim == 1 else values
    return [[cell(v) for v in row] for row in rows.tolist()]
