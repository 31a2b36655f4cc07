"""A coefficient file that carries its design plant is refused when the loop it closes with that
plant is unstable or its gain exceeds the declared bound; the design tools write the plant."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from fieldloop.designs import design_pi
from fieldloop.plant import load_plant
from protocol.closed_loop import error_form_loop, peak_gain, spectral_radius
from protocol.coefficients import MAX_STATES, CoefficientError, load_coefficients, parse_coefficients, seal
from protocol.database import load_database

REPO = Path(__file__).resolve().parents[2]
PI = REPO / "examples" / "boiler_pi.json"
MPC = REPO / "examples" / "boiler_mpc.json"
DB = load_database()


def _doc(path: Path = PI) -> dict:
    doc = json.loads(path.read_text())
    doc.pop("sha256")
    return doc


def _refusal(doc: dict) -> CoefficientError:
    with pytest.raises(CoefficientError) as info:
        parse_coefficients(seal(doc), db=DB)
    return info.value


def test_the_shipped_baseline_carries_its_design_plant_and_its_loop_is_stable_below_the_declared_bound():
    coeffs = load_coefficients(PI, db=DB)
    plant, k = coeffs.design_plant, coeffs.controller
    rho = spectral_radius(error_form_loop(plant.plant(), k.A, k.B, k.C, k.D))
    assert rho < plant.max_spectral_radius < 1.0
    assert peak_gain(k.A, k.B, k.C, k.D) <= plant.max_gain


def test_a_gain_scaled_by_a_million_is_refused_as_an_unstable_closed_loop():
    doc = _doc()
    doc["controller"]["D"] = [[1e6 * v for v in row] for row in doc["controller"]["D"]]
    error = _refusal(doc)
    assert error.field == "$.controller" and "unstable" in str(error)


def test_a_gain_of_1e308_is_refused_without_a_traceback():
    doc = _doc()
    doc["controller"]["D"][0][0] = 1e308
    error = _refusal(doc)
    assert error.field == "$.controller"


def test_a_controller_above_the_declared_gain_is_refused_even_when_its_loop_is_stable():
    doc = _doc()
    coeffs = parse_coefficients(seal(doc), db=DB)
    k = coeffs.controller
    doc["design_plant"]["max_gain"] = 0.5 * peak_gain(k.A, k.B, k.C, k.D)
    error = _refusal(doc)
    assert error.field == "$.controller" and "exceeds the declared max_gain" in str(error)


@pytest.mark.parametrize("bound", [0.0, 1.0, 1.5, -0.2])
def test_a_declared_spectral_radius_outside_zero_one_is_refused_naming_it(bound):
    doc = _doc()
    doc["design_plant"]["max_spectral_radius"] = bound
    assert _refusal(doc).field == "$.design_plant.max_spectral_radius"


def test_a_design_plant_of_the_wrong_shape_is_refused_naming_the_matrix():
    doc = _doc()
    doc["design_plant"]["B"] = [row[:2] for row in doc["design_plant"]["B"]]
    assert _refusal(doc).field.startswith("$.design_plant.B")


def test_a_design_plant_beyond_the_state_limit_is_refused_before_it_is_walked():
    doc = _doc()
    doc["design_plant"]["A"] = [[0.0]] * (MAX_STATES + 1)  # rows of the wrong width: only the count is read
    error = _refusal(doc)
    assert error.field == "$.design_plant.A" and f"{MAX_STATES + 1} states" in str(error)


def test_an_mpc_file_takes_no_design_plant():
    mpc = _doc(MPC)
    mpc["design_plant"] = copy.deepcopy(_doc()["design_plant"])
    error = _refusal(mpc)
    assert error.field == "$.design_plant" and "prediction model" in str(error)


def test_an_own_plant_pid_design_writes_the_plant_between_its_bound_signals():
    plant = load_plant("examples/plants/wood_berry.json")
    doc = design_pi(plant)
    block = doc["design_plant"]
    assert np.shape(block["B"])[1] == len(doc["bindings"]["outputs"])
    assert np.shape(block["C"])[0] == len(doc["bindings"]["inputs"])
    assert parse_coefficients(seal(doc)).design_plant is not None
