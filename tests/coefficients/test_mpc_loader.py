"""protocol.coefficients, kind laguerre_mpc (format 2): what the loader accepts and what it rejects.

Every rejection corrupts one thing in a valid document, reseals it and checks that the error
names the JSON path. The valid documents come from design.laguerre (a boiler firing-rate MPC
and the shipped 3x3 example).
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.laguerre import MpcCheckError, MpcTuning, design_laguerre_mpc
from design.plants.boiler_mpc import boiler_mpc_plant
from design.plants.boiler_mpc import boiler_mpc_fields
from design.laguerre.emit import mpc_document
from design.laguerre.plant import select_plant
from protocol.coefficients import (
    FORMAT_V1, FORMAT_V2, CoefficientError, LaguerreMpcController, LtiController, dump_coefficients,
    load_coefficients, parse_coefficients, seal,
)
from protocol.database import load_database
from simplant.boiler_header import BoilerHeader

DB = load_database()
TS = 6.0
EXAMPLE = "examples/boiler_mpc.json"


@pytest.fixture(scope="module")
def firing_document() -> dict:
    model = BoilerHeader()
    mvs, cvs = ["firing_rate"], ["header_pressure"]
    d = design_laguerre_mpc(boiler_mpc_plant(mvs, cvs, TS, model), MpcTuning(a=(0.7,), N=(4,), Np=60, R=(0.3,), instants=(0, 1, 2)))
    return mpc_document(d, TS, boiler_mpc_fields(model, mvs, cvs, TS, [0.25], [1.0], [0.016]))


@pytest.fixture
def document(firing_document) -> dict:
    return copy.deepcopy(firing_document)


def rejected(document: dict, path: str, text: str = "") -> CoefficientError:
    with pytest.raises(CoefficientError) as info:
        parse_coefficients(seal(document))
    assert info.value.path == path, info.value
    assert path in str(info.value) and text in str(info.value), info.value
    return info.value


def test_the_shipped_example_loads_against_the_dbc():
    coeffs = load_coefficients(EXAMPLE, db=DB)
    c = coeffs.controller
    assert coeffs.kind == "laguerre_mpc" and isinstance(c, LaguerreMpcController)
    assert c.n_states == 14 and c.n_plant_states == 11 and c.n_eta == 18 and c.N == (6, 6, 6)
    assert not c.Omega.flags.writeable and coeffs.Ts == TS


def test_a_valid_mpc_document_round_trips_through_the_file(tmp_path, document):
    dump_coefficients(document, tmp_path / "m.json")
    coeffs = load_coefficients(tmp_path / "m.json")
    c = coeffs.controller
    assert np.array_equal(c.Omega, np.array(document["controller"]["Omega"]))
    assert c.instants == (0, 1, 2) and c.a == (0.7,) and c.Np == 60


def test_format_1_lti_files_still_load_and_format_2_lti_too():
    shipped = json.loads(open("examples/boiler_pi.json", encoding="utf-8").read())
    assert shipped["format"] == FORMAT_V1
    assert isinstance(parse_coefficients(shipped).controller, LtiController)
    v2 = {**shipped, "format": FORMAT_V2}
    assert isinstance(parse_coefficients(seal(v2)).controller, LtiController)


def test_an_mpc_kind_in_a_format_1_file_is_rejected(document):
    rejected({**document, "format": FORMAT_V1}, "$.kind", "needs format")


# --- the checks the brief names ------------------------------------------------------------


def test_omega_not_positive_definite_is_rejected(document):
    omega = np.array(document["controller"]["Omega"])
    document["controller"]["Omega"] = (omega - 2 * np.max(np.linalg.eigvalsh(omega)) * np.eye(len(omega))).tolist()
    rejected(document, "$.controller.Omega", "not symmetric positive definite")


def test_omega_not_symmetric_is_rejected(document):
    document["controller"]["Omega"][0][1] += 1.0
    rejected(document, "$.controller.Omega", "not symmetric positive definite")


def test_an_ill_conditioned_omega_is_rejected(document):
    omega = np.diag([1.0, 1.0, 1.0, 1e-13])
    document["controller"]["Omega"] = omega.tolist()
    rejected(document, "$.controller.Omega", "ill-conditioned")


@pytest.mark.parametrize("field, change, path", [
    ("Omega", lambda M: [row[:-1] for row in M], "$.controller.Omega[0]"),
    ("Omega", lambda M: M[:-1], "$.controller.Omega"),
    ("Psi", lambda M: M[:-1], "$.controller.Psi"),
    ("Psi", lambda M: [row + [0.0] for row in M], "$.controller.Psi[0]"),
    ("K", lambda M: [row[:-1] for row in M], "$.controller.K[0]"),
    ("Kf", lambda M: M + [M[0]], "$.controller.Kf"),
    ("B", lambda M: M[:-1], "$.controller.B"),
    ("C", lambda M: M + M, "$.controller.C"),
    ("M_du", lambda M: M[:-1], "$.controller.M_du"),
    ("M_u", lambda M: [row + [1.0] for row in M], "$.controller.M_u[0]"),
])
def test_dimensions_that_disagree_are_rejected_naming_the_matrix(document, field, change, path):
    document["controller"][field] = change(document["controller"][field])
    rejected(document, path, "expected")


def test_laguerre_terms_disagreeing_with_omega_are_rejected(document):
    document["controller"]["laguerre"]["N"] = [5]
    rejected(document, "$.controller.Omega", "expected 5 rows")


def test_more_outputs_than_laguerre_networks_is_rejected(document):
    document["controller"]["laguerre"]["a"] = [0.7, 0.7]
    rejected(document, "$.controller.laguerre.a", "expected 1 entries")


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_numbers_are_rejected_naming_the_entry(document, value):
    document["controller"]["Psi"][1][2] = value
    with pytest.raises(CoefficientError) as info:
        parse_coefficients(document)  # the hash cannot even be computed: rejected before it
    assert info.value.path == "$.controller.Psi[1][2]"


def test_an_unstable_estimator_is_rejected(document):
    document["controller"]["Kf"] = np.zeros_like(np.array(document["controller"]["Kf"])).tolist()
    rejected(document, "$.controller.Kf", "estimator unstable")


def test_a_gain_that_disagrees_with_omega_and_psi_is_rejected(document):
    document["controller"]["K"][0][0] *= 1.01
    rejected(document, "$.controller.K", "L0 Omega^-1 Psi")


def test_an_unstable_unconstrained_loop_is_rejected(document):
    c = document["controller"]
    c["Psi"] = np.zeros_like(np.array(c["Psi"])).tolist()
    c["K"] = np.zeros_like(np.array(c["K"])).tolist()  # consistent with Psi = 0, and A has an integrator
    rejected(document, "$.controller.K", "unstable")


@pytest.mark.parametrize("field", ["M_du", "M_u"])
def test_constraint_rows_that_disagree_with_the_networks_are_rejected(document, field):
    document["controller"][field][2][1] += 1e-3
    rejected(document, f"$.controller.{field}[2]", "Laguerre")


def test_the_output_map_must_be_zero_identity(document):
    document["controller"]["C"][0][0] = 1.0
    rejected(document, "$.controller.C", "[0, I]")


def test_the_augmented_state_matrix_must_integrate_the_output(document):
    document["controller"]["A"][-1][-1] = 0.99
    rejected(document, "$.controller.A", "augmented structure")


@pytest.mark.parametrize("a", [-0.1, 1.0])
def test_a_laguerre_pole_outside_0_1_is_rejected(document, a):
    document["controller"]["laguerre"]["a"] = [a]
    rejected(document, "$.controller.laguerre.a[0]", "0 <= a < 1")


@pytest.mark.parametrize("N", [0, 65, 2.5, "4"])
def test_a_bad_number_of_terms_is_rejected(document, N):
    document["controller"]["laguerre"]["N"] = [N]
    rejected(document, "$.controller.laguerre.N[0]")


def test_an_integral_float_counts_as_an_integer(document):
    document["controller"]["laguerre"]["N"] = [4.0]
    document["controller"]["Np"] = 60.0
    assert parse_coefficients(seal(document)).controller.N == (4,)


@pytest.mark.parametrize("instants, path", [
    ([1, 2, 3], "$.controller.instants[0]"), ([0, 2, 1], "$.controller.instants[2]"),
    ([0, 1, 60], "$.controller.instants[2]"), ([], "$.controller.instants"),
])
def test_bad_constraint_instants_are_rejected(document, instants, path):
    document["controller"]["instants"] = instants
    rejected(document, path)


def test_missing_and_unknown_controller_fields_are_rejected(document):
    extra = copy.deepcopy(document)
    extra["controller"]["D"] = [[0.0]]
    rejected(extra, "$.controller.D", "unknown field")
    document["controller"].pop("Kf")
    rejected(document, "$.controller.Kf", "missing field")


def test_a_subset_mpc_bound_to_the_boiler_frame_loads_against_the_dbc(document):
    # The supervisor drives the frame's other commands from their own sources.
    coeffs = parse_coefficients(seal(document), db=DB)
    assert coeffs.kind == "laguerre_mpc" and len(coeffs.outputs) < 3


# --- properties ----------------------------------------------------------------------------


def _small_plant(seed: int):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    A *= 0.8 / np.max(np.abs(np.linalg.eigvals(A)))
    B, C = rng.normal(size=(3, 2)), rng.normal(size=(2, 3))
    names = dict(state_names=["x0", "x1", "x2"], input_names=["u0", "u1"], output_names=["y0", "y1"])
    return select_plant("random", A, B, C, np.zeros((2, 2)), mvs=["u0", "u1"], cvs=["y0", "y1"], Ts=1.0,
                        time="discrete", **names)


def _fields() -> dict:
    return {
        "operating_point": {"u0": [0.0, 0.0], "y0": [0.0, 0.0], "setpoints": [0.0, 0.0]},
        "limits": {"u_min": [-1.0, -1.0], "u_max": [1.0, 1.0], "du_max": [0.1, 0.1]},
        "bindings": {"inputs": [{"name": "y0", "signal": "M.Y0"}, {"name": "y1", "signal": "M.Y1"}],
                     "outputs": [{"name": "u0", "signal": "M.U0"}, {"name": "u1", "signal": "M.U1"}]},
    }


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), a=st.floats(0.0, 0.9), N=st.integers(1, 6), last=st.integers(0, 15))
def test_any_design_round_trips_and_any_corrupted_redundant_entry_is_caught(seed, a, N, last):
    try:
        d = design_laguerre_mpc(_small_plant(seed), MpcTuning(a=(a,), N=(N,), Np=20, R=(0.5,),
                                                             instants=tuple(sorted({0, min(last, 19)}))))
    except MpcCheckError:
        return
    doc = mpc_document(d, 1.0, _fields())
    coeffs = parse_coefficients(seal(doc))
    for name in ("A", "B", "C", "Kf", "Omega", "Psi", "K", "M_du", "M_u"):
        assert np.array_equal(getattr(coeffs.controller, name), np.array(doc["controller"][name], float)), name
    rows = np.array(doc["controller"]["M_u"])
    r, c = np.unravel_index(np.argmax(np.abs(rows)), rows.shape)
    doc["controller"]["M_u"][r][c] *= 1.001
    with pytest.raises(CoefficientError) as info:
        parse_coefficients(seal(doc))
    assert info.value.path == f"$.controller.M_u[{r}]"
