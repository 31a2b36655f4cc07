"""The C frame packer (runtime._transmit.TransmitTable) gives CompiledCodec.encode's bytes, bit for bit.

CanIO.write packs the runtime's output frames (actuator frames, RuntimeStatus) from float64
vectors with the C table; protocol.compiled_codec.CompiledCodec stays the reference, and a value
the table refuses is handed back to the codec so that the error naming the signal is the codec's.
So the two must agree on every frame and on every refusal: here the table and the codec get the
same float64 values (the codec as the Python floats ``tolist`` gives, as CanIO hands them over)
and the same counter, on the messages the runtime sends in the boiler DBCs and on a synthetic
DBC of odd layouts (Motorola signals, signed and negative raw values, negative and integer
scales with offsets, unprotected messages, frames of 1, 16 and 64 bytes). Values are drawn on
the raw grid, half a quantum between grid points (ties round half to even), at the DBC ends and
at the tolerance-widened ends, -0.0, anywhere in the accepted range, and outside it.
"""

import functools
import math
from dataclasses import dataclass

import can
import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.codec import MessageCodec
from protocol.compiled_codec import CompiledCodec, SignalLayout
from protocol.crc import H2F_TABLE
from protocol.database import load_database
from protocol.errors import EncodeError
from runtime._transmit import TransmitTable
from runtime.can_io import CanIO, _output_sources, _transmit_message
from runtime.inproc_bus import InProcNetwork
from runtime.io_map import runtime_io
from tests.conftest import REPO

EXAMPLES = settings(derandomize=True, database=None, deadline=None, max_examples=200,
                    suppress_health_check=[HealthCheck.too_slow])

BOILER = load_database()
MULTI_BOILER = load_database(REPO / "protocol" / "multi_boiler.dbc")

# Every layout the packer handles, one message each; the E2E bytes are those of the boiler DBC.
ODD_DBC = "\n".join([
    'VERSION "odd layouts"', "", "NS_ :", "", "BS_:", "", "BU_: Runtime Plant", "",
    "BO_ 5 OddByte: 1 Runtime",
    ' SG_ Duty : 0|8@1+ (0.5,-64) [-64|63.5] "%" Plant',
    "",
    "BO_ 257 OddProtected: 8 Runtime",
    ' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" Plant',
    ' SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" Plant',
    ' SG_ Nib : 15|4@0+ (1,0) [0|15] "" Plant',  # Motorola, beside the counter
    ' SG_ Temp : 19|12@0- (0.5,-40) [-1000|983.5] "degC" Plant',  # Motorola, across a byte
    ' SG_ Flag : 20|1@1+ (1,0) [0|1] "" Plant',
    ' SG_ Gear : 21|3@1- (-2,5) [-1|13] "" Plant',  # negative integer scale
    ' SG_ Level : 32|10@1- (0.25,0) [-128|127.75] "mm" Plant',
    ' SG_ Even : 42|6@1+ (2,1) [1|127] "" Plant',  # integer scale 2: odd raw quotients are ties
    ' SG_ Trim : 55|9@0- (-0.5,10) [-117.5|138] "deg" Plant',  # Motorola, negative scale
    ' SG_ Steps : 56|7@1+ (3,-7) [-7|374] "" Plant',
    "",
    "BO_ 672 OddPlain: 16 Runtime",
    ' SG_ Wide : 7|52@0- (0.001,0) [-2251799813685.248|2251799813685.247] "m" Plant',
    ' SG_ Nib : 48|4@1+ (1,0) [0|15] "" Plant',
    ' SG_ Half : 56|8@1+ (0.5,0) [0|127.5] "" Plant',
    ' SG_ Count : 64|52@1+ (3,-1) [-1|13510798882111484] "" Plant',  # beyond 2**53: floats only
    ' SG_ Bias : 117|11@1- (0.1,1000.25) [897.85|1102.55] "K" Plant',
    "",
    "BO_ 960 OddLong: 64 Runtime",
    ' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" Plant',
    ' SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" Plant',
    ' SG_ Head : 12|4@1+ (1,0) [0|15] "" Plant',
    ' SG_ Mid : 200|20@1- (1e-05,0) [-5.24288|5.24287] "" Plant',
    ' SG_ Tail : 503|16@0+ (0.01,-100) [-100|555.35] "bar" Plant',
    "",
    'BA_DEF_ BO_  "E2E_DataID" INT 0 65535;',
    'BA_DEF_DEF_  "E2E_DataID" 0;',
    'BA_ "E2E_DataID" BO_ 257 2609;',
    'BA_ "E2E_DataID" BO_ 960 2610;',
    "",
])
ODD = cantools.database.load_string(ODD_DBC, database_format="dbc", strict=True)


@dataclass(frozen=True)
class Packer:
    """One TransmitTable and its reference: per message the codec and the positions of its
    values (in codec order) in the vector the table is given."""

    label: str
    table: TransmitTable
    codecs: tuple[CompiledCodec, ...]
    picks: tuple[tuple[int, ...], ...]
    n_values: int

    def reference(self, values: np.ndarray, counter: int, ints: bool = False) -> list[bytes | None]:
        """Per message the codec's frame, or None where it raises EncodeError. ``ints``: the
        values of integer-scaled signals as Python ints (as CanIO's status values once were)."""
        floats = values.tolist()
        frames = []
        for codec, pick in zip(self.codecs, self.picks):
            given = [floats[i] for i in pick]
            if ints:
                given = [int(v) if s.integral and math.isfinite(v) and v % 1 == 0 else v
                         for s, v in zip(codec.layouts, given)]
            try:
                frames.append(codec.encode(given, counter))
            except EncodeError:
                frames.append(None)
        return frames

    def layout_of(self, position: int) -> SignalLayout:
        for codec, pick in zip(self.codecs, self.picks):
            if position in pick:
                return codec.layouts[pick.index(position)]
        raise KeyError(position)


def runtime_outputs(label: str, db) -> Packer:
    """The actuator table CanIO builds: sources by signal name, positions in the outputs."""
    outputs = runtime_io(db).outputs
    sources = _output_sources(outputs)
    codecs = tuple(CompiledCodec(db, message) for message in sources)
    table = TransmitTable(tuple(_transmit_message(c, sources[c.name], "outputs") for c in codecs),
                          len(outputs), H2F_TABLE)
    picks = tuple(tuple(sources[c.name][s] for s in c.signal_names) for c in codecs)
    return Packer(label, table, codecs, picks, len(outputs))


def every_message(label: str, db, names) -> Packer:
    """One table for the messages ``names``: their values concatenated in codec order, then
    reversed, so that no value's position is its position in its message."""
    codecs = tuple(CompiledCodec(db, name) for name in names)
    n = sum(len(c.layouts) for c in codecs)
    picks, first = [], 0
    for c in codecs:
        picks.append(tuple(n - 1 - (first + k) for k in range(len(c.layouts))))
        first += len(c.layouts)
    table = TransmitTable(tuple(_transmit_message(c, dict(zip(c.signal_names, pick)), label)
                                for c, pick in zip(codecs, picks)), n, H2F_TABLE)
    return Packer(label, table, codecs, tuple(picks), n)


BOILER_ACTUATORS = runtime_outputs("boiler actuators", BOILER)
MULTI_BOILER_ACTUATORS = runtime_outputs("multi-boiler actuators", MULTI_BOILER)
BOILER_STATUS = every_message("RuntimeStatus", BOILER, ["RuntimeStatus"])
ODD_MESSAGES = every_message("odd layouts", ODD, [m.name for m in ODD.messages])
PACKERS = [BOILER_ACTUATORS, MULTI_BOILER_ACTUATORS, BOILER_STATUS, ODD_MESSAGES]


# --- values -------------------------------------------------------------------------------------


def _grid(layout: SignalLayout) -> tuple[int, int]:
    """The raw values whose physical values lie in the DBC range."""
    ends = sorted(((layout.minimum - layout.offset) / layout.scale, (layout.maximum - layout.offset) / layout.scale))
    return math.ceil(ends[0] - 1e-9), math.floor(ends[1] + 1e-9)


@functools.cache
def accepted(layout: SignalLayout) -> st.SearchStrategy[float]:
    """Values both must encode: in [low, high], and integral for an integer-scaled signal."""
    low, high = layout.low, layout.high
    zero = [-0.0] if low <= 0 <= high else []
    if layout.integral:
        # Every integer, so that scale 2 or 3 puts values between grid points and on ties.
        ends = [x for x in (layout.minimum, layout.maximum) if x % 1 == 0]
        return st.one_of(st.integers(math.ceil(low), math.floor(high)).map(float), st.sampled_from(ends + zero))
    raw_low, raw_high = _grid(layout)
    ends = [layout.minimum, layout.maximum, low, high, math.nextafter(low, math.inf),
            math.nextafter(high, -math.inf), *zero]
    grid = st.integers(raw_low, raw_high).map(
        lambda k: min(max(k * layout.scale + layout.offset, layout.minimum), layout.maximum))
    halves = (st.integers(raw_low, max(raw_low, raw_high - 1))
              .map(lambda k: (k + 0.5) * layout.scale + layout.offset)
              .filter(lambda x: low <= x <= high))
    return st.one_of(grid, halves, st.sampled_from(ends), st.floats(low, high))


@functools.cache
def refused(layout: SignalLayout) -> st.SearchStrategy[float]:
    """Values both must refuse: outside [low, high], NaN, infinite, or a fraction where the
    signal is integer-scaled."""
    low, high = layout.low, layout.high
    step = abs(layout.scale)
    outside = st.one_of(
        st.sampled_from([math.nextafter(low, -math.inf), math.nextafter(high, math.inf), low - step,
                         high + step, -1e300, 1e300, math.nan, -math.nan, math.inf, -math.inf]),
        st.floats(max_value=math.nextafter(low, -math.inf), allow_infinity=True),
        st.floats(min_value=math.nextafter(high, math.inf), allow_infinity=True),
    )
    if not layout.integral:
        return outside
    fractions = st.one_of(st.sampled_from([0.5, 0.25, 1e-6, 1 - 2 ** -20]),
                          st.floats(0, 1, exclude_min=True, exclude_max=True))
    # Near a large integer a float has no fraction left: only those that keep one.
    fractional = (st.tuples(st.integers(math.floor(low), math.floor(high)), fractions).map(sum)
                  .filter(lambda x: x % 1 != 0 and low <= x <= high))
    widened = [x for x in (low, high) if x % 1 != 0]  # the tolerance: a millionth of a step
    return st.one_of(outside, fractional, *([st.sampled_from(widened)] if widened else []))


def vector(draw, packer: Packer, bad: bool) -> np.ndarray:
    """The table's value vector; with ``bad``, up to three values (perhaps none) refused ones."""
    spoiled = set(draw(st.lists(st.integers(0, packer.n_values - 1), max_size=3, unique=True))) if bad else set()
    values = np.empty(packer.n_values)
    for position in range(packer.n_values):
        layout = packer.layout_of(position)
        values[position] = draw(refused(layout) if position in spoiled else accepted(layout))
    return values


COUNTERS = st.one_of(st.integers(0, 15), st.integers(-(2 ** 63), 2 ** 63 - 1))  # a C long, masked to 4 bits


# --- the runtime's messages and the odd layouts ----------------------------------------------------


@settings(EXAMPLES, max_examples=150)
@given(data=st.data(), counter=COUNTERS)
def test_the_boiler_actuator_frame_is_the_codecs(data, counter):
    values = vector(data.draw, BOILER_ACTUATORS, bad=False)
    assert BOILER_ACTUATORS.table.encode(values, counter) == tuple(BOILER_ACTUATORS.reference(values, counter))


@settings(EXAMPLES, max_examples=150)
@given(data=st.data(), counter=COUNTERS)
def test_the_runtime_status_frame_is_the_codecs(data, counter):
    values = vector(data.draw, BOILER_STATUS, bad=False)
    frames = BOILER_STATUS.table.encode(values, counter)
    assert frames == tuple(BOILER_STATUS.reference(values, counter))
    assert frames == tuple(BOILER_STATUS.reference(values, counter, ints=True))  # every status value an integer


@settings(EXAMPLES, max_examples=60)
@given(data=st.data(), counter=COUNTERS)
def test_every_actuator_frame_of_the_multi_boiler_is_the_codecs(data, counter):
    values = vector(data.draw, MULTI_BOILER_ACTUATORS, bad=False)
    frames = MULTI_BOILER_ACTUATORS.table.encode(values, counter)
    assert frames == tuple(MULTI_BOILER_ACTUATORS.reference(values, counter))
    assert len(frames) == len(MULTI_BOILER_ACTUATORS.codecs) > 1


@settings(EXAMPLES, max_examples=300)
@given(data=st.data(), counter=COUNTERS)
def test_odd_layouts_are_packed_as_the_codec_packs_them(data, counter):
    values = vector(data.draw, ODD_MESSAGES, bad=False)
    assert ODD_MESSAGES.table.encode(values, counter) == tuple(ODD_MESSAGES.reference(values, counter))


def test_the_odd_dbc_has_the_layouts_it_is_meant_to_exercise():
    layouts = [s for c in ODD_MESSAGES.codecs for s in c.layouts]
    assert any(not s.little_endian and s.sign_bit for s in layouts)
    assert any(s.scale < 0 and s.integral for s in layouts) and any(s.scale < 0 and not s.integral for s in layouts)
    assert any(s.integral and s.scale != 1 and s.offset != 0 for s in layouts)
    assert any(s.mask.bit_length() == 52 for s in layouts)
    assert {c.length for c in ODD_MESSAGES.codecs} == {1, 8, 16, 64}
    assert {c.protected for c in ODD_MESSAGES.codecs} == {True, False}


BYTE = every_message("OddByte", ODD, ["OddByte"])  # Duty: raw = (value + 64) / 0.5


@pytest.mark.parametrize("value, raw", [(-63.75, 0), (-63.25, 2), (-62.75, 2), (63.25, 254), (-0.25, 128),
                                        (0.25, 128), (-0.0, 128)])
def test_a_value_half_a_quantum_between_grid_points_rounds_half_to_even(value, raw):
    values = np.array([value])
    assert BYTE.table.encode(values, 0) == (bytes([raw]),) == tuple(BYTE.reference(values, 0))


# --- refusals ----------------------------------------------------------------------------------


@settings(EXAMPLES, max_examples=300)
@given(packer=st.sampled_from(PACKERS), data=st.data(), counter=st.integers(0, 15))
def test_the_table_refuses_exactly_what_the_codec_refuses(packer, data, counter):
    values = vector(data.draw, packer, bad=True)
    expected = packer.reference(values, counter)
    frames = packer.table.encode(values, counter)
    assert (frames is None) == (None in expected)
    if frames is not None:
        assert frames == tuple(expected)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, math.nextafter(-1e-6, -math.inf),
                                   math.nextafter(3.000001, math.inf), 1.5, 2.0000001])
def test_a_mode_that_is_no_number_out_of_range_or_a_fraction_is_refused(value):
    pick = BOILER_STATUS.picks[0]
    values = np.zeros(BOILER_STATUS.n_values)
    values[pick[0]] = value  # Loop1Mode: integer-scaled, 0..3
    assert BOILER_STATUS.table.encode(values, 0) is None
    with pytest.raises(EncodeError, match="RuntimeStatus.Loop1Mode"):
        BOILER_STATUS.codecs[0].encode([values.tolist()[i] for i in pick], 0)


def test_one_refused_value_refuses_every_message_of_the_table():
    values = np.zeros(MULTI_BOILER_ACTUATORS.n_values)
    assert MULTI_BOILER_ACTUATORS.table.encode(values, 0) is not None
    values[MULTI_BOILER_ACTUATORS.picks[-1][-1]] = -1.0
    assert MULTI_BOILER_ACTUATORS.table.encode(values, 0) is None


# --- construction and arguments ----------------------------------------------------------------

FIELD = (0, 12, 14, True, False, 0.01, 0.0, 0.0, 163.83)  # source, shift, bits, little, integral, ...
MESSAGE = (8, 0x5A, (FIELD,))


def _table(messages=(MESSAGE,), n_values=1, crc=H2F_TABLE) -> TransmitTable:
    return TransmitTable(messages, n_values, crc)


def _with(field=FIELD, **changes) -> tuple:
    names = ("source", "shift", "bits", "little", "integral", "scale", "offset", "low", "high")
    return tuple(changes.get(name, value) for name, value in zip(names, field))


def test_the_table_these_tests_spoil_is_well_formed():
    (frame,) = _table().encode(np.array([1.0]), 3)  # raw 100 at bit 12, counter 3
    assert len(frame) == 8 and int.from_bytes(frame, "little") >> 8 == 100 << 4 | 3


@pytest.mark.parametrize("field", [
    _with(source=1), _with(source=-1),  # outside the value vector
    _with(shift=0, bits=53), _with(bits=0),  # raw values exact in a double; at least one bit
    _with(shift=51), _with(shift=-1), _with(shift=20, bits=45),  # beyond the frame
    _with(scale=0.0), _with(scale=math.inf), _with(scale=math.nan), _with(offset=math.inf),
    _with(low=math.nan), _with(high=math.nan), _with(low=-math.inf), _with(high=math.inf),
    _with(shift=2**31 - 1),  # a shift + bits that would overflow the fit check
], ids=["source n", "source -1", "53 bits", "0 bits", "past the end", "negative shift", "45 bits at 20",
        "scale 0", "scale inf", "scale nan", "offset inf", "low nan", "high nan", "low -inf", "high inf",
        "shift at INT_MAX"])
def test_a_field_that_does_not_fit_is_a_value_error(field):
    with pytest.raises(ValueError):
        _table(((8, 0x5A, (field,)),))


@pytest.mark.parametrize("message", [
    (8, -2, (FIELD,)), (8, 256, (FIELD,)),  # the CRC register after the data ID, or -1
    (0, -1, ()), (65, -1, ()),  # 1..64 bytes (CAN FD)
    (1, 0x5A, ()),  # a protected frame has its CRC and counter bytes
], ids=["register -2", "register 256", "length 0", "length 65", "protected 1 byte"])
def test_a_message_of_a_bad_length_or_register_is_a_value_error(message):
    with pytest.raises(ValueError):
        _table((message,))


def test_the_largest_frame_and_field_are_accepted():
    table = _table(((64, -1, ((0, 512 - 52, 52, False, True, 1.0, 0.0, 0.0, 2.0 ** 52 - 1),)),))
    (frame,) = table.encode(np.array([2.0 ** 52 - 1]), 0)
    assert frame == bytes([0xFF] * 6 + [0xF0]) + bytes(57)  # its bits: the first 52 on the wire


@pytest.mark.parametrize("crc", [H2F_TABLE[:255], H2F_TABLE + b"\0", b""], ids=["255 bytes", "257 bytes", "empty"])
def test_a_crc_table_not_of_256_bytes_is_a_value_error(crc):
    with pytest.raises(ValueError):
        _table(crc=crc)


@pytest.mark.parametrize("messages, crc", [
    ([MESSAGE], H2F_TABLE),  # messages: a tuple
    (("not a message",), H2F_TABLE),
    (((8, 0x5A),), H2F_TABLE),  # (length, register, fields)
    (((8, 0x5A, [FIELD]),), H2F_TABLE),  # fields: a tuple
    (((8, 0x5A, (FIELD[:8],)),), H2F_TABLE),  # nine items a field
    (((8, 0x5A, (list(FIELD),)),), H2F_TABLE),
    (((8, 0x5A, (_with(scale="0.01"),)),), H2F_TABLE),
    ((MESSAGE,), list(H2F_TABLE)),  # the CRC table: bytes
], ids=["messages list", "message str", "message pair", "fields list", "short field", "field list",
        "scale str", "crc list"])
def test_arguments_of_the_wrong_type_are_a_type_error(messages, crc):
    with pytest.raises(TypeError):
        TransmitTable(messages, 1, crc)


def test_a_negative_value_count_is_a_value_error():
    with pytest.raises(ValueError):
        _table(((8, 0x5A, ()),), n_values=-1)


@pytest.mark.parametrize("values", [
    np.zeros(2), np.zeros(0), np.zeros((1, 1)), np.zeros(1, dtype=np.float32), np.zeros(1, dtype=np.int64),
    np.zeros(1, dtype=">f8"),
], ids=["2 values", "none", "2-D", "float32", "int64", "big-endian float64"])
def test_encode_refuses_a_vector_of_the_wrong_shape_or_dtype_with_a_value_error(values):
    with pytest.raises(ValueError):
        _table().encode(values, 0)


@pytest.mark.parametrize("args", [([0.0], 0), ((0.0,), 0), (np.zeros(1), None), (np.zeros(1), 1.0), (np.zeros(1),)],
                         ids=["list", "tuple", "counter None", "counter float", "no counter"])
def test_encode_refuses_arguments_of_the_wrong_type_with_a_type_error(args):
    with pytest.raises(TypeError):
        _table().encode(*args)


def test_encode_reads_a_strided_vector_as_its_values():
    values = np.array([0.0, 101.5, 0.0, 1.25, 0.0, 3.125, 0.0])
    strided = values[1::2]
    assert not strided.flags.c_contiguous
    assert BOILER_ACTUATORS.table.encode(strided, 7) == BOILER_ACTUATORS.table.encode(strided.copy(), 7)
    assert BOILER_ACTUATORS.table.encode(strided, 7) == tuple(BOILER_ACTUATORS.reference(strided, 7))


# --- through CanIO -------------------------------------------------------------------------------

RIO = runtime_io(BOILER)
STATUS = CompiledCodec(BOILER, "RuntimeStatus")
ACTUATORS = CompiledCodec(BOILER, "BoilerActuators")
HEARTBEAT = MessageCodec(BOILER, "Heartbeat_Runtime")


def _sent(plant: can.BusABC) -> list[tuple[int, bytes]]:
    frames = []
    while (msg := plant.recv(timeout=0.0)) is not None:
        frames.append((msg.arbitration_id, bytes(msg.data)))
    return frames


def _status_values(modes: np.ndarray, faults: np.ndarray, cycle: int) -> list[int]:
    """RuntimeStatus's values in codec order, as ints: the first three loops' modes and faults."""
    by_name = {"CycleCounter": cycle & 0xFFFF}
    for loop in range(3):
        by_name[f"Loop{loop + 1}Mode"] = int(modes[loop]) if loop < len(modes) else 0
        by_name[f"Loop{loop + 1}Faults"] = int(faults[loop]) if loop < len(faults) else 0
    return [by_name[name] for name in STATUS.signal_names]


@st.composite
def cycles(draw) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    m = len(RIO.outputs)
    written = []
    for _ in range(draw(st.integers(1, 4))):
        u = vector(draw, BOILER_ACTUATORS, bad=False)
        modes = np.array(draw(st.lists(st.integers(0, 3), min_size=m, max_size=m)), dtype=np.int8)
        faults = np.array(draw(st.lists(st.integers(0, 127), min_size=m, max_size=m)), dtype=np.int64)
        written.append((u, modes, faults, draw(st.integers(0, 2 ** 31))))
    return written


@settings(EXAMPLES, max_examples=80)
@given(written=cycles())
def test_canio_sends_the_frames_the_codecs_give(written):
    network = InProcNetwork()
    try:
        io, plant = CanIO(network.open("ch"), BOILER, RIO), network.open("ch")
        expected = []
        for counter, (u, modes, faults, cycle) in enumerate(written):  # the E2E counter starts at 0
            io.write(u, modes, faults, cycle)
            pick = BOILER_ACTUATORS.picks[0]
            expected += [(ACTUATORS.frame_id, ACTUATORS.encode([u.tolist()[i] for i in pick], counter)),
                         (STATUS.frame_id, STATUS.encode(_status_values(modes, faults, cycle), counter)),
                         (HEARTBEAT.frame_id, HEARTBEAT.encode({"NodeState": 5}))]
        assert _sent(plant) == expected
    finally:
        network.shutdown()


@pytest.mark.parametrize("output, value", [(0, 163.84), (1, -0.001), (2, math.nan), (1, math.inf)])
def test_an_output_the_packer_refuses_raises_the_codecs_error_and_sends_no_actuator_frame(output, value):
    network = InProcNetwork()
    try:
        io, plant = CanIO(network.open("ch"), BOILER, RIO), network.open("ch")
        m = len(RIO.outputs)
        u = RIO.output_range[:, 0].copy()
        u[output] = value
        with pytest.raises(EncodeError) as raised:
            io.write(u, np.ones(m, dtype=np.int8), np.zeros(m, dtype=np.int64), 0)
        with pytest.raises(EncodeError) as codec:
            ACTUATORS.encode([u.tolist()[i] for i in BOILER_ACTUATORS.picks[0]], 0)
        assert raised.value.signal == RIO.outputs[output].split(".", 1)[1]
        assert (raised.value.message, str(raised.value)) == (codec.value.message, str(codec.value))
        assert ACTUATORS.frame_id not in [frame_id for frame_id, _ in _sent(plant)]
    finally:
        network.shutdown()
