"""A continuous linear described plant on a real bus answers like its closed-form solution.

The node integrates exactly (zero-order hold through a matrix exponential), so its true
outputs may differ from the closed form only by round-off: normwise, 1e-10 of the response.
What the runtime reads differs by the sensor's quantization as well: half a step of the
16-bit signal, plus that round-off.
"""

import numpy as np
import pytest

from protocol.plant_dbc import plant_database
from simplant.described import described_node
from simplant.linear_plant import LinearContinuousNode
from simplant.plant_scenario import InputStep, OutputStep, PlantScenario
from tests.simplant.described_plants import Controller, linear_2x2

ROUND_OFF = 1e-10  # normwise, relative to the response


def closed_form(t: np.ndarray, du: np.ndarray) -> np.ndarray:
    """Outputs of :func:`linear_2x2` for a step ``du`` at t = 0, from the plant's equations:
    x1 = (du1 / a)(1 - e^-at); x2 = (0.5 du2 / c)(1 - e^-ct) + K((1 - e^-ct)/c + (e^-at - e^-ct)/(a - c))
    with a = 0.5, c = 0.25, K = 0.2 du1 / a."""
    a, c = 0.5, 0.25
    t = np.maximum(t, 0.0)
    ea, ec = np.exp(-a * t), np.exp(-c * t)
    x1 = du[0] / a * (1 - ea)
    K = 0.2 * du[0] / a
    x2 = 0.5 * du[1] / c * (1 - ec) + K * ((1 - ec) / c + (ea - ec) / (a - c))
    return np.column_stack((3.0 + x1, 4.0 + x2 + 0.1 * du[1]))


@pytest.fixture
def plant(bus_pair):
    desc = linear_2x2()
    db, contract = plant_database(desc)
    return desc, db, contract


def test_a_commanded_step_read_over_the_bus_matches_the_closed_form(plant, bus_pair):
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract)
    runtime = Controller(bus_pair[1], db, desc, contract)
    assert isinstance(node, LinearContinuousNode)
    node.advance_to(0.0)
    applied = runtime.command({"u1": 2.0, "u2": 2.8})  # acts from t = 0 on, as the runtime's does
    times = np.arange(1, 41) * desc.Ts
    read = []
    for t in times:
        node.advance_to(t)
        values = runtime.readings(runtime.receive())
        read.append((values["y1"], values["y2"]))
    expected = closed_form(times, applied - desc.u0)
    truth = np.array(node.history_y[1:])
    assert np.linalg.norm(truth - expected) <= ROUND_OFF * np.linalg.norm(expected - desc.y0)
    step = [db.get_message_by_name("PlantSensors1").get_signal_by_name(n).scale for n in ("y1", "y2")]
    assert np.all(np.abs(np.array(read) - expected) <= 0.5 * np.array(step) + 1e-9)
    assert expected[-1] == pytest.approx((5.0, 4.0 + 3.2 + 0.08), abs=1e-3)  # near its final value


def test_an_input_step_between_exchanges_acts_from_its_own_time(plant, bus_pair):
    desc, db, contract = plant
    scenario = PlantScenario(input_steps=(InputStep(2.5, "u1", 0.5),))
    node = described_node(bus_pair[0], db, desc, contract, scenario=scenario)
    times = np.arange(0, 21) * desc.Ts
    for t in times:
        node.advance_to(t)
    expected = closed_form(times - 2.5, np.array((0.5, 0.0)))
    expected[times < 2.5] = desc.y0
    assert np.linalg.norm(np.array(node.history_y) - expected) <= ROUND_OFF * np.linalg.norm(expected - desc.y0)
    assert np.array(node.history_u) == pytest.approx(np.tile(desc.u0, (len(times), 1)))  # the actuators did not move


def test_an_output_step_adds_to_that_output_from_its_time_on(plant, bus_pair):
    desc, db, contract = plant
    scenario = PlantScenario(output_steps=(OutputStep(3.0, "y2", 0.25),))
    node = described_node(bus_pair[0], db, desc, contract, scenario=scenario)
    for t in range(6):
        node.advance_to(float(t))
    y = np.array(node.history_y)
    assert y[:3] == pytest.approx(np.tile(desc.y0, (3, 1)), abs=1e-12)
    assert y[3:] == pytest.approx(np.tile(desc.y0 + (0.0, 0.25), (3, 1)), abs=1e-12)


def test_exchanges_of_uneven_length_integrate_the_same_trajectory(plant, bus_pair):
    desc, db, contract = plant
    scenario = PlantScenario(input_steps=(InputStep(0.0, "u2", -0.4),))
    even = described_node(bus_pair[0], db, desc, contract, scenario=scenario)
    uneven = described_node(bus_pair[0], db, desc, contract, scenario=scenario)
    for t in (0.3, 1.0, 1.1, 2.9, 3.0, 7.25, 8.0):
        uneven.advance_to(t, send=False)
    for t in range(9):
        even.advance_to(float(t), send=False)
    assert uneven.x == pytest.approx(even.x, rel=1e-12, abs=1e-12)


def test_a_scripted_step_on_an_unknown_signal_is_refused(plant, bus_pair):
    desc, db, contract = plant
    with pytest.raises(ValueError, match="no input 'u3'"):
        described_node(bus_pair[0], db, desc, contract, scenario=PlantScenario((InputStep(1.0, "u3", 1.0),)))


def test_a_linear_plant_takes_no_integration_step(plant, bus_pair):
    desc, db, contract = plant
    with pytest.raises(ValueError, match="integrated exactly"):
        described_node(bus_pair[0], db, desc, contract, step_s=0.1)
