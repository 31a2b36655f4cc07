"""bench/zenoh_roundtrip.py in quick mode: two processes, every path measured, one table, the
targets stated."""

import io

from bench import zenoh_roundtrip


def test_quick_round_trip_measures_both_paths_and_prints_ratios():
    result = zenoh_roundtrip.measure(20)
    assert all(result[path]["n"] == 20 for path in ("bare", "bare_hop", "frames", "fieldloop"))
    out = io.StringIO()
    zenoh_roundtrip.report(result, "test", out)
    text = out.getvalue()
    assert "bare Zenoh ping-pong" in text and "| p50 / bare |" in text
    assert text.count("target: round trip p50 within 2x") == 2
    assert "reference: the whole runtime cycle against the echo with a thread hop" in text
