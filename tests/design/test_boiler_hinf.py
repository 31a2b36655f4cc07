"""The boiler's structured PI designs for load rejection (design/plants/boiler_hinf.py) and the files.

What is asserted is what the designs guarantee, on any machine. The shipped files load, are
stable with the ZOH plant, have one integrator per loop and their information structure, and
the gain stored in each is certified again here from scratch: a fresh analysis LMI gives the
certificate, both LMIs are rebuilt from ``K`` in numpy (negative), the decay and the mask hold,
and the Hamiltonian norm is below the file's bound, which is below a stated fraction of the PI
baseline's; the overlap is no worse than the decentralized design.

The synthesis is a local iteration whose iterates differ in their last bits between BLAS
kernels (a run on another CPU ends elsewhere), so its reruns (slow tier) assert the same
guarantees, never the digits of the shipped files.
"""

import json

import numpy as np
import pytest

from design.plants.boiler_hinf import (
    A_MIN, GAIN_BOUND, baseline_gain, load_channel, loop_blocks, real_controller, stored_start, synthesize,
)
from design.plants.boiler_lmi import DECENTRALIZED, PARTIAL_OVERLAP, BoilerLmiRecipe, checked_boiler_document, design_model
from design.lmi.structured_hinf import structured_hinf
from design.linearize import linearize
from design.mu.approximation import hinf_norm
from design.mu.frequency import StateSpace
from protocol.coefficients import load_coefficients
from runtime.slots import dependency, groups
from simplant.boiler_header import BoilerHeader
from tests.conftest import BASELINE, REPO
from tests.design.test_boiler_lmi import depends, discrete_radius, short_hil_figures
from tests.numerics import assert_normwise_close, sum_rel

DECENTRALIZED_FILE = REPO / "examples" / "boiler_hinf_pi.json"
OVERLAPPING_FILE = REPO / "examples" / "boiler_hinf_overlapping.json"
FILES = [DECENTRALIZED_FILE, OVERLAPPING_FILE]
BASELINE_FRACTION = 0.6  # each shipped bound is below this share of the PI baseline's norm
SHORT_RUN = 40  # iterations of the slow tier's reruns (the shipped files ran to convergence)
HINF_REL = 1e-4  # the Hamiltonian H-infinity test bisects to 1e-6 relative: ten times that, and more


@pytest.fixture(scope="module")
def lin():
    return linearize(BoilerHeader())


@pytest.fixture(scope="module")
def channel(lin):
    """The design model and the load channel the designs were made on."""
    recipe = BoilerLmiRecipe()
    model = design_model(lin, recipe)
    return model, *load_channel(lin, recipe, model)


def meta(path):
    return json.loads(path.read_text())["metadata"]["design"]


def mask_of(structure):
    return np.hstack([np.asarray(structure, bool)] * 2)  # a loop that sees y_j also sees z_j


def certify(channel, K, structure):
    """One analysis step at ``K`` (no iteration): the method's own independent checks."""
    model, Bw, Cz, Dzw = channel
    return structured_hinf(model.A, model.B, model.C, Bw, Cz, Dzw, mask=mask_of(structure), K0=K,
                           a_min=A_MIN * BoilerLmiRecipe().T0, gain_bound=GAIN_BOUND, max_iterations=0)


def baseline_hinf(channel):
    """``||T_zw||_inf`` of the PI baseline on the design model, by the Hamiltonian test."""
    model, Bw, Cz, Dzw = channel
    K = baseline_gain(BoilerLmiRecipe())
    return hinf_norm(StateSpace(model.A + model.B @ K @ model.C, Bw, Cz, Dzw))


@pytest.mark.parametrize("path", FILES)
def test_shipped_files_load_and_are_stable_with_the_linearized_plant(path, db, lin):
    coeffs = load_coefficients(path, db=db)
    assert coeffs.Ts == 6.0
    assert discrete_radius(coeffs, lin) < 0.995
    m = meta(path)
    assert m["float32"]["ok"] and m["discretization"] == "tustin"
    assert m["real_checks"]["real_closed_loop_max_real"] < -0.0019
    assert m["hinf"] <= m["certified_bound"] < m["baseline_hinf"]


@pytest.mark.parametrize("path", FILES)
def test_shipped_files_are_one_integrator_per_loop(path, db):
    A = load_coefficients(path, db=db).controller.A
    assert A.shape == (3, 3) and np.allclose(np.linalg.eigvals(A), 1.0)


@pytest.mark.parametrize("path", FILES)
def test_the_stored_gain_is_the_files_controller(path, lin):
    # The metadata's gain, emitted again, is the controller the file runs: the certificate
    # below is about the file, not about a number beside it.
    d = json.loads(path.read_text())
    m = d["metadata"]["design"]
    controller = real_controller(np.array(m["gain_design_units"]), BoilerLmiRecipe())
    again = checked_boiler_document(controller, d["Ts"], m["discretization"], d["metadata"]["method"], {},
                                    loop_blocks(controller), lin)
    for key in ("A", "B", "C", "D"):
        assert_normwise_close(again["controller"][key], d["controller"][key], sum_rel(3), key)


@pytest.mark.parametrize("path", FILES)
def test_the_shipped_gain_is_certified_again_from_scratch(path, channel):
    m = meta(path)
    r = certify(channel, np.array(m["gain_design_units"]), m["structure"])  # raises if a check fails
    assert r.checks["brl_max_eigenvalue"] < 0 and r.checks["decay_max_eigenvalue"] < 0
    assert r.checks["structure_respected"] and r.checks["closed_loop_max_real"] < -r.checks["a_min"]
    assert r.hinf <= m["certified_bound"] * (1 + 1e-6)  # the file's bound holds here
    # A fresh certificate reaches it: the analysis step is convex in P for a fixed K, so it
    # finds the bound again up to its solver's tolerance (1 %, the method's own bump).
    assert r.gamma <= m["certified_bound"] * 1.01


@pytest.mark.parametrize("path", FILES)
def test_the_shipped_bound_is_well_below_the_pi_baselines(path, channel):
    baseline = baseline_hinf(channel)
    assert meta(path)["baseline_hinf"] == pytest.approx(baseline, rel=HINF_REL)
    assert meta(path)["certified_bound"] < BASELINE_FRACTION * baseline


def test_the_decentralized_file_uses_each_loops_own_measurement_only(db):
    coeffs = load_coefficients(DECENTRALIZED_FILE, db=db)
    assert all(depends(coeffs, i, j) == (i == j) for i in range(3) for j in range(3))


def test_the_overlapping_file_fires_on_the_steam_temperature_too(db):
    coeffs = load_coefficients(OVERLAPPING_FILE, db=db)
    allowed = np.array(PARTIAL_OVERLAP, bool)
    assert all(depends(coeffs, i, j) == allowed[i, j] for i in range(3) for j in range(3))
    # Not a rounding-level channel: at the recipe's unit errors (2 kPa, 3 degC) the firing
    # rate's move from the temperature is a sizeable fraction of its move from the pressure.
    D = coeffs.controller.D
    assert abs(D[1, 2] * 3.0) > 0.05 * abs(D[1, 1] * 0.002)


def test_the_runtime_moves_firing_and_spray_as_one_group(db):
    # The firing rate depends on the temperature sensor: a temperature fault must move both.
    coeffs = load_coefficients(OVERLAPPING_FILE, db=db)
    assert groups(dependency(coeffs), coeffs) == [[0], [1, 2]]


def test_the_overlap_is_no_worse_than_the_decentralized_design_of_its_run():
    m = meta(OVERLAPPING_FILE)
    runs = m["overlap_starts"]
    assert m["certified_bound"] <= m["decentralized_start"]["certified_bound"]
    assert m["certified_bound"] == min([m["decentralized_start"]["certified_bound"]] + [r["certified_bound"] for r in runs])


def test_the_overlapping_file_stores_the_start_it_won_from(channel):
    m = meta(OVERLAPPING_FILE)
    start = stored_start(json.loads(OVERLAPPING_FILE.read_text()))  # decentralized, finite, 3 x 6
    winner = min(m["overlap_starts"], key=lambda r: r["certified_bound"])
    assert certify(channel, start, DECENTRALIZED).hinf == pytest.approx(winner["start_hinf"], rel=HINF_REL)


@pytest.mark.slow
def test_a_rerun_from_the_pi_baseline_and_the_stored_start_keeps_the_guarantees(lin, channel):
    # Both stages, shortened: what holds on any machine is the certificate, a bound well
    # below the baseline's, and an overlap no worse than the decentralized result of the run.
    start = stored_start(json.loads(OVERLAPPING_FILE.read_text()))
    design = synthesize(PARTIAL_OVERLAP, lin=lin, max_iterations=SHORT_RUN, overlap_starts_from=[start])
    first, r = design.decentralized, design.result
    baseline = baseline_hinf(channel)
    assert first.gamma < 0.75 * baseline and first.checks["structure_respected"]
    assert r.gamma <= first.gamma and r.hinf <= r.gamma * (1 + 1e-6)
    assert np.all(r.K[~mask_of(PARTIAL_OVERLAP)] == 0)
    assert design.checks["real_closed_loop_max_real"] < -A_MIN * 0.95
    assert design.loop_blocks in (((0, 1), (1, 3)), ((0, 1), (1, 2), (2, 3)))


@pytest.mark.slow
def test_a_short_hil_run_next_to_the_pi_baseline(db):
    # Measured (docs/lmi.md): the load-weighted design trades header pressure for steam
    # temperature and level; the bounds are what the docs report, with margin.
    figures = short_hil_figures(db, {"pi": BASELINE, "hinf": DECENTRALIZED_FILE, "overlap": OVERLAPPING_FILE})
    pi = figures["pi"]
    for name in ("hinf", "overlap"):
        f = figures[name]
        assert f["steam_temperature"].max_abs_error < 0.85 * pi["steam_temperature"].max_abs_error
        assert f["drum_level"].max_abs_error < 0.5 * pi["drum_level"].max_abs_error
        assert f["header_pressure"].max_abs_error < 1.25 * pi["header_pressure"].max_abs_error
