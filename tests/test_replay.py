"""fieldloop replay: a recorded bus capture re-run offline through the real runtime stack."""

import dataclasses
import json
from pathlib import Path

import can
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from fieldloop_cli.replay import (
    RecordedCycle, ReplayError, read_capture, replay, replay_capture, runtime_frames, split_cycles,
)
from protocol.codec import MessageCodec
from protocol.coefficients import load_coefficients
from runtime.io_map import runtime_io

REPO = Path(__file__).resolve().parents[1]
HIGH = REPO / "examples" / "boiler_pi_high_load.json"
BASELINE = REPO / "examples" / "boiler_pi.json"
MINUTES, STEP_MINUTE = 20.0, 5.0  # a load step inside the run: the loops move
CYCLES = 201
FORMATS = ("asc", "log", "blf")


@pytest.fixture(scope="module")
def recorded(db, baseline_coeffs, tmp_path_factory):
    """One virtual-time hil run writing all three capture formats."""
    out = tmp_path_factory.mktemp("replay")
    paths = {fmt: out / f"bus.{fmt}" for fmt in FORMATS}
    config = HilConfig(minutes=MINUTES, load_step_minute=STEP_MINUTE, capture=tuple(str(p) for p in paths.values()))
    report, log = run_hil(baseline_coeffs, db, BusConfig("virtual", "test-replay"), config)
    return paths, report, log


@pytest.fixture(scope="module")
def io(db):
    return runtime_io(db)


@pytest.mark.parametrize("fmt", FORMATS)
def test_replaying_a_virtual_time_capture_reproduces_every_actuator_frame(recorded, db, io, baseline_coeffs, fmt):
    paths, hil_report, hil_log = recorded
    report, log = replay_capture(read_capture(paths[fmt], db, io), baseline_coeffs, db)
    assert report.cycles == hil_report.cycles == CYCLES
    assert report.identical_cycles == CYCLES
    assert report.status_differences == 0
    assert report.first_difference is None and report.first_status_difference is None
    assert set(report.max_abs_difference.values()) == {0.0}
    assert report.identical
    # The runtime saw the same inputs and applied the same outputs as in the recorded run.
    assert (log.view("u") == hil_log.view("u")).all()
    assert (log.view("y") == hil_log.view("y")).all()


def test_a_capture_holds_every_frame_of_the_run(recorded, db, io):
    paths, hil_report, _ = recorded
    capture = read_capture(paths["asc"], db, io)
    assert capture.frames == hil_report.frames_tx + hil_report.frames_rx
    assert capture.trailing_frames == 0
    assert all(len(c.inputs) == 3 and len(c.outputs) == 3 for c in capture.cycles)


def test_replaying_another_coefficient_file_reports_where_and_how_much_it_differs(recorded, db, io):
    paths, _, hil_log = recorded
    high = load_coefficients(HIGH, db=db)
    report, log = replay_capture(read_capture(paths["asc"], db, io), high, db)
    assert not report.identical
    assert report.identical_cycles < CYCLES
    diff = report.first_difference
    assert diff.signal.startswith("BoilerActuators.") and diff.recorded != diff.replayed
    assert diff.recorded_data != diff.replayed_data
    assert diff.t == diff.cycle * high.Ts
    loop = diff.signal.split(".", 1)[1]
    j = hil_log.output_names.index(loop)
    assert diff.recorded == pytest.approx(hil_log.view("u")[diff.cycle, j])
    assert diff.replayed == pytest.approx(log.view("u")[diff.cycle, j])
    assert max(report.max_abs_difference.values()) > 0.0


def test_a_single_altered_recorded_frame_is_the_only_difference_found(recorded, db, io, baseline_coeffs):
    paths = recorded[0]
    capture = read_capture(paths["log"], db, io)
    k = 100
    codec = MessageCodec(db, "BoilerActuators")
    cycle = capture.cycles[k]
    frame = next(m for m in cycle.outputs if m.arbitration_id == codec.frame_id)
    values = codec.decode(bytes(frame.data))
    values["FiringRate"] += 0.01
    counter = frame.data[1] & 0x0F
    altered = can.Message(arbitration_id=codec.frame_id, data=codec.encode(values, counter), is_extended_id=False)
    outputs = tuple(altered if m is frame else m for m in cycle.outputs)
    cycles = capture.cycles[:k] + (RecordedCycle(cycle.inputs, outputs),) + capture.cycles[k + 1:]
    report, _ = replay_capture(dataclasses.replace(capture, cycles=cycles), baseline_coeffs, db)
    assert report.identical_cycles == CYCLES - 1
    assert report.first_difference.cycle == k
    assert report.first_difference.signal == "BoilerActuators.FiringRate"
    assert report.first_difference.recorded - report.first_difference.replayed == pytest.approx(0.01, abs=1e-6)
    assert report.max_abs_difference["FiringRate"] == pytest.approx(0.01, abs=1e-6)
    assert report.max_abs_difference["FeedwaterFlow"] == 0.0


def test_a_capture_that_starts_after_cycle_zero_is_refused(recorded, db, io, tmp_path):
    lines = recorded[0]["log"].read_text().splitlines(keepends=True)
    late = tmp_path / "late.log"
    late.write_text("".join(lines[12:]))  # two cycles of six frames missing
    with pytest.raises(ReplayError, match="starts at runtime cycle 2, not 0"):
        read_capture(late, db, io)


def test_a_capture_without_runtime_frames_is_refused(db, io, tmp_path):
    path = tmp_path / "plant_only.log"
    path.write_text("(0.000000) fieldloop 100#70803E0A2DC4B96D R\n(0.000000) fieldloop 701#05 R\n")
    with pytest.raises(ReplayError, match="no frame the runtime sends"):
        read_capture(path, db, io)


def test_a_capture_in_an_unknown_format_is_refused(db, io, tmp_path):
    path = tmp_path / "bus.txt"
    path.write_text("hello\n")
    with pytest.raises(ReplayError, match="bus.txt"):
        read_capture(path, db, io)


def _msg(frame_id: int) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=b"\x00", is_extended_id=False)


def test_frames_that_arrive_while_the_runtime_writes_are_read_in_the_next_cycle(db, io):
    frames = runtime_frames(db, io)
    sensor, act, status, beat = 0x100, 0x200, 0x300, 0x702
    order = [_msg(sensor), _msg(act), _msg(0x101), _msg(status), _msg(beat), _msg(sensor), _msg(act)]
    cycles, trailing = split_cycles(order, frames, db)
    assert [[m.arbitration_id for m in c.inputs] for c in cycles] == [[sensor], [0x101, sensor]]
    assert [[m.arbitration_id for m in c.outputs] for c in cycles] == [[act, status, beat], [act]]
    assert trailing == 0


def test_input_frames_after_the_last_runtime_cycle_are_counted_not_replayed(db, io):
    order = [_msg(0x100), _msg(0x200), _msg(0x300), _msg(0x702), _msg(0x100), _msg(0x701)]
    cycles, trailing = split_cycles(order, runtime_frames(db, io), db)
    assert len(cycles) == 1 and trailing == 2


PLANT_IDS = (0x080, 0x100, 0x101, 0x701, 0x310)  # SYNC, sensors, feedback, plant heartbeat, command
_cycle = st.tuples(
    st.lists(st.sampled_from(PLANT_IDS), max_size=4),
    st.booleans(),  # a CommandAck this cycle
)


@given(st.lists(_cycle, min_size=1, max_size=8))
@settings(max_examples=100, deadline=None)
def test_cutting_a_capture_in_bus_order_recovers_every_cycle(db, io, spec):
    frames = runtime_frames(db, io)
    order, expected = [], []
    for inputs, ack in spec:
        outputs = ([0x311] if ack else []) + [0x200, 0x300, 0x702]
        order += [_msg(i) for i in inputs] + [_msg(o) for o in outputs]
        expected.append((inputs, outputs))
    cycles, trailing = split_cycles(order, frames, db)
    got = [([m.arbitration_id for m in c.inputs], [m.arbitration_id for m in c.outputs]) for c in cycles]
    assert got == expected and trailing == 0


def test_replay_command_prints_identical_and_exits_0(recorded):
    result = CliRunner().invoke(replay, [str(recorded[0]["asc"]), str(BASELINE)])
    assert result.exit_code == 0, result.output
    assert f"cycles identical {CYCLES} / {CYCLES}" in result.output
    assert "identical: every actuator frame" in result.output


def test_replay_command_exits_1_and_names_the_first_difference(recorded):
    result = CliRunner().invoke(replay, [str(recorded[0]["blf"]), str(HIGH), "--json"])
    assert result.exit_code == 1, result.output
    answer = json.loads(result.output)
    assert answer["format"] == "fieldloop.replay/1" and answer["identical"] is False
    assert answer["first_difference"]["signal"].startswith("BoilerActuators.")
    assert set(answer["max_abs_difference"]) == {"FeedwaterFlow", "FiringRate", "SprayFlow"}


def test_replay_command_names_an_unreadable_capture(tmp_path):
    path = tmp_path / "broken.blf"
    path.write_bytes(b"LOGG" + b"\x00" * 10)
    result = CliRunner().invoke(replay, [str(path), str(BASELINE)])
    assert result.exit_code == 1
    assert "broken.blf" in result.output
