"""Independent designs on a stable 3x3 and an unstable 2x2: the condition holds, the loop is stable."""

import numpy as np
import pytest

from design.closed_loop import closed_loop_matrix
from design.mu.certificate import zoh
from design.mu.independent import design_independent
from design.mu.interaction import paired_system
from design.plant_model import load_plant_file
from design.discretize import discretize
from tests.conftest import REPO


def _design(name, Ts=1.0):
    lin = load_plant_file(REPO / "examples" / "plants" / f"{name}.json")
    G = paired_system(lin)
    return G, design_independent(G, Ts, lin.output_names, points=60)


@pytest.fixture(scope="module")
def stable():
    return _design("stable_3x3")


@pytest.fixture(scope="module")
def unstable():
    return _design("unstable_2x2")


def _full_loop_radius(G, design):
    c = design.controller
    k = discretize(c["Ak"], c["Bk"], c["Ck"], c["Dk"], design.Ts, "tustin")
    Gd = zoh(G, design.Ts)
    ctrl = {"Ak": k.A, "Bk": k.B, "Ck": k.C, "Dk": k.D}
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(Gd.A, Gd.B, Gd.C, ctrl, Gd.D)))))


def test_stable_3x3_loops_satisfy_the_mu_condition_at_every_grid_frequency(stable):
    _, design = stable
    cert = design.certificate
    assert np.all(cert.h.max(axis=1) < cert.c_h)
    assert cert.margin > 0


def test_stable_3x3_full_closed_loop_is_stable_by_eigenvalues(stable):
    G, design = stable
    assert _full_loop_radius(G, design) < 1.0


def test_stable_3x3_every_single_loop_failure_is_certified(stable):
    _, design = stable
    assert all(f["holds"] for f in design.certificate.failure)


def test_unstable_2x2_approximation_keeps_its_one_rhp_pole(unstable):
    _, design = unstable
    assert design.approximation.unstable_plant == design.approximation.unstable_approximation == 1


def test_unstable_2x2_loops_satisfy_the_condition_and_the_full_loop_is_stable(unstable):
    G, design = unstable
    assert design.certificate.margin > 0
    assert _full_loop_radius(G, design) < 1.0


def test_unstable_2x2_failure_of_the_stabilizing_loop_is_not_certified(unstable):
    # The remaining loop's plant still holds the RHP pole that its Gtilde element lacks.
    _, design = unstable
    failure = {f["failed_loop"]: f for f in design.certificate.failure}
    assert not failure["y1"]["holds"] and not failure["y1"]["unstable_pole_counts_equal"]


@pytest.mark.parametrize("fixture", ["stable", "unstable"])
def test_the_examples_keep_integral_action_in_every_loop_and_no_offset(fixture, request):
    _, design = request.getfixturevalue(fixture)
    assert design.integral.allowed
    assert all(design.certificate.integral)
    offsets = design.report(tuple(f"y{i + 1}" for i in range(len(design.loops))))["steady_state_offsets"]
    # An integrator makes the offset exactly 0; DC solves round near 1e-13 (cond(I - A_cl) < 1e3).
    assert all(abs(row["offset_design_loop"]) < 1e-9 and abs(row["offset_full_loop"]) < 1e-9 for row in offsets)
