"""A persisted state is checked as the commands it stands for would be: a restart refuses a
manual value or setpoint outside its signal's range, and AUTO on a loop no controller drives."""

import dataclasses

import pytest

from protocol.coefficients import load_coefficients
from runtime.io_map import runtime_io
from runtime.supervisor import Supervisor
from tests.conftest import BASELINE


@pytest.fixture
def state_and_fresh(db):
    """The state of a running supervisor (FiringRate in MANUAL) and a fresh one to restore it in."""
    rio = runtime_io(db)
    make = lambda: Supervisor(rio, {"pi": load_coefficients(BASELINE, db=db)})  # noqa: E731
    return make().state(), make


def _with(state, **fields):
    return dataclasses.replace(state, **fields)


def test_the_unchanged_state_restores(state_and_fresh):
    state, make = state_and_fresh
    make().restore(state, {})


def test_a_manual_value_outside_the_actuator_range_is_refused(state_and_fresh):
    state, make = state_and_fresh
    loop = "BoilerActuators.FiringRate"
    bad = _with(state, modes=tuple((l, "MANUAL" if l == loop else m) for l, m in state.modes),
                manual=((loop, 7.0),))
    with pytest.raises(ValueError, match="FiringRate: manual value 7.0 outside its range"):
        make().restore(bad, {})


def test_a_setpoint_outside_the_sensor_range_is_refused(state_and_fresh):
    state, make = state_and_fresh
    bad = _with(state, setpoints=(("BoilerSensors.DrumLevel", float("nan")),))
    with pytest.raises(ValueError, match="DrumLevel: setpoint nan outside its range"):
        make().restore(bad, {})


def test_auto_on_a_loop_no_controller_drives_is_refused(state_and_fresh):
    state, make = state_and_fresh
    staged = tuple(dataclasses.replace(c, drives=tuple(d for d in c.drives if not d.endswith("SprayFlow")))
                   for c in state.controllers)
    with pytest.raises(ValueError, match="SprayFlow: AUTO but no controller drives it"):
        make().restore(_with(state, controllers=staged), {})
