"""A fleet node's spec file: written and read back unchanged; anything else refused before it
runs, the refusal naming the field."""

import json
from dataclasses import asdict

import pytest
from hypothesis import given, settings, strategies as st

from fieldloop.fleet_spec import MAX_SPEC_BYTES, LoopSpec, NodeSpec, read_spec
from protocol.errors import ConfigurationError

SPEC = NodeSpec(role="plant", index=1, fleet="fleet", router="tcp/127.0.0.1:7447", report="r.json",
                ready="p.ready", epoch="epoch", boilers=((0, 0), (2, 1)),
                loops=(LoopSpec("drum_level", "BoilerSensors.DrumLevel", 1.0),), rate_hz=50.0)


def _written(tmp_path, doc) -> str:
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(doc))
    return str(path)


def test_a_spec_reads_back_as_written(tmp_path):
    SPEC.write(tmp_path / "spec.json")
    assert read_spec(tmp_path / "spec.json") == SPEC


def test_an_oversized_file_is_refused_unread(tmp_path):
    path = tmp_path / "spec.json"
    path.write_bytes(b" " * (MAX_SPEC_BYTES + 1))
    with pytest.raises(ConfigurationError, match="not a fleet node spec"):
        read_spec(path)


@pytest.mark.parametrize("field, value, named", [
    ("role", "operator", "role"), ("index", -1, "index"), ("boilers", [[0, "x"]], "boilers[0][1]"),
    ("boilers", [[0]], "boilers[0]"), ("rate_hz", 0, "rate_hz"), ("minutes", float("inf"), "minutes"),
    ("loops", [{"name": "a", "signal": "B.c"}], "loops[0].setpoint"), ("colour", "red", "colour"),
])
def test_a_bad_field_is_named(tmp_path, field, value, named):
    doc = json.loads(json.dumps(asdict(SPEC)))
    doc[field] = value
    with pytest.raises(ConfigurationError) as err:
        read_spec(_written(tmp_path, doc))
    assert err.value.field == named


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("spec") / "spec.json"


@settings(max_examples=60)
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=20))
def test_any_json_is_read_or_refused_with_a_configuration_error(scratch, doc):
    scratch.write_text(json.dumps(doc))
    try:
        read_spec(scratch)
    except ConfigurationError:
        pass


def test_a_deeply_nested_file_is_refused_as_a_spec_not_a_recursion_error(tmp_path):
    path = tmp_path / "spec.json"
    path.write_text("[" * 100_000)
    with pytest.raises(ConfigurationError, match="not a fleet node spec"):
        read_spec(path)


def test_a_period_too_small_for_the_run_is_refused_naming_ts(tmp_path):
    with pytest.raises(ConfigurationError) as info:
        read_spec(_written(tmp_path, {**asdict(SPEC), "Ts": 1e-300}))
    assert info.value.field == "Ts"
