"""The boiler's mu design: the shipped files, the certificate recomputed from them, loop failure."""

import numpy as np
import pytest

from design.plants.boiler_io import LOOPS
from design.closed_loop import closed_loop_matrix, from_error_form
from design.plants.boiler_mu import discrete_plant
from design.mu.certificate import certify, loops_from_controller
from design.mu.failure import frozen_loop_run
from design.mu.interaction import paired_system
from design.mu.approximation import diagonal_approximation
from design.plant_model import boiler_header_plant
from protocol.coefficients import load_coefficients
from tests.conftest import REPO

MU = REPO / "examples" / "boiler_mu.json"
CENTRALIZED = REPO / "examples" / "boiler_centralized.json"
LOAD_STEP = 100 * 0.126  # 100 kpph in kg/s
FIRING = LOOPS.index("header_pressure")  # the firing-rate loop


@pytest.fixture(scope="module")
def mu(db):
    return load_coefficients(MU, db=db)


@pytest.fixture(scope="module")
def centralized(db):
    return load_coefficients(CENTRALIZED, db=db)


@pytest.fixture(scope="module")
def recomputed(mu):
    G = paired_system(boiler_header_plant())
    c = mu.controller
    states = [tuple(r) for r in mu.metadata["design"]["loop_states"]]
    loops = loops_from_controller(c.A, c.B, c.C, c.D, states, mu.Ts)
    grid = mu.metadata["design"]["certificate"]["grid"]
    return certify(G, diagonal_approximation(G).elements, loops, LOOPS, mu.Ts, grid["points"], grid["w_min"])


def test_the_mu_file_is_decentralized_at_ts_6(mu):
    assert mu.Ts == 6.0 and mu.metadata["method"] == "mu-independent"
    states = [tuple(r) for r in mu.metadata["design"]["loop_states"]]
    loops_from_controller(mu.controller.A, mu.controller.B, mu.controller.C, mu.controller.D, states, mu.Ts)


def test_the_certificate_recomputed_from_the_emitted_coefficients_matches_the_metadata(mu, recomputed):
    stored = mu.metadata["design"]["certificate"]
    assert recomputed.holds and stored["holds"]
    assert recomputed.margin == pytest.approx(stored["min_cH_minus_sigma_max_Htilde"], rel=1e-6)
    assert recomputed.margin > 0
    assert recomputed.w_at_margin == pytest.approx(stored["w_at_min"])
    assert recomputed.closed_loop_spectral_radius == pytest.approx(stored["closed_loop_spectral_radius"], rel=1e-9)
    assert recomputed.closed_loop_spectral_radius < 1


def test_the_boiler_pairing_passes_dic(recomputed):
    assert recomputed.dic["passed"] and recomputed.dic["mu_E0_upper"] == pytest.approx(0.2216, abs=1e-3)


def test_every_single_loop_failure_is_certified_with_a_positive_margin(mu, recomputed):
    stored = {f["failed_loop"]: f for f in mu.metadata["design"]["certificate"]["loop_failure"]}
    for f in recomputed.failure:
        assert f["holds"] and f["margin"] > 0
        assert f["margin"] == pytest.approx(stored[f["failed_loop"]]["margin"], rel=1e-6)
        assert "remaining loops" in f["statement"]


def test_with_the_firing_rate_output_frozen_the_independent_design_stays_stable_and_bounded(mu):
    states = mu.metadata["design"]["loop_states"][FIRING]
    c = mu.controller
    run = frozen_loop_run(discrete_plant(mu.Ts), {"A": c.A, "B": c.B, "C": c.C, "D": c.D}, FIRING, LOAD_STEP,
                          steps=2400, drop_states=tuple(states))
    assert run.spectral_radius < 1.0
    assert run.stable_and_bounded
    level, temperature = LOOPS.index("drum_level"), LOOPS.index("steam_temperature")
    assert abs(run.y[-1, level]) < 1e-4 and abs(run.y[-1, temperature]) < 1e-2  # the other loops still reject the load
    assert np.all(run.u[:, FIRING] == 0.0)


def test_the_centralized_controller_stabilizes_the_plant_with_all_loops_closed(centralized):
    plant = discrete_plant(centralized.Ts)
    c = centralized.controller
    k = from_error_form(c.A, c.B, c.C, c.D)
    radius = max(abs(np.linalg.eigvals(closed_loop_matrix(plant["A"], plant["B"], plant["C"], k, plant["D"]))))
    assert radius < 1.0


def test_the_centralized_controller_is_full_mimo(centralized):
    # Every actuator responds to every measurement: K(z) has no zero entry at a low frequency.
    from design.mu.frequency import StateSpace

    c = centralized.controller
    K = StateSpace(c.A, c.B, c.C, c.D, centralized.Ts).response(np.array([0.01]))[0]
    assert np.all(np.abs(K) > 1e-6 * np.abs(K).max())
