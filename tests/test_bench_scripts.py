"""The issue-8 benchmark scripts in quick mode: they run and print their tables (behaviour, never speed)."""

import io
import os

import numpy as np
import pytest

from bench import codec, controller_step, hil_speed
from protocol.database import load_database
from runtime.io_map import runtime_io
from runtime.modes import Fault


def _expected_coretype_line() -> str:
    # Read, never set: some processors need OPENBLAS_CORETYPE and the environment provides it.
    value = os.environ.get("OPENBLAS_CORETYPE")
    return f"OPENBLAS_CORETYPE: {value if value is not None else '(unset)'}"


def _common_header(text: str, module: str) -> None:
    assert f"command: python -m {module} --quick" in text
    assert "machine: " in text and "logical CPU(s)" in text and "date: " in text
    assert _expected_coretype_line() in text
    assert "noisy single-machine measurements" in text


# --- controller step ------------------------------------------------------------------------


def test_the_mimo_controller_is_11_states_3_in_3_out_stable_and_reproducible():
    db = load_database()
    a, b = controller_step.mimo_controller(db), controller_step.mimo_controller(db)
    c = a.controller
    assert (c.A.shape, c.B.shape, c.C.shape, c.D.shape) == ((11, 11), (11, 3), (3, 11), (3, 3))
    assert c.declared_stable and np.max(np.abs(np.linalg.eigvals(c.A))) < 1.0
    assert a.sha256 == b.sha256  # seeded


def test_the_lfilter_baseline_computes_the_same_pi_outputs_as_the_state_space_form():
    db = load_database()
    pi = controller_step.boiler_pi(db)
    assert controller_step.check_against_obvious(pi, controller_step.obvious_lfilter) < 1e-9
    assert controller_step.check_against_obvious(pi, controller_step.kernel_step_commit) < 1e-9


def test_the_obvious_supervisor_does_the_supervisors_job_on_the_fault_script():
    # The baseline of the whole-update comparison must be the same job, fault paths included.
    db = load_database()
    rio = runtime_io(db)
    for coeffs in (controller_step.boiler_pi(db), controller_step.mimo_controller(db)):
        check = controller_step.check_whole_update(coeffs, rio)
        assert check["same_modes_and_faults"] and check["max_abs_diff"] == 0.0
        assert check["fault_bits_seen"] == (Fault.SENSOR_TIMEOUT | Fault.INTEGRITY | Fault.OUT_OF_RANGE
                                            | Fault.ACTUATOR_MISMATCH | Fault.STALE)


def test_the_obvious_supervisor_check_detects_a_different_rule(monkeypatch):
    # The check above can fail: an obvious version that never recovers is caught.
    db = load_database()
    original = controller_step.ObviousSupervisor.__init__

    def never_recover(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.clean_cycles = 10**9

    monkeypatch.setattr(controller_step.ObviousSupervisor, "__init__", never_recover)
    check = controller_step.check_whole_update(controller_step.boiler_pi(db), runtime_io(db))
    assert not check["same_modes_and_faults"]


@pytest.mark.slow
def test_controller_step_quick_prints_its_table_for_both_controllers():
    out = io.StringIO()
    rows, whole, split = controller_step.main(["--quick"], out=out)
    text = out.getvalue()
    _common_header(text, "bench.controller_step")
    assert "| controller | states | implementation | us/step best |" in text
    impls = {(r["controller"], r["implementation"]) for r in rows}
    for name in ("boiler PI", "MIMO 11x3x3"):
        for impl in ("obvious numpy", "LtiKernel.step (output only)", "LtiKernel.step + commit", "Supervisor.update"):
            assert (name, impl) in impls
    assert ("boiler PI", "obvious lfilter") in impls and ("MIMO 11x3x3", "obvious lfilter") not in impls
    for r in rows:
        assert r["us_best"] > 0 and r["us_median"] >= r["us_best"] and r["ratio_numpy"] > 0
        if r["max_abs_diff"] is not None:
            assert r["max_abs_diff"] < 1e-9, r
    assert all(r["ratio_numpy"] == 1.0 for r in rows if r["implementation"] == "obvious numpy")
    assert text.count("target:") == 2
    assert [r["controller"] for r in whole] == ["boiler PI", "MIMO 11x3x3"]
    for r in whole:  # the obvious whole update does the supervisor's job: same outputs and modes
        assert r["max_abs_diff"] == 0.0 and r["same_modes_and_faults"] and r["ratio"] > 0
    assert "| Supervisor.update step (boiler PI) | calls per update |" in text and "| call | us |" in text
    parts = {r["part"]: r for r in split}
    assert split[0]["part"] == "Supervisor.update, whole" and split[0]["us_per_update"] > 0
    for step in ("detection: inputs (timeout, integrity window, range, stale)", "controllers (_run_controllers)",
                 "outputs: sources, limits, grid, commit (_compose)", "  of which kernel.step (stacked product, + u0)"):
        assert parts[step]["us_per_call"] > 0, step
    assert split[-1]["part"].startswith("rest:")  # what the timed steps do not cover is shown, not dropped


# --- codec ----------------------------------------------------------------------------------


def test_classic_can_frame_lengths_match_the_standard_figures():
    assert codec.stuffable_bits(8) == 98
    assert codec.frame_bits(8, "none") == 111
    assert codec.worst_case_stuff_bits(8) == 24
    assert codec.frame_bits(8, "worst") == 135
    assert [codec.frame_bits(d, "worst") for d in range(9)] == [55 + 10 * d for d in range(9)]  # Davis et al.
    assert codec.BITRATE / codec.frame_bits(8, "worst") == pytest.approx(7407.4, abs=0.1)


def test_stuffing_counts_one_bit_after_five_equal_bits_and_the_worst_case_pattern():
    assert codec.count_stuff_bits([0, 0, 0, 0]) == 0
    assert codec.count_stuff_bits([0] * 5) == 1
    assert codec.count_stuff_bits([0] * 10) == 2  # the stuff bit (1) ends the first run
    worst = [0] * 5
    while len(worst) < 98:  # after each stuff bit, four bits equal to it: one stuff bit per 4
        worst += [1 - worst[-1]] * 4
    worst = worst[:98]
    assert codec.count_stuff_bits(worst) == codec.worst_case_stuff_bits(8) == 24


def test_an_all_zero_empty_frame_has_its_exact_length():
    # 34 zero bits (SOF, id 0, RTR/IDE/r0, DLC 0, CRC of zeros = 0): 6 stuff bits, then 13 more.
    assert codec.crc15([0] * 19) == 0
    assert codec.exact_frame_bits(0x000, b"") == 34 + 6 + 13


def test_exact_lengths_of_real_frames_lie_between_unstuffed_and_worst_case():
    db = load_database()
    for name, values in codec.MESSAGES.items():
        c = codec.MessageCodec(db, name)
        for k in range(16):
            bits = codec.exact_frame_bits(c.frame_id, c.encode(values, k))
            assert 111 <= bits <= 135


def test_codec_quick_prints_the_bus_limit_and_throughput_tables():
    out = io.StringIO()
    limits, rows = codec.main(["--quick"], out=out)
    text = out.getvalue()
    _common_header(text, "bench.codec")
    assert "| message | id | DLC | bits unstuffed | bits worst-case stuffed |" in text
    assert "| BoilerSensors | 0x100 | 8 | 111 | 135 |" in text
    assert "| BoilerActuators | 0x200 | 8 | 111 | 135 |" in text
    assert {r["message"] for r in rows} == set(codec.MESSAGES)
    assert {r["path"] for r in rows} == {
        "encode + E2E protect", "E2E check + decode", "encode + protect + check + decode",
        "virtual bus send + recv", "full path via virtual bus",
    }
    for r in rows:
        assert r["fps"] > 0 and r["x_worst"] > 0 and r["x_exact"] > 0
    assert text.count("target:") == 2


# --- HIL speed ------------------------------------------------------------------------------


@pytest.mark.slow
def test_hil_speed_quick_runs_the_hour_and_prints_speed_profile_and_components():
    out = io.StringIO()
    result = hil_speed.main(["--quick", "--top", "5"], out=out)
    text = out.getvalue()
    _common_header(text, "bench.hil_speed")
    assert [row["run"] for row in result["speed"]] == ["60 min, inproc", "60 min, virtual"]
    for speed in result["speed"]:
        assert speed["plant_s"] == pytest.approx(3600.0) and speed["cycles"] == 601
        assert speed["x_best"] > 0 and speed["wall_best_s"] > 0
    assert "| run | runs | cycles | frames | plant s |" in text
    assert "Only the single boiler + header HIL is measured here" in text
    names = {name for name, _ in result["categories"]}
    assert {"plant model + RK4", "python-can virtual bus (incl. deepcopy, queue)",
            "runtime supervisor (modes, sources, limits, events)", "runtime fault detection (detection.py)",
            "runtime controller kernel (lti.py, kernel.py)", "cantools encode/decode"} <= names
    assert sum(s for _, s in result["categories"]) > 0
    assert len(result["top"]) == 5
    parts = [r["part"] for r in result["components"]]
    assert "Supervisor.update" in parts and any(p.startswith("plant node exchange") for p in parts)
    structural = [r["part"] for r in result["structural"]]
    assert "  of which Supervisor.update" in structural
    assert all(r["seconds"] > 0 for r in result["components"] if r["calls"] is not None)
    assert "| part | calls | per | us per call |" in text
