"""bench/startup.py in quick mode: it times every case in fresh interpreters and prints its
table and targets (shape, never speed)."""

import re

from bench import startup


def test_the_quick_startup_bench_prints_each_case_against_the_baseline_and_both_targets(capsys):
    assert startup.main(["--quick", "--runs", "1"]) == 0
    text = capsys.readouterr().out
    assert "command: python -m bench.startup --quick --runs 1" in text and "noisy single-machine" in text
    rows = re.findall(r"^\| (baseline: .*|fieldloop .*) \| ([\d.]+) \| ([\d.]+) \|$", text, re.M)
    assert [r[0] for r in rows] == [label for label, _ in startup.CASES]
    assert float(rows[0][2]) == 1.0 and all(float(r[1]) > 0 for r in rows)
    assert len(re.findall(r"^target: .*: (met|not met)", text, re.M)) == 2


def test_the_main_job_case_imports_what_the_command_line_imports_and_more():
    cases = dict(startup.CASES)
    assert set(cases["fieldloop --help"]) < set(cases["fieldloop hil --no-plot"])
