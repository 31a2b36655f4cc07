"""The supervisor without a bus: the mode table, commands, groups, numerical faults."""

import json
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from protocol.codec import MessageCodec
from protocol.coefficients import load_coefficients, parse_coefficients, seal
from runtime.can_io import CanIO
from runtime.commands import (
    Acknowledge, Refusal, Rollback, SelectController, SetManualOutput, SetMode, SetSetpoint, from_json,
    to_can, to_json,
)
from runtime.config import parse_supervisor_config
from runtime.io_map import runtime_io
from runtime.modes import Fault, LoopMode
from runtime.supervisor import Supervisor
from runtime.transitions import TABLE, Request, decide

REPO = Path(__file__).resolve().parents[2]
PI = REPO / "examples" / "boiler_pi.json"
HIGH = REPO / "examples" / "boiler_pi_high_load.json"


@pytest.fixture(scope="module")
def rio(db):
    return runtime_io(db)


def _sup(db, rio, config=None, **controllers):
    controllers = controllers or {"pi": load_coefficients(PI, db=db)}
    return Supervisor(rio, controllers, parse_supervisor_config(config or {}))


def _healthy_inputs(sup):
    y = np.array(sup.setpoints)
    y[np.isnan(y)] = 438.65  # header load, kpph
    p, m = len(y), len(sup.u)
    return y, np.ones(p, bool), np.zeros(p, bool), np.zeros(p, bool), np.array(sup.u), np.ones(m, bool)


def _cycle(sup, k, y=None, valid=None, fb=None):
    y0, ok, no, no2, _, fbok = _healthy_inputs(sup)
    y = y0 if y is None else y
    valid = ok if valid is None else valid
    return sup.update(k, y, valid, no, no2, np.array(sup.u) if fb is None else fb, fbok).copy()


# --- the table ---------------------------------------------------------------------------

def test_the_transition_table_has_a_row_for_every_mode_and_request():
    assert set(TABLE) == {(m, r) for m in LoopMode for r in Request}


def test_auto_needs_a_healthy_loop():
    assert not decide(LoopMode.MANUAL, Request.AUTO, healthy=False, why_unhealthy="x").accepted
    assert decide(LoopMode.MANUAL, Request.AUTO, healthy=True).next_mode is LoopMode.AUTO


def test_a_fault_moves_auto_to_fallback_but_leaves_manual_alone():
    assert decide(LoopMode.AUTO, Request.FAULT, True).next_mode is LoopMode.FALLBACK
    assert decide(LoopMode.MANUAL, Request.FAULT, True).next_mode is LoopMode.MANUAL


def test_off_cannot_be_acknowledged():
    d = decide(LoopMode.OFF, Request.ACKNOWLEDGE, True)
    assert not d.accepted and "OFF" in d.reason


# --- commands ----------------------------------------------------------------------------

def test_a_manual_output_is_refused_unless_the_loop_is_in_manual(db, rio):
    sup = _sup(db, rio)
    r = sup.handle(SetManualOutput("FiringRate", 0.5), 0)
    assert not r.accepted and r.refusal is Refusal.NOT_ALLOWED and "not in MANUAL" in r.reason


def test_manual_output_outside_the_limits_is_refused_with_the_limits(db, rio):
    sup = _sup(db, rio)
    sup.handle(SetMode("FiringRate", LoopMode.MANUAL), 0)
    r = sup.handle(SetManualOutput("FiringRate", 3.0), 0)
    assert not r.accepted and r.refusal is Refusal.OUT_OF_RANGE and "[0.05, 1.0]" in r.reason


def test_an_operator_manual_output_is_applied_at_the_rate_limit(db, rio):
    sup = _sup(db, rio)
    sup.handle(SetMode(2, LoopMode.MANUAL), 0)
    assert sup.handle(SetManualOutput(2, 0.5), 0).accepted
    u = [_cycle(sup, k)[1] for k in range(1, 8)]
    steps = np.diff([0.4] + u)
    assert np.all(steps <= 0.02 + 1e-12) and u[-1] == pytest.approx(0.5)


def test_fallback_cannot_be_requested(db, rio):
    r = _sup(db, rio).handle(SetMode("FiringRate", LoopMode.FALLBACK), 0)
    assert not r.accepted and "detection" in r.reason


def test_unknown_loops_and_controllers_are_refused_by_name(db, rio):
    sup = _sup(db, rio)
    r = sup.handle(SetMode("Nope", LoopMode.MANUAL), 0)
    assert not r.accepted and r.refusal is Refusal.UNKNOWN_TARGET and "Nope" in r.reason
    r = sup.handle(SelectController("ghost"), 0)
    assert not r.accepted and "ghost" in r.reason


def test_a_setpoint_outside_the_signal_range_is_refused(db, rio):
    sup = _sup(db, rio)
    assert not sup.handle(SetSetpoint("HeaderPressure", 12.0), 0).accepted
    assert sup.handle(SetSetpoint("HeaderPressure", 6.4), 0).accepted
    assert sup.setpoints[rio.input_index("HeaderPressure")] == 6.4


def test_rollback_without_a_deployment_is_refused(db, rio):
    r = _sup(db, rio).handle(Rollback(), 0)
    assert not r.accepted and r.refusal is Refusal.NOTHING_TO_ROLL_BACK


def test_auto_is_refused_with_the_fault_named_while_the_input_is_bad(db, rio):
    sup = _sup(db, rio)
    y, *_ = _healthy_inputs(sup)
    y[rio.input_index("SteamTemp")] = 0.0  # failed transmitter
    _cycle(sup, 0, y=y)
    assert sup.modes[2] == LoopMode.FALLBACK
    sup.handle(SetMode("SprayFlow", LoopMode.MANUAL), 1)
    r = sup.handle(SetMode("SprayFlow", LoopMode.AUTO), 1)
    assert not r.accepted and r.refusal is Refusal.GUARD and "OUT_OF_RANGE" in r.reason


def test_operator_recovery_waits_for_an_acknowledge(db, rio):
    config = {"loops": {"BoilerActuators.SprayFlow": {"recovery": "operator", "clean_cycles": 2}}}
    sup = _sup(db, rio, config)
    y, *_ = _healthy_inputs(sup)
    bad = y.copy()
    bad[rio.input_index("SteamTemp")] = 0.0
    _cycle(sup, 0, y=bad)
    for k in range(1, 6):
        _cycle(sup, k)
    assert sup.modes[2] == LoopMode.FALLBACK
    assert sup.handle(Acknowledge("SprayFlow"), 6).accepted
    assert sup.modes[2] == LoopMode.AUTO


def test_safe_value_substitute_and_off_output(db, rio):
    config = {"loops": {"BoilerActuators.FiringRate": {"substitute": "safe", "safe_value": 0.3}}}
    sup = _sup(db, rio, config)
    y, *_ = _healthy_inputs(sup)
    y[rio.input_index("HeaderPressure")] = np.nan
    assert _cycle(sup, 0, y=y)[1] == pytest.approx(0.3)  # at once, not at the rate limit
    assert sup.faults[1] & Fault.OUT_OF_RANGE


def _one_loop(j):
    """Loop ``j`` of the PI file alone (parsed without the DBC: the loader's rule that a
    controller binds every signal of its actuator frame is checked elsewhere)."""
    doc = json.loads(PI.read_text())
    for unsealed in ("sha256", "design_plant"):  # one loop alone is not the designed 3-loop controller
        doc.pop(unsealed)
    c = doc["controller"]
    doc["controller"] = {"A": [[c["A"][j][j]]], "B": [[c["B"][j][j]]], "C": [[c["C"][j][j]]],
                         "D": [[c["D"][j][j]]], "Kaw": [[c["Kaw"][j][j]]], "declared_stable": False}
    for part in ("operating_point", "limits"):
        doc[part] = {k: [v[j]] for k, v in doc[part].items()}
    doc["bindings"] = {k: [v[j]] for k, v in doc["bindings"].items()}
    return parse_coefficients(seal(doc))


def _mimo(db):
    doc = json.loads(HIGH.read_text())
    doc.pop("sha256")
    doc["controller"]["D"][1][2] = -2e-4  # firing rate also sees steam temperature
    return parse_coefficients(seal(doc), db=db)


def test_a_mimo_controller_groups_the_loops_that_share_an_input(db, rio):
    sup = Supervisor(rio, {"mimo": _mimo(db)})
    assert sup._slots[0].groups == [[0], [1, 2]]


def test_a_selection_that_would_split_a_mimo_group_is_refused(db, rio):
    sup = Supervisor(rio, {"mimo": _mimo(db), "spray": _one_loop(2), "level": _one_loop(0)})
    r = sup.handle(SelectController("spray"), 0)
    assert not r.accepted and r.refusal is Refusal.SPLITS_GROUP and "FiringRate, SprayFlow" in r.reason
    assert sup.handle(SelectController("level"), 0).accepted  # the level loop is a group of its own
    assert [sup.controller_names[s] for s in sup.active] == ["level", "mimo", "mimo"]


def test_a_controller_numerical_fault_falls_back_in_the_same_cycle_and_spares_the_others(db, rio):
    doc = json.loads(PI.read_text())
    doc.pop("sha256")
    doc.pop("design_plant")  # with it the loader refuses this controller; the runtime's own guard is under test
    doc["controller"]["B"][0][0] = 1e308  # the level integrator overflows within a few cycles
    sup = Supervisor(rio, {"huge": parse_coefficients(seal(doc), db=db)})
    y, *_ = _healthy_inputs(sup)
    y[rio.input_index("DrumLevel")] = 0.05
    for k in range(60):
        u_before = sup.u.copy()
        u = _cycle(sup, k, y=y)
        if sup.faults[0] & Fault.NUMERICAL:
            break
    assert sup.faults[0] & Fault.NUMERICAL and sup.modes[0] == LoopMode.FALLBACK
    assert u[0] == u_before[0]  # held in the very cycle the output went non-finite
    assert list(sup.modes[1:]) == [LoopMode.AUTO, LoopMode.AUTO]
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(sup._slots[0].kernel.state))


# --- property: any command sequence keeps the machine defined and the loop alive ------------

_LOOPS = st.sampled_from(["FeedwaterFlow", "FiringRate", "SprayFlow", 1, 2, 3, 7, "Nope"])
_COMMANDS = st.one_of(
    st.builds(SetMode, _LOOPS, st.sampled_from(list(LoopMode))),
    st.builds(SetManualOutput, _LOOPS, st.floats(allow_nan=True, allow_infinity=True)),
    st.builds(SetSetpoint, st.sampled_from(["DrumLevel", "HeaderPressure", "SteamTemp", "HeaderLoad", 9]),
              st.floats(allow_nan=True, allow_infinity=True)),
    st.builds(SelectController, st.sampled_from(["pi", "high", "ghost", 1, 2, 5])),
    st.builds(Rollback),
    st.builds(Acknowledge, _LOOPS),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_COMMANDS, st.booleans()), max_size=25))
def test_no_command_sequence_crashes_the_loop_or_leaves_an_undefined_mode(db, rio, script):
    sup = Supervisor(rio, {"pi": load_coefficients(PI, db=db), "high": load_coefficients(HIGH, db=db)})
    y, ok, no, no2, _, fbok = _healthy_inputs(sup)
    for k, (command, sensor_ok) in enumerate(script):
        result = sup.handle(command, k)
        assert result.accepted or result.reason
        yk = y.copy()
        if not sensor_ok:
            yk[rio.input_index("HeaderPressure")] = np.nan
        u = sup.update(k, yk, ok, no, no2, np.array(sup.u), fbok)
        assert np.all(np.isfinite(u))
        assert set(int(m) for m in sup.modes) <= {int(m) for m in LoopMode}
        for j, m in enumerate(sup.modes):
            if m == LoopMode.AUTO:
                advisory = int(Fault.SAFE_MOVE) | int(Fault.STALE)  # alarms, never a fallback
                assert sup.active[j] >= 0 and not sup.faults[j] & ~advisory
        lo, hi = sup._u_min, sup._u_max
        assert np.all((u >= lo - 1e-9) & (u <= hi + 1e-9))


# --- codecs for commands --------------------------------------------------------------------

@given(_COMMANDS)
def test_json_commands_round_trip(command):
    if isinstance(command, (SetManualOutput, SetSetpoint)) and not np.isfinite(command.value):
        return  # JSON has no NaN/inf: such a value cannot be sent
    assert from_json(to_json(command)) == command


def test_a_malformed_json_command_names_the_field():
    with pytest.raises(ValueError, match=r"\$\.mode"):
        from_json(b'{"op": "set_mode", "loop": 1, "mode": "TURBO"}')
    with pytest.raises(ValueError, match=r"\$\.op"):
        from_json(b'{"op": "launch"}')


def test_a_can_command_frame_is_applied_and_acknowledged(db, rio):
    cmd_codec = MessageCodec(db, "RuntimeCommand")
    ack_codec = MessageCodec(db, "CommandAck")
    op_bus = can.Bus(interface="virtual", channel="cmd-test")
    rt_bus = can.Bus(interface="virtual", channel="cmd-test")
    try:
        io = CanIO(rt_bus, db, rio)
        sup = _sup(db, rio)
        values = dict(to_can(SetMode(2, LoopMode.MANUAL)), CommandSeq=42)
        op_bus.send(can.Message(arbitration_id=cmd_codec.frame_id, data=cmd_codec.encode(values, 0), is_extended_id=False))
        y, fb = np.zeros(4), np.zeros(3)
        io.read(y, fb)
        ((seq, command),) = io.commands
        io.acknowledge(seq, sup.handle(command, 7))
        assert sup.modes[1] == LoopMode.MANUAL
        msg = op_bus.recv(timeout=1.0)
        ack = ack_codec.decode(bytes(msg.data))
        assert (ack["CommandSeq"], ack["Result"], ack["Reason"], ack["Cycle"]) == (42, 1, 0, 7)
    finally:
        op_bus.shutdown()
        rt_bus.shutdown()


def test_a_loop_without_controller_feedback_or_safe_value_is_refused(db):
    import dataclasses

    rio = runtime_io(db)
    blind = dataclasses.replace(rio, feedback=(rio.feedback[0], rio.feedback[1], None))
    with pytest.raises(ValueError, match="SprayFlow.*blindly"):
        Supervisor(blind, {"level": _one_loop(0)})
    sup = Supervisor(blind, {"level": _one_loop(0)}, parse_supervisor_config(
        {"loops": {"BoilerActuators.SprayFlow": {"safe_value": 2.0}}}))
    assert sup.modes[2] == LoopMode.OFF


# --- the start: taking over from the actuators ------------------------------------------------

def _feedback_cycle(sup, k, fb, fb_valid):
    y, ok, no, no2, _, _ = _healthy_inputs(sup)
    return sup.update(k, y, ok, no, no2, fb, fb_valid).copy()


def _starts(sup):
    return [e for e in sup.events if e.kind == "start"]


def test_a_runtime_starts_from_the_actuators_positions(db, rio):
    sup = _sup(db, rio)
    positions = np.array(sup.u) + np.array([2.0, 0.02, 0.1])  # somewhere other than the file's u0
    u = _feedback_cycle(sup, 0, positions, np.ones(3, bool))
    assert np.allclose(u, positions, atol=1e-3)  # on the actuator grid, no bump
    assert len(_starts(sup)) == 1 and _starts(sup)[0].cycle == 0


def test_feedback_that_arrives_a_cycle_late_is_still_taken_over(db, rio):
    sup = _sup(db, rio)
    positions = np.array(sup.u) + np.array([2.0, 0.02, 0.1])
    _feedback_cycle(sup, 0, np.zeros(3), np.zeros(3, bool))  # no feedback yet
    u = _feedback_cycle(sup, 1, positions, np.ones(3, bool))
    assert np.allclose(u, positions, atol=1e-3)
    assert [e.cycle for e in _starts(sup)] == [1]


def test_without_feedback_for_the_detection_timeout_the_runtime_runs_from_its_own_outputs(db, rio):
    sup = _sup(db, rio)
    timeout = sup.config.detection.timeout_cycles
    for k in range(timeout):
        _feedback_cycle(sup, k, np.zeros(3), np.zeros(3, bool))
    before = np.array(sup.u)
    u = _feedback_cycle(sup, timeout, before + np.array([2.0, 0.02, 0.1]), np.ones(3, bool))
    assert not _starts(sup)  # feedback after the start is checked for mismatch, never taken over
    assert np.allclose(u, before, atol=0.05)
