"""The compiled codec gives cantools' bits and cantools' values, for every message of every DBC.

cantools is the reference: ``Message.encode(strict=False)`` then the E2E counter and CRC
written on its bytes (:func:`protocol.e2e.protect_with_prefix`), and ``decode_simple``. Values
are compared by ``repr``, so a float is equal only to the same float (sign of zero included)
and an int never passes for a float.
"""

import math
from pathlib import Path

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.compiled_codec import CompiledCodec
from protocol.database import E2E_COUNTER_SIGNAL, E2E_CRC_SIGNAL, load_database
from protocol.e2e import data_id_crc, protect_with_prefix
from protocol.errors import DatabaseError, DecodeError, EncodeError
from protocol.plant_dbc import plant_database
from protocol.plant_file import load_plant_description

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = settings(derandomize=True, database=None, deadline=None, max_examples=200,
                    suppress_health_check=[HealthCheck.too_slow])
SHIPPED = {
    "boiler_header": load_database(),
    "multi_boiler": load_database(REPO / "protocol" / "multi_boiler.dbc"),
    "wood_berry plant": plant_database(load_plant_description(REPO / "examples/plants/wood_berry.json"))[0],
}
MESSAGES = [(label, m.name) for label, db in SHIPPED.items() for m in db.messages]


def reference_encode(message, codec: CompiledCodec, values, counter: int) -> bytes:
    data = dict(zip(codec.signal_names, values))
    if codec.data_id is None:
        return message.encode(data, scaling=True, padding=False, strict=False)
    data.update({E2E_CRC_SIGNAL: 0, E2E_COUNTER_SIGNAL: counter & 0xF})
    frame = message.encode(data, scaling=True, padding=False, strict=False)
    return protect_with_prefix(frame, data_id_crc(codec.data_id), counter)


def reference_decode(message, codec: CompiledCodec, payload: bytes) -> tuple:
    decoded = message.decode_simple(payload, decode_choices=False, scaling=True)
    return tuple(decoded[name] for name in codec.signal_names)


def exact(values) -> list[str]:
    return [repr(v) for v in values]


@st.composite
def dbc_values(draw, codec: CompiledCodec):
    """Values anywhere in each signal's DBC range: on the raw grid, at the ends, or between."""
    values = []
    for s in codec.layouts:
        on_grid = draw(st.integers(math.ceil((s.minimum - s.offset) / s.scale - 1e-9),
                                   math.floor((s.maximum - s.offset) / s.scale + 1e-9))
                       if s.scale > 0 else
                       st.integers(math.ceil((s.maximum - s.offset) / s.scale - 1e-9),
                                   math.floor((s.minimum - s.offset) / s.scale + 1e-9)))
        grid_value = on_grid * s.scale + s.offset
        grid_value = min(max(grid_value, s.minimum), s.maximum)
        if s.integral:
            values.append(draw(st.sampled_from([int(round(grid_value)), float(round(grid_value))])))
        else:
            values.append(draw(st.one_of(st.just(grid_value), st.floats(s.minimum, s.maximum),
                                         st.sampled_from([s.minimum, s.maximum]))))
    return tuple(values)


# --- the shipped DBCs and a generated plant DBC ---------------------------------------------


EVERY_MESSAGE = settings(EXAMPLES, max_examples=15 * len(MESSAGES))
CODECS = {(dbc, name): CompiledCodec(SHIPPED[dbc], name) for dbc, name in MESSAGES}


@EVERY_MESSAGE
@given(key=st.sampled_from(MESSAGES), data=st.data())
def test_encode_gives_the_bytes_cantools_and_the_e2e_protection_give(key, data):
    codec = CODECS[key]
    values = data.draw(dbc_values(codec))
    counter = data.draw(st.integers(0, 255))
    message = SHIPPED[key[0]].get_message_by_name(key[1])
    assert codec.encode(values, counter) == reference_encode(message, codec, values, counter)


@EVERY_MESSAGE
@given(key=st.sampled_from(MESSAGES), data=st.data())
def test_decode_gives_the_values_cantools_gives_for_any_payload(key, data):
    codec = CODECS[key]
    payload = data.draw(st.binary(min_size=codec.length, max_size=codec.length))
    message = SHIPPED[key[0]].get_message_by_name(key[1])
    assert exact(codec.decode(payload)) == exact(reference_decode(message, codec, payload))


def test_every_shipped_message_is_compared():
    assert {"BoilerSensors", "RuntimeCommand", "HeaderSensors", "PlantSensors1"} <= {name for _, name in MESSAGES}


# --- random layouts: both byte orders, signed, scaled -----------------------------------------

SCALES = [1, 2, 3, 0.5, 0.25, 0.1, 0.01, 0.001, 1e-05, -1, -0.5, -0.1]
OFFSETS = [0, 1, -40, 0.5, -273.15, 4, 1000.25]


@st.composite
def random_signal(draw, region_bytes: int):
    bits = draw(st.integers(1, min(32, 8 * region_bytes)))
    scale = draw(st.one_of(st.sampled_from(SCALES), st.floats(1e-3, 50.0)))
    offset = draw(st.one_of(st.sampled_from(OFFSETS), st.floats(-1e3, 1e3)))
    return {
        "bits": bits,
        "signed": draw(st.booleans()) and bits > 1,
        "big_endian": draw(st.booleans()),
        "position": draw(st.integers(0, 8 * region_bytes - bits)),
        "scale": scale,
        "offset": offset,
        "narrow": draw(st.booleans()),
    }


def _signal_line(index: int, first_byte: int, s: dict) -> str:
    base = 8 * first_byte + s["position"]  # region-relative bit, in the signal's own numbering
    if s["big_endian"]:
        start = 8 * (base // 8) + 7 - base % 8  # the sawtooth number of its most significant bit
    else:
        start = base
    raw_lo = -(1 << (s["bits"] - 1)) if s["signed"] else 0
    raw_hi = (1 << (s["bits"] - 1)) - 1 if s["signed"] else (1 << s["bits"]) - 1
    if s["narrow"] and raw_hi - raw_lo > 4:
        raw_lo, raw_hi = raw_lo + 1, raw_hi - 2
    ends = sorted((raw_lo * s["scale"] + s["offset"], raw_hi * s["scale"] + s["offset"]))
    order = "0" if s["big_endian"] else "1"
    sign = "-" if s["signed"] else "+"
    return (f' SG_ S{index} : {start}|{s["bits"]}@{order}{sign} ({s["scale"]!r},{s["offset"]!r}) '
            f'[{ends[0]!r}|{ends[1]!r}] "u" B')


@st.composite
def random_message_dbc(draw):
    """A DBC with one message whose signals own disjoint byte regions (any bit offset inside)."""
    protected = draw(st.booleans())
    length = draw(st.integers(3 if protected else 1, 8))
    first = 2 if protected else 0
    lines = []
    index = 0
    while first < length and index < 6:
        region = draw(st.integers(1, min(4, length - first)))
        lines.append(_signal_line(index, first, draw(random_signal(region))))
        first += region
        index += 1
    e2e = [' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" B', ' SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" B']
    text = "\n".join([
        'VERSION "random"', "", "NS_ :", "", "BS_:", "", "BU_: A B", "",
        f"BO_ 291 Probe: {length} A", *(e2e if protected else []), *lines, "",
        'BA_DEF_ BO_  "E2E_DataID" INT 0 65535;',
        'BA_DEF_DEF_  "E2E_DataID" 0;',
        *(['BA_ "E2E_DataID" BO_ 291 2609;'] if protected else []), "",
    ])
    return cantools.database.load_string(text, database_format="dbc", strict=True)


@EXAMPLES
@given(db=random_message_dbc(), data=st.data())
def test_random_layouts_encode_bit_for_bit_like_cantools(db, data):
    codec = CompiledCodec(db, "Probe")
    values = data.draw(dbc_values(codec))
    counter = data.draw(st.integers(0, 15))
    assert codec.encode(values, counter) == reference_encode(db.get_message_by_name("Probe"), codec,
                                                             values, counter)


@EXAMPLES
@given(db=random_message_dbc(), data=st.data())
def test_random_layouts_decode_like_cantools(db, data):
    codec = CompiledCodec(db, "Probe")
    payload = data.draw(st.binary(min_size=codec.length, max_size=codec.length))
    assert exact(codec.decode(payload)) == exact(reference_decode(db.get_message_by_name("Probe"), codec, payload))


def test_a_big_endian_signed_signal_reads_its_most_significant_bit_first():
    db = cantools.database.load_string(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\nBO_ 5 Probe: 2 A\n'
        ' SG_ T : 7|12@0- (0.5,0) [-1024|1023.5] "degC" B\n', database_format="dbc", strict=True)
    codec = CompiledCodec(db, "Probe")
    assert codec.decode(bytes([0xFF, 0xE0])) == (-1.0,)  # raw 0xFFE = -2
    assert codec.encode((-1.0,)) == bytes([0xFF, 0xE0])


# --- refusals ----------------------------------------------------------------------------------

SENSORS = (1.0, 6.306, 500.0, 438.75)


def test_encode_refuses_a_value_out_of_range_naming_the_signal():
    codec = CompiledCodec(load_database(), "BoilerSensors")
    with pytest.raises(EncodeError, match=r"BoilerSensors.SteamTemp: 900.0 degC outside \[0.0, 819.1\]") as raised:
        codec.encode((1.0, 6.306, 900.0, 438.75), counter=0)
    assert raised.value.signal == "SteamTemp"


def test_encode_refuses_the_wrong_number_of_values():
    codec = CompiledCodec(load_database(), "BoilerSensors")
    with pytest.raises(EncodeError, match="expected 4 values"):
        codec.encode(SENSORS[:3], counter=0)


def test_encode_refuses_a_protected_frame_without_a_counter():
    with pytest.raises(EncodeError, match="counter required"):
        CompiledCodec(load_database(), "BoilerSensors").encode(SENSORS)


def test_encode_takes_a_numpy_slice():
    np = pytest.importorskip("numpy")
    codec = CompiledCodec(load_database(), "BoilerSensors")
    assert codec.encode(np.array([0.0, *SENSORS])[1:], 3) == codec.encode(SENSORS, 3)


def test_encode_takes_numpy_scalars_and_ints_as_the_same_numbers():
    np = pytest.importorskip("numpy")
    codec = CompiledCodec(load_database(), "BoilerSensors")
    # Values whose quotients are exact in float32 too, so every type rounds to the same raw value.
    values = (np.float32(1.0), np.int64(6), np.float32(500.0), 438)
    assert codec.encode(values, 3) == codec.encode((1.0, 6.0, 500.0, 438.0), 3)


def test_decode_refuses_a_payload_of_the_wrong_length_naming_the_message():
    with pytest.raises(DecodeError, match="BoilerSensors: expected 8 bytes, got 7"):
        CompiledCodec(load_database(), "BoilerSensors").decode(bytes(7))


def test_a_signal_over_the_e2e_bytes_is_a_database_error():
    db = cantools.database.load_string(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\nBO_ 5 Probe: 8 A\n'
        ' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" B\n SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" B\n'
        ' SG_ Level : 15|8@0+ (1,0) [0|255] "" B\n\n'
        'BA_DEF_ BO_  "E2E_DataID" INT 0 65535;\nBA_ "E2E_DataID" BO_ 5 2609;\n',
        database_format="dbc", strict=False)
    with pytest.raises(DatabaseError, match="Level.*overlaps"):
        CompiledCodec(db, "Probe")
