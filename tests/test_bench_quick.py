"""The LMI scaling benchmark (bench/lmi_scaling.py) in quick mode: it runs, not how fast."""

import io

import numpy as np

from bench.lmi_scaling import main, pendulum_chain


def test_the_chain_of_two_is_the_digest_two_pendulum_case():
    plant = pendulum_chain(2)
    assert [h.tolist() for h in plant.H] == [[[-1.0, 0.0, 1.0, 0.0]], [[1.0, 0.0, -1.0, 0.0]]]
    coupling = plant.nominal.A - plant.A
    assert coupling.tolist() == [[0, 0, 0, 0], [-1, 0, 1, 0], [0, 0, 0, 0], [1, 0, -1, 0]]


def test_an_inner_pendulum_feels_both_neighbours():
    plant = pendulum_chain(3)
    assert plant.H[1].tolist() == [[1.0, 0.0, -2.0, 0.0, 1.0, 0.0]]
    assert np.array_equal(plant.nominal.A[3], plant.A[3] + plant.H[1][0])


def test_quick_benchmark_completes_with_optimal_rows_and_positive_times():
    out = io.StringIO()
    rows = main(["--quick", "--sizes", "2,4", "--repeat", "1"], out=out)
    assert {(r["N"], r["method"]) for r in rows} == {(n, m) for n in (2, 4) for m in ("static-sf", "dof")}
    for r in rows:
        assert r["status"] == "optimal", r
        assert r["wall_s"] > 0 and r["solve_s"] > 0
        assert r["min_alpha"] > 0 and r["max_real"] < 0 and r["nominal_max_real"] < 0
    assert [r["ratio"] for r in rows if r["N"] == 2] == [None, None]  # N=2 is the baseline
    assert all(r["ratio"] > 0 for r in rows if r["N"] == 4)
    text = out.getvalue()
    assert "machine:" in text and "noisy single-machine" in text and "| 4 | 8 | dof | optimal |" in text
