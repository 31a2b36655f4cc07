"""The multi-boiler PI baseline: structure, the independent closed-loop check, the shipped file."""

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import cont2discrete

from design.closed_loop import closed_loop_matrix, from_error_form
from design.linearize import linearize
from design.plants.multi_boiler_pi import BASELINE, TS, assemble, build_multi_boiler_pi_document, loop_kinds, loops
from design.pid import PidTuning
from protocol.coefficients import load_coefficients
from simplant.boiler_header import KPPH_TO_KG_S
from simplant.multi_boiler import CO_BOILERS, INPUT_NAMES, OUTPUT_NAMES, UTILITY_BOILERS, MultiBoilerHeader, input_index
from simplant.multi_boiler_node import load_multi_boiler_database

SHIPPED = Path(__file__).resolve().parents[2] / "examples" / "multi_boiler_pi.json"


@pytest.fixture(scope="module")
def coeffs():
    return load_coefficients(SHIPPED, db=load_multi_boiler_database())


@pytest.fixture(scope="module")
def document():
    return build_multi_boiler_pi_document()


def test_shipped_file_is_what_the_emitter_builds(coeffs, document):
    c = document["controller"]
    for key in ("A", "B", "C", "D", "Kaw"):
        assert getattr(coeffs.controller, key) == pytest.approx(np.array(c[key]), abs=1e-15), key
    assert list(coeffs.u0) == pytest.approx(document["operating_point"]["u0"], rel=1e-12)
    assert list(coeffs.du_max) == pytest.approx(document["limits"]["du_max"])


def test_every_actuator_of_the_dbc_is_bound_once(coeffs):
    assert len(coeffs.outputs) == len(INPUT_NAMES) == 15
    assert sorted(b.signal for b in coeffs.outputs) == sorted(set(b.signal for b in coeffs.outputs))


def test_co_firing_limits_are_the_burners(coeffs):
    for b in CO_BOILERS:
        j = input_index(b, "firing_rate")
        assert coeffs.outputs[j].signal == f"COFiring.{b.upper()}FiringRate"
        assert (coeffs.u_min[j], coeffs.u_max[j]) == (0.25, 1.0)
        assert coeffs.du_max[j] == pytest.approx(0.16 * TS / 60.0)  # 0.016 per 6 s sample


def test_header_master_moves_the_three_utility_firing_rates_alike(coeffs):
    i = [b.name for b in coeffs.inputs].index("header_pressure")
    rows = [input_index(b, "firing_rate") for b in UTILITY_BOILERS]
    D, C = coeffs.controller.D, coeffs.controller.C
    assert D[rows, i] == pytest.approx([0.4 * (1 + TS / 500.0)] * 3)
    assert np.count_nonzero(D[:, i]) == 3
    assert np.all(C[rows] == C[rows[0]])
    # Its anti-windup is the single loop's: A - Kaw C = Ti / (Ti + Ts) on its state.
    state = int(np.flatnonzero(coeffs.controller.B[:, i])[0])
    aw = coeffs.controller.A - coeffs.controller.Kaw @ coeffs.controller.C
    assert aw[state, state] == pytest.approx(500.0 / 506.0)


def test_closed_loop_on_the_linearized_plant_is_stable_recomputed_from_the_file(coeffs):
    # Independent of the emitter's own check: plant rebuilt here, controller read from the file.
    lin = linearize(MultiBoilerHeader())
    scale = np.array([1.0 / KPPH_TO_KG_S if b.name.endswith("steam_flow") else 1.0 for b in coeffs.inputs])[:, None]
    rows = [OUTPUT_NAMES.index(b.name) for b in coeffs.inputs]
    Ad, Bd, Cd, Dd, _ = cont2discrete((lin.A, lin.B, scale * lin.C[rows], scale * lin.D[rows]), coeffs.Ts, method="zoh")
    c = coeffs.controller
    M = closed_loop_matrix(Ad, Bd, Cd, from_error_form(c.A, c.B, c.C, c.D), Dd)
    rho = np.abs(np.linalg.eigvals(M)).max()
    assert rho < 1.0
    assert rho == pytest.approx(coeffs.metadata["design"]["checks"]["closed_loop_spectral_radius"], rel=1e-9)


def test_no_loop_opened_alone_makes_the_closed_loop_unstable(coeffs):
    opened = coeffs.metadata["design"]["checks"]["unstable_poles_with_loop_opened"]
    assert set(opened) == {b.name for b in coeffs.inputs}
    assert all(n == 0 for n in opened.values())


def test_linear_load_step_stays_inside_the_documented_bound_and_the_rate_limits(coeffs):
    step = coeffs.metadata["design"]["checks"]["load_step"]
    assert -0.15 < step["header_peak_deviation_mpa"] < -0.05
    assert all(ratio < 1.0 for ratio in step["largest_move_over_rate_limit"].values())


def test_emitter_refuses_a_tuning_that_destabilizes_the_linear_plant():
    tunings = {k: BASELINE[k] for k in loop_kinds()}
    tunings["header_pressure"] = PidTuning(Kp=6.0, Ti=60.0)  # the single boiler's: too fast here
    with pytest.raises(ValueError, match="unstable"):
        build_multi_boiler_pi_document(tunings)


def test_tunings_must_name_exactly_the_loop_kinds_of_the_set():
    with pytest.raises(ValueError, match="missing"):
        loops({"drum_level": PidTuning(1.0)})
    with pytest.raises(ValueError, match=r"unknown \['offgas_surplus'\]"):
        loops(dict(BASELINE))  # the baseline set has no off-gas master
    with pytest.raises(ValueError, match="co_loops"):
        loop_kinds("both")


def test_a_loop_with_one_output_is_the_plain_pi_section():
    plant_loops = loops({k: BASELINE[k] for k in loop_kinds()})
    ctrl = assemble(plant_loops, TS)
    i = [loop.name for loop in plant_loops].index("co1_steam_flow")
    j = input_index("co1", "firing_rate")
    t = BASELINE["co_steam_flow"]
    assert ctrl.D[j, i] == pytest.approx(t.Kp * (1 + TS / t.Ti))
    assert np.count_nonzero(ctrl.D[:, i]) == 1
