"""A discrete linear described plant steps at the multiples of Ts, each delay exactly so long.

The plant of :func:`delayed_discrete`: x1(k+1) = 0.5 x1(k) + du1(k - 2), x2(k+1) = 0.8 x2(k)
+ du2(k), y1 = x1, y2 = x2 reported 3 samples late. A command sent at the exchange at sample 0
acts from sample 0 on (as in the runtime's virtual time), so without delays an output would
first move at sample 1.
"""

import numpy as np
import pytest

from protocol.plant_dbc import plant_database
from simplant.described import described_node
from simplant.linear_plant import LinearDiscreteNode
from simplant.plant_scenario import InputStep, PlantScenario
from tests.simplant.described_plants import Controller, delayed_discrete


def undelayed(k: np.ndarray, a: float, du: float) -> np.ndarray:
    """x(k) of x(k+1) = a x(k) + du from x(0) = 0: du (1 - a^k) / (1 - a); 0 for k <= 0."""
    k = np.maximum(k, 0)
    return du * (1 - a ** k) / (1 - a)


@pytest.fixture
def plant():
    desc = delayed_discrete(input_delay=2, output_delay=3)
    db, contract = plant_database(desc)
    return desc, db, contract


def _step_run(plant, bus_pair, times):
    """Command a unit step on both inputs after the first exchange; the node, the inputs as
    applied, and what the runtime read at each exchange."""
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract)
    runtime = Controller(bus_pair[1], db, desc, contract)
    node.advance_to(times[0])
    read = [runtime.readings(runtime.receive())]
    applied = runtime.command({"u1": 1.0, "u2": 1.0})
    for t in times[1:]:
        node.advance_to(t)
        read.append(runtime.readings(runtime.receive()))
    return node, applied, read


def test_each_delay_shows_exactly_in_samples(plant, bus_pair):
    desc = plant[0]
    k = np.arange(13)
    node, applied, read = _step_run(plant, bus_pair, k * desc.Ts)
    assert isinstance(node, LinearDiscreteNode)
    y = np.array(node.history_y)
    first = [int(np.flatnonzero(np.abs(y[:, i]) > 1e-12)[0]) for i in range(2)]
    assert first == [1 + 2, 1 + 3]  # one sample of the plant itself, then the delay
    assert y[:, 0] == pytest.approx(undelayed(k - 2, 0.5, applied[0]), abs=1e-12)  # input 2 samples late
    assert y[:, 1] == pytest.approx(undelayed(k - 3, 0.8, applied[1]), abs=1e-12)  # output 3 samples late
    resolution = plant[1].get_message_by_name("PlantSensors1").get_signal_by_name("y1").scale
    assert [(r["y1"], r["y2"]) for r in read] == pytest.approx(y, abs=0.5 * resolution + 1e-12)  # what the runtime read


def test_the_state_changes_only_at_multiples_of_Ts(plant, bus_pair):
    desc = plant[0]
    times = np.arange(0, 18) * 0.7  # exchanges off the sample grid
    node, applied, _ = _step_run(plant, bus_pair, times)
    samples = np.floor(times / desc.Ts + 1e-9)
    expected = np.column_stack((undelayed(samples - 2, 0.5, applied[0]), undelayed(samples - 3, 0.8, applied[1])))
    assert np.array(node.history_y) == pytest.approx(expected, abs=1e-12)


def test_without_delays_a_step_shows_at_the_next_sample(bus_pair):
    desc = delayed_discrete(input_delay=0, output_delay=0)
    db, contract = plant_database(desc)
    k = np.arange(6)
    node, applied, _ = _step_run((desc, db, contract), bus_pair, k * desc.Ts)
    assert np.array(node.history_y)[:, 0] == pytest.approx(undelayed(k, 0.5, applied[0]), abs=1e-12)


def test_a_scripted_input_step_is_sampled_at_the_next_multiple_of_Ts(plant, bus_pair):
    desc, db, contract = plant
    node = described_node(bus_pair[0], db, desc, contract,
                          scenario=PlantScenario(input_steps=(InputStep(3.0, "u2", 0.5),)))
    k = np.arange(10)
    for t in k * desc.Ts:
        node.advance_to(t)
    # Held from 3 s, first sampled at k = 2 (t = 4 s): x2 moves at k = 3, reported 3 late.
    assert np.array(node.history_y)[:, 1] == pytest.approx(undelayed(k - 2 - 3, 0.8, 0.5), abs=1e-12)
