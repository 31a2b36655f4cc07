"""bench/zenoh_roundtrip.py and bench/zenoh_path.py in quick mode: two processes, every path
measured (every segment stamped), one table, the targets stated."""

import io
import math
import tempfile

from bench import zenoh_path, zenoh_roundtrip


def test_quick_round_trip_measures_both_paths_and_prints_ratios():
    result = zenoh_roundtrip.measure(20)
    assert all(result[path]["n"] == 20 for path in ("bare", "bare_hop", "bare_gap", "frames", "fieldloop"))
    out = io.StringIO()
    zenoh_roundtrip.report(result, "test", out)
    text = out.getvalue()
    assert "bare Zenoh ping-pong" in text and "| p50 / bare |" in text
    assert text.count("target: round trip p50 within 2x") == 2
    assert "reference: the whole runtime cycle against the echo with a thread hop" in text
    assert "reference: the whole runtime cycle against the bare ping-pong after the integration step" in text


def test_quick_path_breakdown_stamps_every_segment_in_both_processes():
    with tempfile.TemporaryDirectory() as scratch:
        stamps = zenoh_path.measure(20, f"{scratch}/runtime.json")
    assert all(len(stamps[name]) >= 20 for name in ("p:start", "p:got", "r:take_in", "r:read_out", "r:put_out"))
    rows = zenoh_path.segments(stamps)
    assert [label for label, _ in rows[:-1]] == [label for label, _, _ in zenoh_path.SEGMENTS]
    assert all(math.isfinite(us) for _, us in rows) and rows[-1][1] > 0  # the trip ends after it starts
    out = io.StringIO()
    zenoh_path.report(rows, 20, "test", out)
    assert "| segment (20 rounds) | median us |" in out.getvalue() and "sum of the segments' medians" in out.getvalue()
