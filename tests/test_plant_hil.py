"""The main job's scenario for any plant (fieldloop/plant_hil.py): default steps, run length,
and the per-step figures."""

import numpy as np

from design.plant_model import plant_from_description
from fieldloop.plant import Plant
from fieldloop.plant_hil import DEFAULT_STEP_FRACTION, default_steps, window_minutes
from protocol.plant_dbc import plant_database
from protocol.plant_file import LinearDynamics, PlantDescription, PlantSignal


class _Coeffs:
    def __init__(self, names):
        self.inputs = [type("B", (), {"name": n})() for n in names]


def plant(A, time="continuous", Ts=1.0, y0=(20.0, 80.0), delays=(0, 0)) -> Plant:
    desc = PlantDescription(
        name="p", Ts=Ts,
        inputs=(PlantSignal("U1", "1", 0.0, 1.0, 0.5, delay=delays[0]), PlantSignal("U2", "1", 0.0, 1.0, 0.5)),
        outputs=(PlantSignal("Y1", "m", 0.0, 100.0, y0[0]), PlantSignal("Y2", "m", 0.0, 100.0, y0[1])),
        x0=np.zeros(2), state_names=("x1", "x2"),
        dynamics=LinearDynamics(np.array(A), np.eye(2), np.eye(2), np.zeros((2, 2)), time),
    )
    return Plant(desc, plant_from_description(desc), *plant_database(desc))


def window(p: Plant) -> float:
    return window_minutes(p.model, p.desc.Ts)


def test_each_controlled_output_steps_in_turn_towards_the_side_with_more_room():
    steps = default_steps(plant([[-0.1, 0], [0, -0.1]]), _Coeffs(["Y1", "Y2"]))
    assert [(s.output, s.delta) for s in steps] == [("Y1", DEFAULT_STEP_FRACTION * 100.0),
                                                      ("Y2", -DEFAULT_STEP_FRACTION * 100.0)]
    assert steps[1].minute == 2 * steps[0].minute


def test_an_output_no_loop_controls_gets_no_step():
    assert [s.output for s in default_steps(plant([[-0.1, 0], [0, -0.1]]), _Coeffs(["Y2"]))] == ["Y2"]


def test_the_window_is_eight_slowest_time_constants_in_whole_periods():
    assert window(plant([[-0.01, 0], [0, -1.0]])) == 800.0 / 60.0  # 8 x 100 s
    assert window(plant([[-10.0, 0], [0, -10.0]])) == 50.0 / 60.0  # at least 50 periods


def test_a_discrete_plants_window_counts_its_poles_and_delays():
    Ts = 60.0
    tau = -Ts / np.log(0.9)  # 569.5 s: the slowest pole's time constant, far from a whole period
    minutes = window(plant([[0.9, 0], [0, 0.5]], time="discrete", Ts=Ts, delays=(3, 0)))
    assert minutes == np.ceil(8 * (tau + 3 * Ts) / Ts) * Ts / 60.0
