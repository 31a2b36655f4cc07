"""The soak drill: a seeded timeline of load steps, faults, switches and deployments that passes
the drill checks, runs hours of plant time without an exception, detects every fault it injects
as its kind on its loop, and keeps the heap flat."""

import json

from click.testing import CliRunner
from hypothesis import given, settings, strategies as st

from fieldloop.drill_file import parse_drill
from fieldloop.soak import DETECTION_CYCLES, HEAP_BYTES_PER_CYCLE, soak_document
from fieldloop_cli.main import cli

SEED = 29  # four plant hours with every action kind and four fault kinds


def test_the_same_seed_gives_the_same_timeline_and_another_seed_another():
    assert soak_document(4, SEED) == soak_document(4, SEED)
    assert soak_document(4, SEED)["events"] != soak_document(4, SEED + 1)["events"]


@settings(max_examples=15)
@given(seed=st.integers(0, 2**31), hours=st.floats(1.0, 48.0))
def test_every_generated_timeline_is_a_valid_drill(seed, hours):
    drill = parse_drill(soak_document(hours, seed))
    assert drill.minutes == hours * 60.0


def test_a_four_hour_soak_detects_every_fault_with_a_flat_heap():
    result = CliRunner().invoke(cli, ["drill", "soak", "--plant-hours", "4", "--seed", str(SEED), "--json"])
    assert result.exit_code == 0, result.output
    rep = json.loads(result.stdout)
    assert all(rep["actions"][kind] >= 1 for kind in ("load step", "fault", "switch", "deployment"))
    assert {f["kind"] for f in rep["faults"]} >= {"frame_loss", "frame_frozen", "actuator_stuck", "sensor_fail"}
    for fault in rep["faults"]:
        assert fault["detected_after_cycles"] is not None and fault["detected_after_cycles"] <= DETECTION_CYCLES
    assert rep["heap_growth_bytes_per_cycle"] < HEAP_BYTES_PER_CYCLE
