"""PI/PID emitter: state-space realization, anti-windup gain, and the emitted file."""

import math

import numpy as np
import pytest

from design.plants.boiler_pi import BASELINE, build_boiler_pid_document
from design.pid import PidTuning, decentralized_pid, pid_section
from protocol.coefficients import dump_coefficients, load_coefficients


def _run(section, errors):
    x = np.zeros(section.A.shape[0])
    out = []
    for e in errors:
        out.append(float((section.C @ x)[0] + section.D[0, 0] * e))
        x = section.A @ x + section.B[:, 0] * e
    return np.array(out)


def test_pi_section_is_the_backward_rectangle_difference_equation():
    t, Ts = PidTuning(Kp=2.0, Ti=30.0), 6.0
    e = np.array([1.0, 0.5, -0.25, 2.0, 0.0])
    expected = [t.Kp * (e[k] + Ts / t.Ti * e[: k + 1].sum()) for k in range(e.size)]
    assert _run(pid_section(t, Ts), e) == pytest.approx(expected)


def test_pid_derivative_is_a_filtered_backward_difference():
    t, Ts = PidTuning(Kp=1.0, Ti=math.inf, Td=12.0, N=4.0), 6.0
    tf = t.Td / t.N
    a, kd = tf / (tf + Ts), t.Kp * t.Td / (tf + Ts)
    e = np.array([0.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    d = [0.0]
    for k in range(1, e.size):
        d.append(a * d[-1] + kd * (e[k] - e[k - 1]))
    assert _run(pid_section(t, Ts), e) == pytest.approx(t.Kp * e + np.array(d))


def test_pure_gain_has_no_states():
    s = pid_section(PidTuning(Kp=3.0), 1.0)
    assert s.A.shape == (0, 0) and s.D[0, 0] == 3.0


def test_anti_windup_gain_is_hanus_and_schur_stable():
    s = pid_section(PidTuning(Kp=6.0, Ti=60.0), 6.0)
    assert s.Kaw == pytest.approx(s.B / s.D[0, 0])
    assert np.abs(np.linalg.eigvals(s.A - s.Kaw @ s.C)).max() == pytest.approx(60.0 / 66.0)


def test_decentralized_pid_is_block_diagonal_one_loop_per_pairing():
    c = decentralized_pid([PidTuning(1.0, 10.0), PidTuning(2.0), PidTuning(3.0, 20.0, 5.0)], 1.0)
    assert c.A.shape == (3, 3) and c.D.shape == (3, 3)  # 1 + 0 + 2 states
    assert np.count_nonzero(c.D - np.diag(np.diag(c.D))) == 0
    assert np.count_nonzero(c.B[:, 1]) == 0  # the pure gain loop owns no state


@pytest.mark.parametrize("bad", [dict(Kp=0.0), dict(Kp=1.0, Ti=0.0), dict(Kp=1.0, Td=-1.0), dict(Kp=float("nan"))])
def test_invalid_tunings_are_refused(bad):
    with pytest.raises(ValueError):
        PidTuning(**bad)


def test_baseline_document_loads_and_records_its_checks(tmp_path, db):
    doc = build_boiler_pid_document(dict(BASELINE), 6.0)
    path = tmp_path / "pi.json"
    dump_coefficients(doc, path)
    coeffs = load_coefficients(path, db=db)
    checks = coeffs.metadata["design"]["checks"]
    assert checks["closed_loop_spectral_radius"] < 1.0
    assert all(n == 0 for n in checks["unstable_poles_with_loop_opened"].values())


def test_emitter_refuses_a_tuning_that_destabilizes_the_linear_plant():
    tunings = dict(BASELINE)
    tunings["header_pressure"] = PidTuning(Kp=400.0, Ti=6.0)
    with pytest.raises(ValueError, match="unstable"):
        build_boiler_pid_document(tunings, 6.0)


def test_shipped_example_matches_what_the_emitter_produces(baseline_coeffs):
    doc = build_boiler_pid_document(dict(BASELINE), 6.0)
    for key in ("A", "B", "C", "D", "Kaw"):
        assert np.array_equal(getattr(baseline_coeffs.controller, key), np.array(doc["controller"][key]))
