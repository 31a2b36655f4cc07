"""A callable (nonlinear) described plant: two tanks in cascade (tests/simplant/two_tanks.py).

The node integrates with RK4 at Ts/20 = 0.1 s; against scipy's solve_ivp at rtol 1e-10 the
levels agree within 1e-8 m (RK4's global error at h |lambda| <= 0.01 is far below that).
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from protocol.plant_dbc import plant_database
from simplant.callable_plant import CallableNode, PlantCallableError, PlantDynamicsError
from simplant.described import described_node
from simplant.plant_scenario import InputStep, PlantScenario
from tests.simplant import two_tanks
from tests.simplant.described_plants import Controller, two_tanks as two_tanks_plant

LEVEL_TOLERANCE = 1e-8  # m, RK4 at 0.1 s against solve_ivp at rtol 1e-10


def reference(times: np.ndarray, u_of_t) -> np.ndarray:
    """Levels at ``times`` from the operating point, by solve_ivp with ``u_of_t(t)``."""
    sol = solve_ivp(lambda t, x: two_tanks.dynamics(t, x, u_of_t(t)), (0.0, times[-1]), two_tanks.X0,
                    t_eval=times, rtol=1e-10, atol=1e-12, max_step=0.5)
    return sol.y.T


@pytest.fixture
def plant():
    desc = two_tanks_plant()
    db, contract = plant_database(desc)
    return desc, db, contract


def test_the_plant_holds_its_operating_point(plant, bus_pair):
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract)
    runtime = Controller(bus_pair[1], db, desc, contract)
    assert isinstance(node, CallableNode) and node.step_s == pytest.approx(0.1)
    for k in range(151):
        node.advance_to(k * desc.Ts)
    assert node.outputs() == pytest.approx(desc.y0, abs=1e-12)
    read = runtime.readings(runtime.receive())
    scale = db.get_message_by_name("PlantSensors1").get_signal_by_name("Level2").scale
    assert (read["Level1"], read["Level2"]) == pytest.approx(desc.y0, abs=scale)


def test_the_plant_answers_a_commanded_inflow_step(plant, bus_pair):
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract)
    runtime = Controller(bus_pair[1], db, desc, contract)
    node.advance_to(0.0)
    applied = runtime.command({"Inflow": 0.06})
    times = np.arange(1, 301) * desc.Ts
    for t in times:
        node.advance_to(t)
    truth = np.array(node.history_y[1:])
    assert truth == pytest.approx(reference(times, lambda t: applied), abs=LEVEL_TOLERANCE)
    assert truth[-1] == pytest.approx(two_tanks.levels_at_rest(applied[0], applied[1]), abs=1e-4)  # settled
    assert runtime.feedback(runtime.receive())["Inflow"] == pytest.approx(applied[0])  # the position taken


def test_a_scripted_valve_step_between_exchanges_acts_from_its_time(plant, bus_pair):
    desc, db, contract = plant
    scenario = PlantScenario(input_steps=(InputStep(5.3, "Valve", 0.1),))
    node = described_node(bus_pair[0], db, desc, contract, scenario=scenario)
    times = np.arange(0, 61) * desc.Ts
    for t in times:
        node.advance_to(t)
    u0 = desc.u0

    def u_of_t(t):
        return u0 + (0.0, 0.1 if t >= 5.3 else 0.0)

    assert np.array(node.history_y) == pytest.approx(reference(times, u_of_t), abs=LEVEL_TOLERANCE)
    assert node.history_y[-1][1] < 1.0 - 0.1  # a wider outlet: tank 2 drained well below 1 m


@pytest.mark.parametrize("dynamics, output, field, what", [
    ("tests.simplant.no_such_module:dynamics", "tests.simplant.two_tanks:output", "$.dynamics", "no module"),
    ("tests.simplant.two_tanks:no_such_function", "tests.simplant.two_tanks:output", "$.dynamics", "has no"),
    ("tests.simplant.two_tanks:dynamics", "tests.simplant.two_tanks:NOT_A_FUNCTION", "$.output", "not callable"),
])
def test_a_callable_that_cannot_be_resolved_is_refused_naming_its_field(bus_pair, dynamics, output, field, what):
    desc = two_tanks_plant(dynamics, output)
    db, contract = plant_database(desc)
    with pytest.raises(PlantCallableError, match=what) as caught:
        described_node(bus_pair[0], db, desc, contract)
    assert caught.value.field == field


def test_a_non_finite_derivative_stops_the_run(bus_pair):
    desc = two_tanks_plant(dynamics="tests.simplant.two_tanks:broken_after_5_s")
    db, contract = plant_database(desc)
    node = described_node(bus_pair[0], db, desc, contract)
    node.advance_to(4.0)
    with pytest.raises(PlantDynamicsError, match=r"two_tanks:broken_after_5_s returned a non-finite derivative"):
        node.advance_to(6.0)
