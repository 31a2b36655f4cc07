"""The boiler-header LMI designs (design/plants/boiler_lmi.py) and the shipped files built from them.

The shipped files are checked from scratch here (loader, discrete closed loop with the ZOH
plant, integral action, information structure, a short HIL run next to the PI baseline); the
synthesis itself is run once (a few seconds) and checked against the shipped file.
"""

import json

import numpy as np
import pytest
from scipy.signal import cont2discrete

from design.plants.boiler_lmi import (
    PARTIAL_OVERLAP, BoilerLmiRecipe, boiler_lmi_document, design_controller, design_model, real_controller,
    synthesize_boiler,
)
from design.closed_loop import closed_loop_matrix, from_error_form
from design.linearize import linearize
from design.lmi.common import SynthesisCheckError
from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from protocol.coefficients import load_coefficients
from simplant.boiler_header import BoilerHeader
from tests.conftest import BASELINE, REPO

DOF = REPO / "examples" / "boiler_dof.json"
OVERLAPPING = REPO / "examples" / "boiler_overlapping.json"
THESIS = [REPO / "examples" / f"boiler_thesis_{m}.json" for m in ("zoh", "tustin")]


@pytest.fixture(scope="module")
def lin():
    return linearize(BoilerHeader())


@pytest.fixture(scope="module")
def design(lin):
    return synthesize_boiler(BoilerLmiRecipe(), lin)


def discrete_radius(coeffs, lin):
    """Spectral radius of the file's controller (error form) with the ZOH plant, built here."""
    Ad, Bd, Cd, Dd, _ = cont2discrete((lin.A, lin.B, lin.C, lin.D), coeffs.Ts, method="zoh")
    c = coeffs.controller
    return np.abs(np.linalg.eigvals(closed_loop_matrix(Ad, Bd, Cd, from_error_form(c.A, c.B, c.C, c.D), Dd))).max()


def depends(coeffs, output, measurement):
    """Whether the file's output ``output`` depends on input ``measurement`` (through D or the states)."""
    c = coeffs.controller
    reach = np.abs(c.B[:, measurement]) > 0
    for _ in range(c.A.shape[0]):
        reach = reach | (np.abs(c.A) @ reach > 0)
    return bool(c.D[output, measurement] != 0 or np.any(np.abs(c.C[output]) @ reach > 0))


@pytest.mark.parametrize("path", [DOF, OVERLAPPING])
def test_shipped_lmi_files_load_against_the_dbc_and_are_stable_with_the_linearized_plant(path, db, lin):
    coeffs = load_coefficients(path, db=db)
    assert coeffs.Ts == 6.0
    assert discrete_radius(coeffs, lin) < 0.99
    design = json.loads(path.read_text())["metadata"]["design"]
    assert design["float32"]["ok"] and design["discretization"] == "tustin"
    assert design["real_checks"]["lmi_max_eigenvalue_from_real_controller"] < 0
    assert design["real_checks"]["real_closed_loop_max_real"] < 0


@pytest.mark.parametrize("path", [DOF, OVERLAPPING])
def test_shipped_lmi_controllers_have_one_integrator_per_loop(path, db):
    A = load_coefficients(path, db=db).controller.A
    at_one = np.abs(np.linalg.eigvals(A) - 1.0) < 1e-9
    assert at_one.sum() == 3  # the three z integrators; every other pole strictly inside
    assert np.abs(np.linalg.eigvals(A)[~at_one]).max() < 0.999


def test_decentralized_file_uses_each_loops_own_measurement_only(db):
    coeffs = load_coefficients(DOF, db=db)
    for i in range(3):
        for j in range(3):
            assert depends(coeffs, i, j) == (i == j)


def test_overlapping_design_drops_the_firing_from_temperature_channel_it_does_not_use(db):
    # The mask lets the firing rate use the steam temperature; the alpha-optimal controller
    # leaves that channel at rounding level (docs/lmi.md), so it is pruned, not shipped as 1e-17.
    design = json.loads(OVERLAPPING.read_text())["metadata"]["design"]
    assert design["recipe"]["structure"] == [list(r) for r in PARTIAL_OVERLAP]
    assert design["synthesis_checks"]["pruned_channels"] == [[1, 2], [1, 5]]
    assert not depends(load_coefficients(OVERLAPPING, db=db), 1, 2)


def short_hil_figures(db, files: dict, minutes: float = 25) -> dict:
    """``{name: {loop name: LoopFigures}}`` of the main job (load step at minute 10) per file."""
    figures = {}
    for name, path in files.items():
        report, _ = run_hil(load_coefficients(path, db=db), db, BusConfig("virtual", f"short-{name}"),
                            HilConfig(minutes=minutes))
        assert report.integrity_errors == 0
        figures[name] = {loop.name: loop for loop in report.loops}
    return figures


def test_a_short_hil_run_of_each_design_next_to_the_pi_baseline(db):
    figures = short_hil_figures(db, {"pi": BASELINE, "dof": DOF, "overlapping": OVERLAPPING})
    for name in ("dof", "overlapping"):
        f, pi = figures[name], figures["pi"]
        # Measured (docs/lmi.md): the level loop is far tighter than the PI's, the header and
        # the steam temperature somewhat looser; the bounds are what the docs report.
        assert f["drum_level"].max_abs_error < 0.25 * pi["drum_level"].max_abs_error
        assert f["header_pressure"].max_abs_error < 1.2 * pi["header_pressure"].max_abs_error
        assert f["steam_temperature"].max_abs_error < 1.5 * pi["steam_temperature"].max_abs_error
        assert f["header_pressure"].iae < 2.0 * pi["header_pressure"].iae
        assert f["steam_temperature"].iae < 2.0 * pi["steam_temperature"].iae


@pytest.mark.parametrize("path", THESIS)
def test_the_thesis_controller_discretized_at_6_s_is_unstable_with_this_plant(path, db, lin):
    # Reported as a row of the comparison table, not hidden: its poles at 1.13-1.23 rad/s lie
    # above the 0.52 rad/s Nyquist frequency of Ts = 6 s.
    coeffs = load_coefficients(path, db=db)
    assert discrete_radius(coeffs, lin) > 10


def test_synthesis_reproduces_the_shipped_decentralized_design(design, lin):
    shipped = json.loads(DOF.read_text())["metadata"]["design"]
    assert design.result.status == "optimal"
    assert [a is None for a in design.result.alpha] == [False, True, False]  # nothing couples into pressure
    assert np.allclose([a or 0 for a in design.result.alpha], [a or 0 for a in shipped["alpha"]], rtol=1e-3)
    assert design.checks["real_closed_loop_max_real"] == pytest.approx(
        shipped["real_checks"]["real_closed_loop_max_real"], rel=1e-2)


def test_synthesis_passes_its_checks_in_design_units_and_on_the_real_controller(design):
    c = design.result.checks
    assert c["lmi_max_eigenvalue"] < 0 and c["eigenvalues_in_region"] and c["structure_respected"]
    assert c["feedthrough_max_ratio"] <= 1 + 1e-6
    assert design.checks["lmi_max_eigenvalue_from_real_controller"] < 0
    assert design.checks["real_closed_loop_max_real"] < 0
    assert design.checks["unit_round_trip_relative_error"] < 1e-12


def test_undoing_the_units_is_exact(design):
    back = design_controller(design.controller, design.state_order, design.model)
    again, order, _ = real_controller(back, design.model)
    assert order == design.state_order
    for key in ("Ak", "Bk", "Ck", "Dk"):
        assert np.allclose(back[key], design.result.controller[key], rtol=1e-12, atol=1e-14)
        assert np.allclose(again[key], design.controller[key], rtol=1e-12, atol=1e-14)


def test_the_design_model_differs_from_the_plant_only_by_units_and_coordinates(lin):
    recipe = BoilerLmiRecipe()
    m = design_model(lin, recipe)
    # Same spectrum up to the time unit, and the factored interconnection is the coupling.
    aug = np.linalg.eigvals(np.block([[lin.A, np.zeros((11, 3))], [lin.C, np.zeros((3, 3))]]))
    assert np.sort_complex(np.linalg.eigvals(m.A) / recipe.T0) == pytest.approx(np.sort_complex(aug), abs=1e-9)
    active = [h for h in m.H if np.any(h)]
    # Level: steam flow drains the drum and swells the measured level (into its integrator);
    # temperature: the fuel; nothing couples into the pressure subsystem.
    assert [h.shape[0] for h in m.H] == [2, 1, 1] and not np.any(m.H[1])
    assert np.allclose(m.G @ np.vstack(active), m.A - m.A_design, atol=1e-9)


def test_emitting_refuses_a_design_without_a_controller(design):
    from dataclasses import replace

    with pytest.raises(SynthesisCheckError, match="no controller"):
        boiler_lmi_document(replace(design, controller={}))
