"""The coefficient loader's bounds: a hostile file or deployment fails fast, naming the field,
in bounded time and memory, and raises nothing but the loader's own errors.

Wall-time bounds are about ten times what was measured (docs/security.md), so they catch a
hang or a quadratic walk, not a slow machine."""

from __future__ import annotations

import copy
import json
import os
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import strict_json
from protocol.coefficients import (
    MAX_FILE_BYTES,
    MAX_LOOPS,
    MAX_STATES,
    CoefficientError,
    load_coefficients,
    parse_coefficient_bytes,
    parse_coefficients,
    seal,
)
from protocol.errors import ConfigurationError
from protocol.signing import TrustedKeys, generate_keypair
from protocol.strict_json import MAX_JSON_DEPTH, StrictJsonError, parse_strict_json, read_bounded
from tests.conftest import BASELINE, REPO

MPC = REPO / "examples" / "boiler_mpc_firing.json"


def _document(path: Path = BASELINE) -> dict:
    return json.loads(path.read_text())


def _refused(call, field: str | None = None, within_s: float | None = None) -> CoefficientError:
    start = time.perf_counter()
    with pytest.raises(CoefficientError) as err:
        call()
    elapsed = time.perf_counter() - start
    if within_s is not None:
        assert elapsed < within_s, f"refused after {elapsed:.2f} s"
    if field is not None:
        assert err.value.field == field, err.value
    return err.value


def _with_states(n: int) -> dict:
    """The baseline PI with ``n`` declared states: every matrix has ``n`` rows or columns as
    the schema says, but A's rows are one entry long (the file stays small enough to fit the
    byte limit; the count is what must be refused)."""
    document = _document()
    ctrl = document["controller"]
    ctrl["A"] = [[0.0] for _ in range(n)]
    ctrl["B"] = [[0.0] * 3 for _ in range(n)]
    ctrl["Kaw"] = [[0.0] * 3 for _ in range(n)]
    ctrl["C"] = [[0.0] * n for _ in range(3)]
    return seal(document)


def _nested(depth: int) -> str:
    """The baseline file's text with ``depth`` nested arrays in metadata.design."""
    document = _document()
    document["metadata"]["design"]["nest"] = "__NEST__"
    return json.dumps(document).replace('"__NEST__"', "[" * depth + "]" * depth)


# --- size -----------------------------------------------------------------------------------


def test_a_40_mb_file_is_refused_in_under_a_second_without_being_read(tmp_path, monkeypatch):
    path = tmp_path / "big.json"
    with open(path, "wb") as f:
        f.truncate(40 * 1024 * 1024)  # sparse: the size is there, the bytes need not be
    reads = []

    class Spy:
        def __init__(self, f):
            self._f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._f.close()

        def fileno(self):
            return self._f.fileno()

        def read(self, n=-1):
            reads.append(n)
            return self._f.read(n)

    monkeypatch.setattr(strict_json, "open", lambda p, mode: Spy(open(p, mode)), raising=False)
    err = _refused(lambda: load_coefficients(path), "$", within_s=1.0)
    assert f"larger than {MAX_FILE_BYTES} bytes" in err.reason and reads == []


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_a_file_without_a_size_is_read_no_further_than_the_limit():
    err = _refused(lambda: load_coefficients("/dev/zero"), "$", within_s=1.0)
    assert f"larger than {MAX_FILE_BYTES} bytes" in err.reason


def test_bytes_past_the_limit_are_refused_before_they_are_parsed():
    err = _refused(lambda: parse_coefficient_bytes(b"[" * (MAX_FILE_BYTES + 1)), "$", within_s=1.0)
    assert f"larger than {MAX_FILE_BYTES} bytes" in err.reason


def test_read_bounded_reads_a_file_at_the_limit(tmp_path):
    path = tmp_path / "f"
    path.write_bytes(b"x" * 100)
    assert read_bounded(path, 100) == b"x" * 100
    with pytest.raises(StrictJsonError, match="larger than 99 bytes"):
        read_bounded(path, 99)


# --- depth ----------------------------------------------------------------------------------


def test_nesting_1000_deep_is_refused_naming_the_depth_without_a_recursion_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text(_nested(1000))
    err = _refused(lambda: load_coefficients(path), "$", within_s=1.0)
    assert "1003 levels deep" in err.reason and f"more than the {MAX_JSON_DEPTH}" in err.reason


def test_nesting_at_the_limit_loads_and_one_level_more_is_refused():
    def nested(depth):  # metadata.design is 3 deep: the arrays add the rest
        document = _document()
        document["metadata"]["design"]["nest"] = value = []
        for _ in range(depth - 4):
            value.append([])
            value = value[0]
        return json.dumps(seal(document)).encode()

    assert parse_coefficient_bytes(nested(MAX_JSON_DEPTH)).metadata["design"]["nest"]
    assert "33 levels deep" in _refused(lambda: parse_coefficient_bytes(nested(MAX_JSON_DEPTH + 1)), "$").reason


def test_brackets_inside_strings_do_not_count_as_nesting():
    text = json.dumps({"s": "[" * 1000 + '\\"{' * 100})
    assert parse_strict_json(text.encode())["s"].startswith("[[[")


def test_a_deep_document_built_in_memory_is_refused_naming_its_path():
    document = _document()
    nest: list = []
    document["metadata"]["design"]["nest"] = nest
    for _ in range(5000):  # deeper than the interpreter's recursion limit
        nest.append([])
        nest = nest[0]
    err = _refused(lambda: parse_coefficients(document), within_s=1.0)
    assert err.field.startswith("$.metadata.design.nest[0]") and f"more than {MAX_JSON_DEPTH} levels" in err.reason


# --- states and loops -----------------------------------------------------------------------


def test_a_sealed_3000_state_file_is_refused_in_under_2_s_naming_the_state_count(tmp_path):
    path = tmp_path / "states.json"
    path.write_text(json.dumps(_with_states(3000)))
    err = _refused(lambda: load_coefficients(path), "$.controller.A", within_s=2.0)
    assert f"3000 states, more than the {MAX_STATES}" in err.reason


def test_a_full_3000_by_3000_matrix_in_memory_is_refused_before_it_is_walked_or_hashed():
    document = _document()
    row = [0.5] * 3000
    document["controller"]["A"] = [row] * 3000  # one row shared: the test itself stays small
    err = _refused(lambda: parse_coefficients(document), "$.controller.A", within_s=2.0)
    assert "3000 states" in err.reason


def test_the_state_limit_itself_loads(tmp_path):
    document = _with_states(MAX_STATES)
    document["controller"]["A"] = [[0.0] * MAX_STATES for _ in range(MAX_STATES)]
    assert parse_coefficient_bytes(json.dumps(seal(document)).encode()).controller.n_states == MAX_STATES


@pytest.mark.parametrize("side", ["inputs", "outputs"])
def test_more_loops_than_the_limit_are_refused_naming_the_count(side):
    document = _document()
    document["bindings"][side] = [{"name": f"x{i}", "signal": f"M.S{i}"} for i in range(MAX_LOOPS + 1)]
    err = _refused(lambda: parse_coefficients(seal(document)), f"$.bindings.{side}", within_s=1.0)
    assert f"{MAX_LOOPS + 1} {side}, more than the {MAX_LOOPS}" in err.reason


def test_a_long_horizon_mpc_with_many_outputs_is_refused_in_bounded_time():
    """256 one-function Laguerre networks over a 10 000-sample horizon: the constraint rows are
    recomputed by doubling, not sample by sample (that took 6 s; now 1 to 2 s)."""
    document = _document(MPC)
    m, horizon = MAX_LOOPS, 10_000
    zeros = lambda rows, cols: [[0.0] * cols for _ in range(rows)]  # noqa: E731
    document["bindings"]["outputs"] = [{"name": f"o{i}", "signal": f"M.S{i}"} for i in range(m)]
    document["operating_point"]["u0"] = [0.4] * m
    document["limits"] = {"u_min": [0.25] * m, "u_max": [1.0] * m, "du_max": [0.016] * m}
    document["controller"].update(
        A=[[0.5, 0.0], [0.5, 1.0]], B=zeros(2, m), C=[[0.0, 1.0]], Kf=[[0.1], [0.5]],
        laguerre={"a": [0.5] * m, "N": [1] * m}, Np=horizon, instants=[0, horizon - 1],
        Omega=[[float(i == j) for j in range(m)] for i in range(m)], Psi=zeros(m, 2), K=zeros(m, 2),
        M_du=zeros(2 * m, m), M_u=zeros(2 * m, m))
    data = json.dumps(seal(document)).encode()
    assert len(data) <= MAX_FILE_BYTES
    _refused(lambda: parse_coefficient_bytes(data), "$.controller.M_du[0]", within_s=20.0)


# --- bytes, as over Zenoh -------------------------------------------------------------------


def test_parse_coefficient_bytes_loads_what_load_coefficients_loads(db):
    assert parse_coefficient_bytes(BASELINE.read_bytes(), db=db).sha256 == load_coefficients(BASELINE, db=db).sha256


def test_parse_coefficient_bytes_applies_the_depth_and_state_limits():
    assert "levels deep" in _refused(lambda: parse_coefficient_bytes(_nested(1000).encode()), "$").reason
    states = json.dumps(_with_states(3000)).encode()
    assert "3000 states" in _refused(lambda: parse_coefficient_bytes(states), "$.controller.A").reason


def test_the_shipped_examples_sit_far_inside_the_limits(db):
    for path in sorted((REPO / "examples").glob("*.json")):
        coeffs = load_coefficients(path, accept_marginal=True)
        assert path.stat().st_size * 10 < MAX_FILE_BYTES, path
        assert coeffs.controller.n_states * 4 < MAX_STATES and len(coeffs.inputs) * 10 < MAX_LOOPS, path


# --- nothing but the loader's errors --------------------------------------------------------

_scalars = (st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12))
_json = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                         max_size=4), max_leaves=24)


def _paths(value, prefix=()):
    """Every path into a document (keys and indices), the root included."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, prefix + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from _paths(item, prefix + (i,))


def _replaced(document, path, value):
    if not path:
        return value
    target = document
    for step in path[:-1]:
        target = target[step]
    target[path[-1]] = value
    return document


def _only_configuration_errors(data: bytes, **kwargs) -> None:
    try:
        parse_coefficient_bytes(data, **kwargs)
    except ConfigurationError:
        pass


@pytest.fixture(scope="module")
def trusted(tmp_path_factory):
    directory = tmp_path_factory.mktemp("trusted")
    generate_keypair(directory, "ops")
    return TrustedKeys.load(directory)


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(document=_json)
def test_any_json_document_raises_only_configuration_errors(document):
    _only_configuration_errors(json.dumps(document).encode())


@settings(max_examples=300)
@given(data=st.binary(max_size=400))
def test_any_bytes_raise_only_configuration_errors(data):
    _only_configuration_errors(data)


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_valid_file_with_any_one_value_replaced_and_resealed_raises_only_configuration_errors(
        data, db, trusted):
    """Resealed, so the hash passes and the replacement reaches the deeper checks (the
    signature among them: a ``signature`` field is one of the places a value may go). Numbers
    are drawn more often: most of a file is matrix entries."""
    original = _document(data.draw(st.sampled_from([BASELINE, MPC]), label="file"))
    candidates = sorted(_paths(original), key=repr) + [("signature",)]
    path = data.draw(st.sampled_from(candidates), label="path")
    document = _replaced(copy.deepcopy(original), path, data.draw(st.floats() | _json, label="value"))
    try:
        document = seal(document) if isinstance(document, dict) else document
    except CoefficientError:  # NaN or a huge integer: it goes in unsealed
        pass
    with_keys = data.draw(st.booleans(), label="trusted")
    _only_configuration_errors(json.dumps(document).encode(), db=db, trusted=trusted if with_keys else None)
