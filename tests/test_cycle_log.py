"""cycles.csv as a reader sees it: one header row and one row per cycle, modes, faults and QP
outcomes by name, every float the shortest text that reads back as the same float."""

import csv
import math

import pytest

from hypothesis import given
from hypothesis import strategies as st

from runtime.modes import Fault, LoopMode
from runtime.qp import QpStatus
from runtime.record import CycleLog

INPUTS, OUTPUTS = ["HeaderPressure", "DrumLevel"], ["FiringRate", "FeedwaterFlow"]
FLOAT_COLUMNS = ("t_s", "lateness_s", "compute_s", "io_s", "y_", "sp_", "u_", "qp_time_s_")


def _log(rows: int = 3) -> CycleLog:
    """A log of ``rows`` cycles: FiringRate in AUTO, FeedwaterFlow in FALLBACK on two faults."""
    log = CycleLog(rows, INPUTS, OUTPUTS)
    for r in range(rows):
        log.k[r], log.t[r] = r, 6.0 * r
        log.mode[r] = [LoopMode.AUTO, LoopMode.FALLBACK]
        log.faults[r] = [Fault.NONE, Fault.OUT_OF_RANGE | Fault.STALE]
        log.solver_status[r] = [QpStatus.OPTIMAL, 0]
    log.rows = rows
    return log


def _rows(log: CycleLog, tmp_path) -> list[dict[str, str]]:
    path = tmp_path / "cycles.csv"
    log.write_csv(path)
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _float_cells(row: dict[str, str]) -> dict[str, str]:
    return {name: cell for name, cell in row.items() if name.startswith(FLOAT_COLUMNS)}


def test_there_is_one_header_row_and_one_row_per_cycle(tmp_path):
    _log(5).write_csv(tmp_path / "cycles.csv")
    assert (tmp_path / "cycles.csv").read_text().count("\n") == 5 + 1


def test_a_loop_in_fallback_on_two_faults_reads_as_their_names(tmp_path):
    row = _rows(_log(), tmp_path)[0]
    assert row["mode_FeedwaterFlow"] == "FALLBACK"
    assert row["faults_FeedwaterFlow"] == "OUT_OF_RANGE+STALE"


def test_a_loop_without_faults_reads_none_not_an_empty_cell(tmp_path):
    row = _rows(_log(), tmp_path)[0]
    assert row["mode_FiringRate"] == "AUTO" and row["faults_FiringRate"] == "NONE"


def test_every_mode_and_fault_cell_is_in_the_documented_vocabulary(tmp_path):
    log = _log(len(LoopMode))
    log.mode[:, 0] = [int(m) for m in LoopMode]
    log.faults[:, 0] = [int(Fault.SENSOR_TIMEOUT | Fault.INTEGRITY | Fault.ACTUATOR_MISMATCH),
                        int(Fault.NUMERICAL), int(Fault.SAFE_MOVE), int(Fault.NONE)]
    rows = _rows(log, tmp_path)
    assert [r["mode_FiringRate"] for r in rows] == ["OFF", "MANUAL", "AUTO", "FALLBACK"]
    assert [r["faults_FiringRate"] for r in rows] == ["SENSOR_TIMEOUT+INTEGRITY+ACTUATOR_MISMATCH", "NUMERICAL",
                                                     "SAFE_MOVE", "NONE"]


def test_the_qp_status_reads_as_its_name_and_none_without_a_qp(tmp_path):
    row = _rows(_log(), tmp_path)[0]
    assert (row["qp_status_FiringRate"], row["qp_status_FeedwaterFlow"]) == ("OPTIMAL", "NONE")


def test_floats_are_written_shortest_and_read_back_exactly(tmp_path):
    log = _log(1)
    log.lateness[0] = 3.1e-05
    log.u[0] = [0.1 + 0.2, 0.949]  # the first carries the noise of its computation, the second none
    log.solve_time[0] = [0.000123456789012, 0.0]
    row = _rows(log, tmp_path)[0]
    assert row["lateness_s"] == "3.1e-05"  # not a fixed-point 0.000031000
    assert (row["u_FiringRate"], row["u_FeedwaterFlow"]) == ("0.30000000000000004", "0.949")
    assert float(row["qp_time_s_FiringRate"]) == 0.000123456789012


def test_no_setpoint_reads_as_nan(tmp_path):
    log = _log(1)
    log.setpoint[0] = [float("nan"), 85.0]
    row = _rows(log, tmp_path)[0]
    assert math.isnan(float(row["sp_HeaderPressure"])) and row["sp_DrumLevel"] == "85.0"


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


@given(values=st.lists(_any_float, min_size=12, max_size=12))
def test_every_float_written_parses_back_to_the_same_float(tmp_path_factory, values):
    log = _log(1)
    log.t[0], log.lateness[0], log.compute[0], log.io[0] = values[:4]
    log.y[0], log.setpoint[0], log.u[0], log.solve_time[0] = (values[4:6], values[6:8], values[8:10],
                                                              values[10:12])
    cells = _float_cells(_rows(log, tmp_path_factory.mktemp("log"))[0])
    assert len(cells) == 12
    written = [float(cells[c]) for c in cells]
    # repr distinguishes what == does not: -0.0 from 0.0, and makes nan equal to nan.
    assert [repr(v) for v in written] == [repr(v) for v in values]


def test_a_log_too_large_for_memory_is_refused_naming_the_cycles():
    from protocol.errors import ConfigurationError
    from runtime.record import CycleLog

    with pytest.raises(ConfigurationError, match="cycles: 10000000001 cycles need a") as info:
        CycleLog(10_000_000_001, ["DrumLevel"], ["FeedwaterFlow"])
    assert info.value.field == "cycles"


def _record(log: CycleLog, k: int) -> None:
    """One cycle as the executor writes it: the row at the log's slot, then counted."""
    r = log.slot()
    log.k[r], log.t[r] = k, 6.0 * k
    log.rows += 1


def test_a_run_longer_than_the_log_keeps_its_newest_cycles_in_order(tmp_path):
    log = CycleLog(5, INPUTS, OUTPUTS)
    for k in range(12):
        _record(log, k)
    assert log.rows == 12 and log.kept == 5 and log.first_row == 7
    assert log.view("k").tolist() == [7, 8, 9, 10, 11]
    assert [int(row["k"]) for row in _rows(log, tmp_path)] == [7, 8, 9, 10, 11]


def test_a_runtime_of_any_length_keeps_a_bounded_log():
    from runtime.record import RING_BYTES, row_bytes, ring_rows

    rows = ring_rows(10**15, len(INPUTS), len(OUTPUTS))  # --minutes 1e9 at 1 kHz and more
    assert rows * row_bytes(len(INPUTS), len(OUTPUTS)) <= RING_BYTES
    assert ring_rows(601, len(INPUTS), len(OUTPUTS)) == 601  # a run that fits is kept whole


def _streamed(path) -> list[str]:
    return [row["k"] for row in csv.DictReader(line for line in open(path, encoding="utf-8")
                                               if not line.startswith("#"))]


def test_the_stream_has_every_cycle_on_disk_within_a_second_while_the_run_goes_on(tmp_path):
    import time

    from runtime.cycle_stream import CycleStream

    log = CycleLog(1000, INPUTS, OUTPUTS)
    with CycleStream(log, tmp_path / "cycles.csv") as stream:
        for k in range(50):
            _record(log, k)
        deadline = time.monotonic() + 1.0 + 2.0  # the promise, plus slack for a loaded machine
        while len(_streamed(stream.path)) < 50 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _streamed(stream.path) == [str(k) for k in range(50)]  # on disk before close
    assert _streamed(stream.path) == [str(k) for k in range(50)] and stream.lost == 0


def test_a_writer_that_falls_a_ring_behind_counts_and_notes_what_it_missed(tmp_path):
    from runtime.cycle_stream import CycleStream

    log = CycleLog(8 * 64, INPUTS, OUTPUTS)
    stream = CycleStream(log, tmp_path / "cycles.csv", flush_s=3600.0)  # it never wakes by itself
    for k in range(3000):
        _record(log, k)
    stream.close()
    written = [int(k) for k in _streamed(stream.path)]
    assert stream.lost == 3000 - len(written) > 0
    assert written == list(range(3000 - len(written), 3000))  # the newest, in order, none twice
    assert "cycles not written" in (tmp_path / "cycles.csv").read_text()


def test_a_run_that_fits_its_log_is_streamed_whole_however_short(tmp_path):
    from runtime.cycle_stream import CycleStream

    log = CycleLog(3, INPUTS, OUTPUTS)
    with CycleStream(log, tmp_path / "cycles.csv") as stream:
        for k in range(3):
            _record(log, k)
    assert _streamed(stream.path) == ["0", "1", "2"] and stream.lost == 0
