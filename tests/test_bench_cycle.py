"""bench/cycle.py in quick mode: it runs every size and prints its table and targets (shape, never speed)."""

import re

import pytest

from bench import cycle


@pytest.mark.slow  # about 12 s: it builds the 1000-loop plant and runs every size
def test_the_quick_cycle_bench_prints_a_row_per_size_and_every_target(capsys):
    assert cycle.main(["--quick", "--cycles", "12"]) == 0
    text = capsys.readouterr().out
    assert "command: python -m bench.cycle --quick --cycles 12" in text and "noisy single-machine" in text
    rows = re.findall(r"^\| (boiler|\d+ loops) \| (\d+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| "
                      r"([\d.]+) / ([\d.]+) / ([\d.]+) \|$", text, re.M)
    assert [int(r[1]) for r in rows] == list(cycle.SIZES)
    assert all(float(r[2]) > 0 and float(r[3]) > 0 for r in rows)
    assert all(float(r[i]) > 0 for r in rows for i in (5, 6, 7))  # read, update, write
    assert re.search(r"^growth: cycle\(1000\) / cycle\(100\) = [\d.]+", text, re.M)
    assert len(re.findall(r"^target: .*: (met|not met)$", text, re.M)) == 4


def test_the_synthetic_plant_has_three_signals_per_frame_and_block_diagonal_files_of_100_loops():
    case = cycle.synthetic_case(300)
    assert len(case.io.inputs) == len(case.io.outputs) == 300
    assert all(len(m.signals) == 2 + 3 for m in case.db.messages if m.name.startswith(("Sensors", "Actuators")))
    assert sorted(case.controllers) == ["pi1", "pi2", "pi3"]
    c = case.controllers["pi2"].controller
    assert c.A.shape == (100, 100) and (c.D != 0).sum() == 100  # diagonal: one loop per input
