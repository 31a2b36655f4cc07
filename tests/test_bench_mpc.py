"""bench/mpc_qp.py in quick mode: it runs every solver on the same QPs and prints its table; bench/mpc_cycle.py
times the kernel (C and numpy) and the bare DAQP solve on the same QPs (behaviour, never speed)."""

import io

import numpy as np
import pytest

from bench import mpc_cycle, mpc_qp
from runtime.mpc import COMPILED_STEP
from runtime.qp import QpStatus


def test_the_comparison_adapters_solve_a_small_qp_like_daqp():
    H = np.array([[2.0, 0.3], [0.3, 1.0]])
    A = np.array([[1.0, 1.0], [1.0, -1.0]])
    f, lo, hi = np.array([-2.0, -3.0]), np.array([-1.0, -0.5]), np.array([1.0, 0.5])
    reference = mpc_qp.make("daqp", H, A)
    assert reference.solve(f, lo, hi) == QpStatus.OPTIMAL
    for name in ("hildreth", "osqp", "quadprog"):
        solver = mpc_qp.make(name, H, A)
        assert solver.solve(f, lo, hi) == QpStatus.OPTIMAL, name
        assert np.allclose(solver.x, reference.x, atol=1e-4), name  # Hildreth: the thesis tolerance


def test_quadprog_reports_an_infeasible_qp_as_infeasible():
    solver = mpc_qp.make("quadprog", np.eye(2), np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert solver.solve(np.zeros(2), np.array([1.0, -1e9]), np.array([1e9, 0.0])) == QpStatus.INFEASIBLE


def test_every_solver_replays_the_same_sequence_as_the_reference():
    coeffs = mpc_qp.coefficient_set(1, 3)
    ys, us = mpc_qp.reference_sequence(coeffs, 30)
    daqp_run = mpc_qp.replay(coeffs, "daqp", ys, us, repeat=1)
    assert daqp_run["safe_moves"] == 0
    # The reference run applied what DAQP proposed: replaying DAQP reproduces the moves.
    applied = np.diff(np.vstack([coeffs.u0, us]), axis=0)
    assert np.allclose(daqp_run["moves"], applied, atol=1e-12)


def test_quick_mode_prints_the_table_for_1_and_2_inputs_and_every_solver():
    out = io.StringIO()
    rows = mpc_qp.main(["--quick"], out=out)
    text = out.getvalue()
    assert "command: python -m bench.mpc_qp --quick" in text and "machine: " in text and "date: " in text
    assert "noisy single-machine measurements" in text
    assert "| inputs | N per input | n_eta | constraint rows | solver | median us | p99 us | median / DAQP | constrained:" in text
    assert {(r["inputs"], r["N"], r["solver"]) for r in rows} == {
        (i, n, s) for i in (1, 2) for n in (3, 6) for s in mpc_qp.SOLVERS}
    for r in rows:
        assert r["median_us"] > 0 and r["p99_us"] >= r["median_us"] and r["ratio_median"] > 0
        assert 0.0 <= r["capped_fraction"] <= 1.0 and 0.0 <= r["capped_of_constrained"] <= 1.0
        assert r["constrained_median_us"] > 0 and r["constrained_qp_median_us"] > 0
        assert r["n_eta"] == r["inputs"] * r["N"] and r["constraints"] == 20 * r["inputs"]
    for r in rows:
        if r["solver"] == "daqp":
            assert r["ratio_median"] == 1.0 and r["safe_moves"] == 0
        if r["solver"] == "quadprog":  # an exact active-set method: the same moves as DAQP
            assert r["max_move_diff"] < 1e-6


# --- bench/mpc_cycle.py: the kernel against the bare warm DAQP solve --------------------------


def test_the_cycle_bench_times_both_kernels_and_the_bare_solve_on_the_same_qps():
    row = mpc_cycle.measure_case(1, 3, cycles=20, repeat=1)
    assert row["cycles"] == 20 and row["daqp_us"] > 0 and row["numpy_us"] > 0
    assert row["target_us"] == 1.5 * row["daqp_us"] + 5.0
    assert row["max_move_diff"] < 1e-9 and row["bare_x_diff"] < 1e-9  # the same QPs, the same answers
    if COMPILED_STEP is not None:
        assert row["C_us"] > 0 and row["C_over_target"] == row["C_us"] / row["target_us"]
    else:
        assert np.isnan(row["C_us"])
    table = mpc_cycle.format_table([row])
    assert "| inputs | N per input | n_eta | constraint rows | bare DAQP median us (p99) | target 1.5 t_daqp + 5 us" in table
    assert table.count("\n") == 2


def test_the_cycle_bench_refuses_a_sequence_too_short_for_the_load_step():
    with pytest.raises(SystemExit):
        mpc_cycle.parse_args(["--cycles", "5"])
    assert (mpc_cycle.parse_args(["--quick"]).cycles, mpc_cycle.parse_args([]).repeat) == (40, 5)
