"""The drill and bench readers take any file: whatever the bytes or the document, they return a
drill (or bench) or raise their own error naming a field; never another exception."""

import tomllib

from hypothesis import HealthCheck, given, settings, strategies as st

from fieldloop.bench_file import BenchFileError, bench_spec, load_bench_file
from protocol.bounded_toml import nesting_depth
from fieldloop.drill_file import DrillError, load_drill, parse_drill
from tests.conftest import REPO
from tests.test_drill_check import GOOD

DRILL_KEYS = ["name", "minutes", "controllers", "events", "expect", "plant", "supervisor", "seed", "at_min",
              "fault", "target", "load_step_kpph", "detected", "modes", "always_auto", "max_deviation", "pi",
              "active", "until_min", "rate", "command", "op", "loop", "mode", "deploy", "file"]
BENCH_KEYS = ["bench", "bus", "zenoh", "runtime", "plant", "name", "minutes", "rate_hz", "interface", "port",
              "coefficients", "Ts", "model", "load_steps", "at_min", "kpph", "safe_values"]
SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                    st.text(max_size=20), st.just(str(REPO / "examples" / "boiler_pi.json")))


def documents(keys: list[str]):
    return st.recursive(SCALARS, lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(keys) | st.text(max_size=8), inner, max_size=5)),
        max_leaves=25)


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(doc=st.dictionaries(st.sampled_from(DRILL_KEYS), documents(DRILL_KEYS), max_size=6))
def test_any_drill_document_is_a_drill_or_a_drill_error(doc):
    try:
        parse_drill(doc, base=REPO / "drills")
    except DrillError as exc:
        assert exc.field and exc.reason


@settings(max_examples=300)
@given(doc=st.dictionaries(st.sampled_from(BENCH_KEYS), documents(BENCH_KEYS), max_size=6))
def test_any_bench_document_is_a_bench_or_a_bench_error(doc):
    try:
        bench_spec(doc, REPO / "examples" / "benches")
    except BenchFileError as exc:
        assert exc.field and exc.reason


def _mangled(original: bytes, edits, path):
    """``original`` with each (position, bytes) edit replacing one byte, written to ``path``."""
    data = bytearray(original)
    for at, new in edits:
        data[at % len(data):at % len(data) + 1] = new
    path.write_bytes(bytes(data))
    return path


@settings(max_examples=200, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.integers(0, len(GOOD) - 1), st.binary(max_size=3)), min_size=1, max_size=4))
def test_a_mangled_drill_file_is_a_drill_or_a_drill_error(tmp_path, edits):
    path = _mangled(GOOD.encode(), edits, tmp_path / "mangled.toml")
    try:
        load_drill(path)
    except DrillError as exc:
        assert exc.field and exc.reason


@settings(max_examples=200, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.integers(0, 900), st.binary(max_size=3)), min_size=1, max_size=4))
def test_a_mangled_bench_file_is_a_bench_or_a_bench_error(tmp_path, edits):
    path = _mangled((REPO / "examples" / "benches" / "one_host.toml").read_bytes(), edits, tmp_path / "mangled.toml")
    try:
        load_bench_file(path)
    except BenchFileError as exc:
        assert exc.field and exc.reason


def test_the_shipped_bench_file_reads():
    with open(REPO / "examples" / "benches" / "one_host.toml", "rb") as fh:
        assert bench_spec(tomllib.load(fh), REPO / "examples" / "benches").minutes == 20.0


def test_a_deeply_nested_drill_is_refused_before_parsing(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("minutes = " + "[" * 5000 + "]" * 5000 + "\n")
    try:
        load_drill(path)
    except DrillError as exc:
        assert "nested deeper than" in exc.reason
    else:
        raise AssertionError("a 5000-deep drill was accepted")


def test_brackets_inside_strings_and_comments_do_not_count():
    text = 'a = "[[[[" # {{{{\nb = \'[[[\'\nc = """\n[[[\n"""\nd = [[1], {x = [2]}]\n'
    assert nesting_depth(text) == 3


@settings(max_examples=300)
@given(text=st.text(alphabet='[]{}"\'#\n =,abc1\\', min_size=1000, max_size=3000))
def test_text_within_the_depth_bound_never_recurses_too_deep_in_tomllib(text):
    if nesting_depth(text) <= 32:
        try:
            tomllib.loads(text)
        except tomllib.TOMLDecodeError:
            pass


def test_a_deep_or_binary_supervisor_file_is_refused_naming_it(tmp_path):
    from protocol.errors import ConfigurationError
    from runtime.config import load_supervisor_config

    deep, binary = tmp_path / "deep.toml", tmp_path / "binary.toml"
    deep.write_text("a = " + "[" * 3000 + "]" * 3000 + "\n")
    binary.write_bytes(b"detection = \xff\xfe\n")
    for path, reason in ((deep, "nested deeper than"), (binary, "cannot read")):
        try:
            load_supervisor_config(path)
        except ConfigurationError as exc:
            assert exc.field == str(path) and reason in exc.reason
        else:
            raise AssertionError(f"{path.name} was accepted")
