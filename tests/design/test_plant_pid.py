"""PI for any described plant (design/plant_pid.py): the pairing rules, the tunings by name,
and the document bound to the plant's signals."""

import numpy as np
import pytest

from design.plant_pid import named_pairs, rga, rga_pairing, subsystem_pairs
from design.pid import PidTuning
from design.plant_model import Subsystem
from design.plant_pid import plant_pid_document
from design.simc import SimcError
from protocol.plant_dbc import plant_contract
from protocol.plant_file import LinearDynamics, PlantDescription, PlantSignal


def two_by_two(A=((-0.1, 0.0), (0.0, -0.2)), B=((1.0, 0.2), (0.1, 1.0))) -> PlantDescription:
    return PlantDescription(
        name="p", Ts=1.0,
        inputs=(PlantSignal("U1", "1", 0.0, 10.0, 5.0), PlantSignal("U2", "1", 0.0, 10.0, 5.0)),
        outputs=(PlantSignal("Y1", "m", 0.0, 100.0, 50.0), PlantSignal("Y2", "m", 0.0, 100.0, 50.0)),
        x0=np.zeros(2), state_names=("x1", "x2"),
        dynamics=LinearDynamics(np.array(A), np.array(B), np.eye(2), np.zeros((2, 2)), "continuous"),
    )


def test_the_rga_of_a_diagonal_plant_is_the_identity():
    assert np.allclose(rga(np.diag([2.0, -3.0])), np.eye(2))


def test_rows_of_the_rga_sum_to_one():
    G = np.array([[12.8, -18.9], [6.6, -19.4]])
    lam = rga(G)
    assert np.allclose(lam.sum(axis=0), 1.0) and np.allclose(lam.sum(axis=1), 1.0)
    assert lam[0, 0] == pytest.approx(2.01, abs=0.005)  # Wood-Berry's lambda_11


def test_the_rga_pairs_each_output_with_the_input_whose_relative_gain_is_nearest_one():
    assert rga_pairing(np.array([[12.8, -18.9], [6.6, -19.4]])) == ((0, 0), (1, 1))
    assert rga_pairing(np.array([[0.2, 1.0], [1.0, 0.3]])) == ((0, 1), (1, 0))


def test_a_non_square_plant_asks_for_the_pairs():
    with pytest.raises(SimcError, match="--pair"):
        rga_pairing(np.ones((2, 3)))


def test_a_singular_gain_matrix_has_no_pairing():
    with pytest.raises(SimcError, match="singular"):
        rga_pairing(np.array([[1.0, 2.0], [2.0, 4.0]]))


def test_named_pairs_resolve_and_unknown_names_are_refused_with_the_known_ones():
    desc = two_by_two()
    assert named_pairs(desc, {"Y1": "U2", "Y2": "U1"}) == ((0, 1), (1, 0))
    with pytest.raises(SimcError, match="Y9.*Y1, Y2"):
        named_pairs(desc, {"Y9": "U1"})
    with pytest.raises(SimcError, match="two outputs"):
        named_pairs(desc, {"Y1": "U1", "Y2": "U1"})


def test_subsystems_of_one_output_and_one_input_are_the_pairing():
    subsystems = (Subsystem((0,), (1,), (0,)), Subsystem((1,), (0,), (1,)))
    assert subsystem_pairs(subsystems) == ((0, 1), (1, 0))
    assert subsystem_pairs((Subsystem((0, 1), (0, 1), (0, 1)),)) is None


def test_the_document_binds_each_loop_to_its_pair_and_keeps_the_given_tuning():
    desc = two_by_two(B=((0.2, 1.0), (1.0, 0.3)))  # each output mostly moved by the other input
    contract = plant_contract(desc)
    dyn = desc.dynamics
    doc = plant_pid_document(desc, contract, dyn.A, dyn.B, dyn.C, dyn.D, "continuous", ((0, 1), (1, 0)),
                             {"Y2": PidTuning(Kp=0.5, Ti=20.0)})
    assert [b["name"] for b in doc["bindings"]["inputs"]] == ["Y1", "Y2"]
    assert [b["name"] for b in doc["bindings"]["outputs"]] == ["U2", "U1"]
    assert doc["bindings"]["outputs"][0]["signal"] == contract.actuators[1]
    loops = doc["metadata"]["design"]["loops"]
    assert loops["Y2"]["tuned_by"] == "user" and loops["Y2"]["Kp"] == 0.5 and loops["Y1"]["tuned_by"] == "SIMC"
    assert doc["operating_point"]["u0"] == [5.0, 5.0] and doc["limits"]["u_max"] == [10.0, 10.0]


def test_a_user_tuning_that_destabilizes_the_whole_loop_is_refused():
    desc = two_by_two()
    dyn = desc.dynamics
    with pytest.raises(SimcError, match="given tunings"):
        plant_pid_document(desc, plant_contract(desc), dyn.A, dyn.B, dyn.C, dyn.D, "continuous", ((0, 0), (1, 1)),
                           {"Y1": PidTuning(Kp=-5.0, Ti=5.0)})
