"""The compiled receive table (runtime/_receive.c) against the read rules written out plainly.

The table is the input half of :meth:`runtime.can_io.CanIO.read`: per frame the E2E check of a
periodic stream, the age check against the read's ``oldest`` stamp and the decode of the watched
signals; per read the timeouts, the error counts, the three flag vectors and the values copied
to the inputs and the feedback. The reference below does the same one message at a time in
Python, from the documented rules, with the protocol's own pieces: :class:`protocol.e2e.E2EChecker`
(``periodic=True``) for the statuses and :meth:`protocol.compiled_codec.CompiledCodec.decode`
for the values. The table gets only the layouts and the CRC register, so both halves of it, the
checker and the decoder, are held to the Python ones here.

Random frame streams (genuine frames, repeats, replays of old frames, frames forged on an old
counter, flipped bits, wrong lengths, counter jumps, silence, frames stamped before ``oldest``)
over the boiler DBC and over a DBC of odd layouts (Motorola, signed, integer-scaled and negative
scales, 3-, 12- and 64-byte frames, 56-, 61- and 64-bit signals) must give the same bits in the
inputs and the feedback, the same flags, the same counters and the same freshness after every
read, exactly: a value is compared by its bits (``float.hex``), sign of zero included. An
integer-scaled signal's value is its exact integer rounded once to a float, as the compiled
codec's integer arithmetic gives it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.compiled_codec import CompiledCodec, SignalLayout
from protocol.crc import H2F_TABLE, XOR_OUT
from protocol.database import load_database
from protocol.e2e import E2EChecker, E2EStatus, data_id_crc, protect_with_prefix
from runtime._receive import ReceiveTable
from runtime.io_map import runtime_io

BOILER = load_database()
RIO = runtime_io(BOILER)

_E2E = ' SG_ E2E_CRC : 0|8@1+ (1,0) [0|255] "" B\n SG_ E2E_Counter : 8|4@1+ (1,0) [0|15] "" B\n'
ODD_DBC = (
    'VERSION "odd layouts 2"\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'
    'BO_ 288 Odd: 8 A\n' + _E2E +
    ' SG_ Flag : 12|1@1+ (1,0) [0|1] "" B\n'
    ' SG_ Trim : 13|3@1- (1,0) [-4|3] "" B\n'
    ' SG_ Tilt : 23|12@0- (0.5,0) [-1024|1023.5] "deg" B\n'
    ' SG_ Notch : 27|4@0+ (-1,0) [-15|0] "" B\n'
    ' SG_ Bias : 32|10@1- (2,-100) [-1124|922] "" B\n'
    ' SG_ Gain : 47|6@0- (-0.5,0) [-15.5|16] "" B\n'
    ' SG_ Drop : 53|9@0+ (-0.25,10) [-117.75|10] "" B\n'
    ' SG_ Spare : 56|5@1+ (1,0) [0|31] "" B\n\n'
    'BO_ 289 Wide: 12 A\n' + _E2E +
    ' SG_ Count : 12|56@1+ (3,-7) [-7|2e+17] "" B\n'
    ' SG_ Small : 68|4@1- (0.25,1) [-1|2.75] "" B\n'
    ' SG_ Unused : 76|4@1+ (1,0) [0|15] "" B\n'
    ' SG_ Angle : 75|20@0- (0.001,0) [-524.288|524.287] "" B\n\n'
    'BO_ 290 Max: 64 A\n' + _E2E +
    ' SG_ Top : 23|64@0- (1e-06,0) [-9000000000000|9000000000000] "" B\n'
    ' SG_ Mid : 100|33@1- (0.5,-0.25) [-2147483648.25|2147483647.25] "" B\n'
    ' SG_ Tally : 160|61@1+ (1,-5) [-5|2300000000000000000] "" B\n'
    ' SG_ Whole : 384|64@1+ (3,-7) [-7|55000000000000000000] "" B\n'
    ' SG_ Last : 448|64@1+ (0.5,0) [0|9000000000000000000] "" B\n\n'
    'BO_ 291 Short: 3 A\n' + _E2E +
    ' SG_ Nib : 12|4@1- (1,0) [-8|7] "" B\n'
    ' SG_ Level : 23|8@0+ (0.125,-200) [-200|-168.125] "" B\n\n'
    'BA_DEF_ BO_  "E2E_DataID" INT 0 65535;\nBA_DEF_DEF_  "E2E_DataID" 0;\n'
    'BA_ "E2E_DataID" BO_ 288 2817;\nBA_ "E2E_DataID" BO_ 289 2818;\n'
    'BA_ "E2E_DataID" BO_ 290 2819;\nBA_ "E2E_DataID" BO_ 291 2820;\n'
)
ODD = cantools.database.load_string(ODD_DBC, database_format="dbc", strict=True)
ODD_CODECS = tuple(CompiledCodec(ODD, m.name) for m in ODD.messages)

FOREIGN_ID = 0x7FF  # an input message in neither DBC
PERIOD = 0.125  # s between reads
MAX_AGE = 3 * PERIOD  # a read's oldest stamp, when it has one: now - MAX_AGE
T0 = 1_700_000_000.0  # the first read's time, a wall clock's (so stamps are not small numbers)
SENTINEL = -12345.0  # what a feedback entry without a row holds before and after every read
_OK, _STALE, _EARLY, _TIMEOUT = E2EStatus.OK, E2EStatus.STALE, E2EStatus.EARLY, E2EStatus.TIMEOUT


# --- what the table is built from ----------------------------------------------------------


class Watched:
    """One input message: its codec, its watched signals as (position in the codec's values,
    receive-table row), and its E2E parameters."""

    def __init__(self, codec: CompiledCodec, slots: tuple[tuple[int, int], ...], max_delta_counter: int,
                 timeout_cycles: int):
        self.codec, self.slots = codec, slots
        self.max_delta_counter, self.timeout_cycles = max_delta_counter, timeout_cycles

    def __repr__(self) -> str:
        return (f"Watched({self.codec.name}, slots={self.slots}, max_delta_counter={self.max_delta_counter}, "
                f"timeout_cycles={self.timeout_cycles})")


@dataclass(frozen=True)
class Setup:
    """A receive table: its messages, its rows (inputs 0..p-1) and the row of each feedback entry."""

    messages: tuple[Watched, ...]
    rows: int
    p: int
    fb_rows: tuple[int, ...]


def field(layout: SignalLayout, row: int) -> tuple:
    """A field of the table's message tuple, from the compiled codec's layout of the signal."""
    return (row, layout.shift, layout.mask.bit_length(), layout.sign_bit != 0, layout.little_endian,
            layout.integral, layout.scale, layout.offset)  # ints where integer-scaled, as CanIO gives them


def table_messages(setup: Setup) -> tuple:
    return tuple((m.codec.frame_id, m.codec.length, data_id_crc(m.codec.data_id) ^ XOR_OUT,
                  m.max_delta_counter, m.timeout_cycles,
                  tuple(field(m.codec.layouts[position], row) for position, row in m.slots))
                 for m in setup.messages)


def flag_arrays(rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Not zeros: the first read writes every row's flags.
    return np.ones(rows, dtype=bool), np.ones(rows, dtype=bool), np.ones(rows, dtype=bool)


def make_table(setup: Setup) -> tuple[ReceiveTable, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    flags = flag_arrays(setup.rows)
    return ReceiveTable(table_messages(setup), setup.rows, setup.p, setup.fb_rows, H2F_TABLE, *flags), flags


def boiler_setup(max_delta_counter: int = 1, timeout_cycles: int = 3, fb_rows: tuple[int, ...] | None = None,
                 e2e: dict[str, tuple[int, int]] | None = None) -> Setup:
    """The boiler's inputs then its feedback, in CanIO's receive-table order."""
    p = len(RIO.inputs)
    watched = list(RIO.inputs) + [f for f in RIO.feedback if f is not None]
    slots: dict[str, list[tuple[int, int]]] = {}
    for row, signal in enumerate(watched):
        message, name = signal.split(".", 1)
        slots.setdefault(message, []).append((CompiledCodec(BOILER, message).signal_names.index(name), row))
    e2e = e2e or {}
    messages = tuple(Watched(CompiledCodec(BOILER, message), tuple(s),
                             *e2e.get(message, (max_delta_counter, timeout_cycles)))
                     for message, s in slots.items())
    return Setup(messages, len(watched), p, tuple(range(p, len(watched))) if fb_rows is None else fb_rows)


# --- the reference -------------------------------------------------------------------------


class Entry:
    """One input message's state in a read."""

    def __init__(self, watched: Watched):
        self.checker = E2EChecker(watched.codec.data_id, watched.codec.length, watched.max_delta_counter,
                                  watched.timeout_cycles, periodic=True)
        self.decode = watched.codec.decode
        self.slots = watched.slots
        self.values: tuple | None = None
        self.held: tuple | None = None
        self.stamp = -math.inf
        self.held_stamp = -math.inf
        self.seen = -1
        self.fresh_read = -1
        self.errors = 0


class Reference:
    """The read rules, message by message."""

    def __init__(self, setup: Setup):
        self.entries = {m.codec.frame_id: Entry(m) for m in setup.messages}
        self.p, self.fb_rows = setup.p, setup.fb_rows
        self.latest: list[float] = [0.0] * setup.rows
        self.valid = [False] * setup.rows
        self.integrity_now = [False] * setup.rows
        self.timeout_now = [False] * setup.rows
        self.y = [0.0] * setup.p
        self.fb = [SENTINEL] * len(setup.fb_rows)
        self.cycle = 0
        self.oldest = -math.inf
        self.timeouts = self.integrity = self.aged = 0

    def begin(self, oldest: float) -> None:
        self.oldest = oldest

    def take(self, frame_id: int, data: bytes, timestamp: float) -> bool:
        entry = self.entries.get(frame_id)
        if entry is None:
            return False
        if entry.seen != self.cycle:
            entry.seen = self.cycle
            entry.held = entry.values
            entry.held_stamp = entry.stamp
            entry.errors = 0
        status = entry.checker.check(bytes(data))
        if status is _OK:
            if timestamp < self.oldest:
                self.aged += 1
            else:
                entry.values = entry.decode(bytes(data))
                entry.stamp = timestamp
                entry.fresh_read = self.cycle
        elif status is _STALE:
            entry.values = entry.held
            entry.stamp = entry.held_stamp
            entry.fresh_read = -1
            entry.errors += 1
        elif status is not _EARLY:
            entry.errors += 1
        return True

    def close(self) -> None:
        for entry in self.entries.values():
            status = entry.checker.end_cycle()
            errors = entry.errors if entry.seen == self.cycle else 0
            too_old = entry.stamp < self.oldest
            timed_out = entry.values is None or status is _TIMEOUT or too_old
            if status is _TIMEOUT or (too_old and entry.values is not None):
                self.timeouts += 1
            self.integrity += errors
            for position, row in entry.slots:
                self.timeout_now[row] = timed_out
                self.integrity_now[row] = errors > 0
                self.valid[row] = not timed_out
                if not timed_out:
                    self.latest[row] = float(entry.values[position])  # an int exactly, rounded once
        self.cycle += 1
        self.y = self.latest[: self.p]
        for j, row in enumerate(self.fb_rows):
            if row >= 0:
                self.fb[j] = self.latest[row]

    def all_fresh(self) -> bool:
        return all(e.fresh_read == self.cycle for e in self.entries.values())

    def counts(self) -> tuple[int, int, int]:
        return self.timeouts, self.integrity, self.aged


def bits(values) -> list[str]:
    return [float(v).hex() for v in values]


def assert_same_read(table: ReceiveTable, flags, y: np.ndarray, fb: np.ndarray, ref: Reference) -> None:
    valid, integrity_now, timeout_now = flags
    assert bits(y.tolist()) == bits(ref.y)
    assert bits(fb.tolist()) == bits(ref.fb)
    assert valid.tolist() == ref.valid
    assert integrity_now.tolist() == ref.integrity_now
    assert timeout_now.tolist() == ref.timeout_now
    assert table.counts() == ref.counts()
    assert table.all_fresh() is ref.all_fresh()


# --- random streams ------------------------------------------------------------------------


def raw_range(layout: SignalLayout) -> tuple[int, int]:
    """The raw values whose physical value lies in the signal's DBC range."""
    ends = sorted((Fraction(end) - Fraction(layout.offset)) / Fraction(layout.scale)
                  for end in (layout.minimum, layout.maximum))
    return math.ceil(ends[0]), math.floor(ends[1])


def physical(layout: SignalLayout, raw: int) -> float:
    if layout.integral:
        return raw * layout.scale + layout.offset  # an int, as the codec takes it
    return min(max(raw * layout.scale + layout.offset, layout.minimum), layout.maximum)


def signal_values(layout: SignalLayout) -> st.SearchStrategy[float]:
    """Mostly at or next to the range ends, where a wrong sign or shift shows."""
    low, high = raw_range(layout)
    ends = sorted({low, high, min(low + 1, high), max(high - 1, low), (low + high) // 2})
    return st.one_of(st.sampled_from(ends), st.integers(low, high)).map(lambda raw: physical(layout, raw))


def message_values(codec: CompiledCodec) -> st.SearchStrategy[tuple]:
    return st.tuples(*(signal_values(layout) for layout in codec.layouts))


def steady_values(codec: CompiledCodec, cycle: int) -> tuple:
    """A genuine sender's values in a read: each signal walks through its ends and middle."""
    values = []
    for k, layout in enumerate(codec.layouts):
        low, high = raw_range(layout)
        raw = (low, high, min(low + 1, high), max(high - 1, low), (low + high) // 2)[(cycle + k) % 5]
        values.append(physical(layout, raw))
    return tuple(values)


# What a node puts on the bus for its message: "next" is the genuine next frame, the rest are
# what goes wrong. The first kinds are the ones a shrunk example falls back to.
KINDS = ("next", "repeat", "replay", "forge", "flip", "length", "jump", "garbage", "quiet", "foreign")
AGES = ("now", "now", "now", "previous", "edge", "below", "ancient")
ODD_AGES = AGES + ("nan", "inf", "-inf")
OLDEST = ("none", "age")
ODD_OLDEST = OLDEST + ("inf",)


class Frame(NamedTuple):
    """One frame event: for message ``message`` (an index into the setup), of ``kind``; ``arg``:
    the counter offset (forge), the step (jump), the bit (flip), how far back (replay), the
    length change (length), the cycles of silence (quiet), the data length (foreign);
    ``values``: the frame's values, or its payload (garbage); stamped per ``age``; handed to the
    table as a bytearray that is overwritten right after (``scribbled``) or as bytes."""

    message: int
    kind: str
    arg: int
    age: str
    values: tuple | bytes | None
    scribbled: bool


class Read(NamedTuple):
    """One read: its oldest stamp (none, now - MAX_AGE, or +inf), whether every message sends
    its genuine frame (``steady``, inserted before frame ``steady_at`` of ``frames``), and the
    other frames in order."""

    oldest: str
    steady: bool
    steady_at: int
    frames: list[Frame]


@st.composite
def frames(draw, setup: Setup, ages: tuple[str, ...]) -> Frame:
    k = draw(st.integers(0, len(setup.messages) - 1))
    codec = setup.messages[k].codec
    kind = draw(st.sampled_from(KINDS))
    arg = {"replay": st.integers(0, 15),
           "forge": st.one_of(st.sampled_from((0, 1, 2)), st.integers(0, 15)),  # mostly STALE, OK or EARLY
           "flip": st.integers(0, 8 * codec.length - 1), "length": st.integers(0, 2), "jump": st.integers(2, 15),
           "quiet": st.integers(1, 4), "foreign": st.integers(0, 8)}.get(kind, st.just(0))
    if kind in ("next", "forge", "flip", "length", "jump"):
        values = draw(message_values(codec))
    elif kind == "garbage":
        values = draw(st.binary(min_size=codec.length, max_size=codec.length))
    else:
        values = None
    return Frame(k, kind, draw(arg), draw(st.sampled_from(ages)), values, draw(st.booleans()))


@st.composite
def reads(draw, setup: Setup, ages: tuple[str, ...], oldest: tuple[str, ...]) -> Read:
    return Read(draw(st.sampled_from(oldest)), draw(st.booleans()), draw(st.integers(0, 6)),
                draw(st.lists(frames(setup, ages), max_size=6)))


class Sender:
    """One message's node: its alive counter and the frames it sent."""

    def __init__(self, codec: CompiledCodec):
        self.codec = codec
        self.prefix = data_id_crc(codec.data_id)
        self.counter = 0
        self.sent: list[bytes] = []
        self.quiet = 0  # reads left in which it sends nothing

    def genuine(self, values: tuple, step: int = 1) -> bytes:
        self.counter = (self.counter + step) & 0xF
        self.sent.append(self.codec.encode(values, self.counter))
        return self.sent[-1]

    def frame(self, f: Frame) -> tuple[int, bytes] | None:
        """(frame ID, data) of the frame event, or None when it puts nothing on the bus."""
        fid = self.codec.frame_id
        if f.kind == "foreign":
            return FOREIGN_ID, bytes(range(f.arg))
        if f.kind == "quiet":
            self.quiet = f.arg
            return None
        if self.quiet:
            return None
        if f.kind == "next":
            return fid, self.genuine(f.values)
        if f.kind in ("repeat", "replay"):
            back = 0 if f.kind == "repeat" else f.arg
            return (fid, self.sent[-1 - back % len(self.sent)]) if self.sent else None
        if f.kind == "forge":  # other values on any counter near the sender's: not sent by it
            return fid, self.codec.encode(f.values, self.counter + f.arg)
        if f.kind == "flip":  # the genuine frame, corrupted on the way
            frame = bytearray(self.genuine(f.values))
            frame[f.arg // 8] ^= 1 << (f.arg % 8)
            return fid, bytes(frame)
        if f.kind == "length":
            frame = self.genuine(f.values)
            return fid, (frame[:-1], frame + b"\x00", b"")[f.arg]
        if f.kind == "jump":  # frames lost on the way
            return fid, self.genuine(f.values, step=f.arg)
        assert f.kind == "garbage"  # any bits in its signals, genuinely protected
        self.counter = (self.counter + 1) & 0xF
        self.sent.append(protect_with_prefix(f.values, self.prefix, self.counter))
        return fid, self.sent[-1]


def stamp(age: str, now: float, oldest: float) -> float:
    return {"now": now - 0.001, "previous": now - PERIOD, "edge": oldest,
            "below": math.nextafter(oldest, -math.inf), "ancient": now - 1000.0,
            "nan": math.nan, "inf": math.inf, "-inf": -math.inf}[age]


def run_stream(setup: Setup, stream: list[Read]) -> None:
    """Feeds the table and the reference the same frames and compares them after each frame
    (freshness) and each read (everything)."""
    table, flags = make_table(setup)
    ref = Reference(setup)
    y = np.full(setup.p, np.nan)
    fb = np.full(len(setup.fb_rows), SENTINEL)
    senders = [Sender(m.codec) for m in setup.messages]
    for cycle, read in enumerate(stream):
        now = T0 + cycle * PERIOD
        oldest = {"none": -math.inf, "age": now - MAX_AGE, "inf": math.inf}[read.oldest]
        events = list(read.frames)
        if read.steady:
            steady = [Frame(k, "next", 0, "now", steady_values(m.codec, cycle), False)
                      for k, m in enumerate(setup.messages)]
            at = read.steady_at % (len(events) + 1)
            events[at:at] = steady
        table.begin(oldest)
        ref.begin(oldest)
        for event in events:
            wire = senders[event.message].frame(event)
            if wire is None:
                continue
            frame_id, data = wire
            timestamp = stamp(event.age, now, oldest)
            handed = bytearray(data) if event.scribbled else data
            took = table.take(frame_id, handed, timestamp)
            if event.scribbled:
                handed[:] = bytes(len(handed))  # the caller reuses its buffer
            assert took is ref.take(frame_id, data, timestamp)
            assert table.all_fresh() is ref.all_fresh()
        table.close(y, fb)
        ref.close()
        assert_same_read(table, flags, y, fb, ref)
        for sender in senders:
            sender.quiet = max(sender.quiet - 1, 0)


@st.composite
def boiler_setups(draw) -> Setup:
    """The boiler's receive table, each message with its own E2E parameters."""
    e2e = {name: (draw(st.integers(1, 3)), draw(st.integers(1, 3)))
           for name in ("BoilerSensors", "BoilerActuatorFeedback")}
    return boiler_setup(e2e=e2e)


@st.composite
def odd_setups(draw) -> Setup:
    """Some of the odd messages, some of their signals watched, rows in any order, inputs the
    first ``p`` rows and the rest feedback, with feedback entries that have no row among them."""
    codecs = draw(st.lists(st.sampled_from(ODD_CODECS), min_size=1, max_size=len(ODD_CODECS),
                           unique_by=lambda c: c.frame_id))
    chosen = [(c, draw(st.lists(st.sampled_from(range(len(c.layouts))), min_size=1, unique=True))) for c in codecs]
    total = sum(len(positions) for _, positions in chosen)
    rows = iter(draw(st.permutations(range(total))))
    messages = tuple(Watched(c, tuple((position, next(rows)) for position in positions),
                             draw(st.integers(1, 3)), draw(st.integers(1, 3)))
                     for c, positions in chosen)
    p = draw(st.integers(0, total))
    fb_rows = list(draw(st.permutations(range(p, total))))
    for _ in range(draw(st.integers(0, 2))):
        fb_rows.insert(draw(st.integers(0, len(fb_rows))), -1)
    return Setup(messages, total, p, tuple(fb_rows))


STREAMS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                            HealthCheck.data_too_large])


@STREAMS
@given(data=st.data())
def test_the_boiler_table_follows_the_read_rules_exactly_on_hostile_streams(data):
    setup = data.draw(boiler_setups(), label="setup")
    stream = data.draw(st.lists(reads(setup, AGES, OLDEST), min_size=1, max_size=30), label="stream")
    run_stream(setup, stream)


@STREAMS
@given(data=st.data())
def test_odd_layouts_decode_and_flag_exactly_as_the_compiled_codec_and_the_checker_say(data):
    setup = data.draw(odd_setups(), label="setup")
    stream = data.draw(st.lists(reads(setup, AGES, OLDEST), min_size=1, max_size=25), label="stream")
    run_stream(setup, stream)


@settings(STREAMS, max_examples=60)
@given(data=st.data())
def test_stamps_that_are_not_numbers_or_infinite_follow_the_comparisons_as_written(data):
    # A NaN stamp is never before oldest, so it is used and never grows too old; an infinite
    # oldest ages every frame.
    setup = data.draw(st.one_of(boiler_setups(), odd_setups()), label="setup")
    stream = data.draw(st.lists(reads(setup, ODD_AGES, ODD_OLDEST), min_size=1, max_size=20), label="stream")
    run_stream(setup, stream)


# --- single behaviours ----------------------------------------------------------------------

SENSORS = CompiledCodec(BOILER, "BoilerSensors")
FEEDBACK = CompiledCodec(BOILER, "BoilerActuatorFeedback")
LEVEL_AT = (1.0, 6.306, 500.0, 438.75)
LEVEL_LOW = (0.2, 4.5, 300.0, 100.25)
POSITIONS = (80.0, 0.75, 2.5)


class Bench:
    """The boiler's table with its flag vectors and output vectors, and a node per message."""

    def __init__(self, setup: Setup | None = None):
        self.setup = setup or boiler_setup()
        self.table, (self.valid, self.integrity_now, self.timeout_now) = make_table(self.setup)
        self.y = np.full(self.setup.p, np.nan)
        self.fb = np.full(len(self.setup.fb_rows), SENTINEL)
        self.counter = {SENSORS.frame_id: 0, FEEDBACK.frame_id: 0}

    def frame(self, codec: CompiledCodec, values: tuple, step: int = 1) -> bytes:
        self.counter[codec.frame_id] += step
        return codec.encode(values, self.counter[codec.frame_id])

    def read(self, frames: list[tuple[CompiledCodec | int, bytes | bytearray, float]], oldest: float = -math.inf):
        self.table.begin(oldest)
        for codec, data, timestamp in frames:
            frame_id = codec if isinstance(codec, int) else codec.frame_id
            assert self.table.take(frame_id, data, timestamp) is True
        self.table.close(self.y, self.fb)


def test_genuine_frames_put_their_decoded_values_in_the_inputs_and_the_feedback():
    bench = Bench()
    bench.table.begin(-math.inf)
    sensors, feedback = bench.frame(SENSORS, LEVEL_AT), bench.frame(FEEDBACK, POSITIONS)
    assert bench.table.take(SENSORS.frame_id, sensors, 1.0) is True
    assert bench.table.all_fresh() is False  # the feedback has not come yet
    assert bench.table.take(FEEDBACK.frame_id, feedback, 1.0) is True
    assert bench.table.all_fresh() is True
    bench.table.close(bench.y, bench.fb)
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(sensors))
    assert bits(bench.fb.tolist()) == bits(FEEDBACK.decode(feedback))
    assert bench.valid.all() and not bench.integrity_now.any() and not bench.timeout_now.any()
    assert bench.table.counts() == (0, 0, 0)
    assert bench.table.all_fresh() is False  # a new read has begun to count


def test_a_message_that_never_came_is_invalid_and_leaves_its_rows_at_zero():
    bench = Bench()
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_AT), 1.0)])
    assert bench.valid.tolist() == [True] * 4 + [False] * 3
    assert bench.timeout_now.tolist() == [False] * 4 + [True] * 3
    assert bench.fb.tolist() == [0.0, 0.0, 0.0]
    assert bench.table.counts() == (0, 0, 0)  # no TIMEOUT before timeout_cycles reads


def test_a_frame_of_no_input_message_is_refused_and_changes_nothing():
    plain, probed = Bench(), Bench()
    for cycle in range(3):
        frames = [(SENSORS, plain.frame(SENSORS, LEVEL_AT), float(cycle))]
        probed.frame(SENSORS, LEVEL_AT)
        for bench in (plain, probed):
            bench.table.begin(-math.inf)
            if bench is probed:  # the actuator frame, the RuntimeCommand frame, a heartbeat
                for frame_id in (0x200, 0x310, 0x701, FOREIGN_ID):
                    assert bench.table.take(frame_id, b"\x00" * 8, float(cycle)) is False
            for codec, data, timestamp in frames:
                bench.table.take(codec.frame_id, data, timestamp)
                if bench is probed:
                    assert bench.table.take(FOREIGN_ID, data, timestamp) is False
            assert bench.table.all_fresh() is False
            bench.table.close(bench.y, bench.fb)
        assert bits(probed.y.tolist()) == bits(plain.y.tolist())
        assert bits(probed.fb.tolist()) == bits(plain.fb.tolist())
        for a, b in ((probed.valid, plain.valid), (probed.integrity_now, plain.integrity_now),
                     (probed.timeout_now, plain.timeout_now)):
            assert a.tolist() == b.tolist()
        assert probed.table.counts() == plain.table.counts()


def test_frame_ids_of_any_integer_type_find_their_message_and_other_ids_are_no_input():
    bench = Bench()
    bench.table.begin(-math.inf)
    assert bench.table.take(np.uint32(SENSORS.frame_id), bench.frame(SENSORS, LEVEL_AT), 1.0) is True
    for frame_id in (float(SENSORS.frame_id), -1, 2**40, None, "0x100"):
        assert bench.table.take(frame_id, bench.frame(SENSORS, LEVEL_AT), 1.0) is False
    bench.table.close(bench.y, bench.fb)
    assert bench.table.counts() == (0, 0, 0) and bench.valid[:4].all()


def test_a_payload_that_is_no_bytes_is_a_bad_frame_of_its_message():
    bench = Bench()
    bench.read([(SENSORS, list(bench.frame(SENSORS, LEVEL_AT)), 1.0)])
    assert bench.integrity_now[:4].all() and not bench.valid[:4].any()
    assert bench.table.counts() == (0, 1, 0) and bench.table.integrity == 1


def test_an_integer_scale_beyond_the_doubles_decodes_exactly():
    scale = 2**53 + 1  # no float holds it
    messages = ((0x123, 8, data_id_crc(0x77) ^ XOR_OUT, 1, 3, ((0, 12, 4, False, True, True, scale, 0),)),)
    table = ReceiveTable(messages, 1, 1, (), H2F_TABLE, *flag_arrays(1))
    y = np.zeros(1)
    table.begin(-math.inf)
    frame = protect_with_prefix(bytes([0, 3 << 4]) + bytes(6), data_id_crc(0x77), 1)  # raw 3 at bit 12
    assert table.take(0x123, frame, 1.0) is True
    table.close(y, np.zeros(0))
    assert y[0] == float(3 * scale) != 3 * float(scale)


def test_initialising_a_table_again_starts_it_afresh():
    bench = Bench()
    bench.read([(SENSORS, b"\x00" * 3, 1.0)])
    assert bench.table.counts() == (0, 1, 0)
    bench.table.__init__(table_messages(bench.setup), bench.setup.rows, bench.setup.p, bench.setup.fb_rows,
                         H2F_TABLE, bench.valid, bench.integrity_now, bench.timeout_now)
    assert bench.table.counts() == (0, 0, 0)
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_AT), 2.0)])
    assert bench.valid[:4].all() and bench.table.counts() == (0, 0, 0)


def test_a_frame_stamped_before_oldest_is_checked_but_not_used():
    bench = Bench()
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_AT), 1.0)])
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_LOW), 9.0)], oldest=10.0)
    assert bench.table.counts()[2] == 1  # aged
    assert not bench.valid[:4].any()  # the value held from 1.0 is too old at 10.0
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(SENSORS.encode(LEVEL_AT, 1)))
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_LOW), 10.5)], oldest=10.25)
    assert bench.valid[:4].all() and not bench.integrity_now[:4].any()  # the counter followed
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(SENSORS.encode(LEVEL_LOW, 3)))


def test_a_frame_stamped_exactly_at_oldest_is_fresh():
    bench = Bench()
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_AT), 10.0)], oldest=10.0)
    assert bench.valid[:4].all()
    assert bench.table.counts() == (0, 0, 0)


def test_a_stale_frame_withdraws_the_value_taken_earlier_in_the_read():
    bench = Bench()
    first = bench.frame(SENSORS, LEVEL_AT)
    bench.read([(SENSORS, first, 1.0)])
    genuine = bench.frame(SENSORS, LEVEL_LOW)
    forged = SENSORS.encode((1.5, 7.0, 400.0, 10.0), bench.counter[SENSORS.frame_id])  # the same counter
    bench.table.begin(-math.inf)
    bench.table.take(SENSORS.frame_id, genuine, 2.0)
    bench.table.take(SENSORS.frame_id, forged, 2.0)
    bench.table.take(FEEDBACK.frame_id, bench.frame(FEEDBACK, POSITIONS), 2.0)
    assert bench.table.all_fresh() is False
    bench.table.close(bench.y, bench.fb)
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(first))  # neither frame of the read
    assert bench.valid[:4].all() and bench.integrity_now[:4].all()
    assert bench.table.counts() == (0, 1, 0)


def test_silence_for_timeout_cycles_is_a_timeout_and_the_inputs_keep_their_last_value():
    bench = Bench(boiler_setup(timeout_cycles=2))
    first = bench.frame(SENSORS, LEVEL_AT)
    bench.read([(SENSORS, first, 1.0), (FEEDBACK, bench.frame(FEEDBACK, POSITIONS), 1.0)])
    bench.read([(FEEDBACK, bench.frame(FEEDBACK, POSITIONS), 2.0)])
    assert bench.valid.all()
    bench.read([(FEEDBACK, bench.frame(FEEDBACK, POSITIONS), 3.0)])
    assert bench.valid.tolist() == [False] * 4 + [True] * 3
    assert bench.timeout_now.tolist() == [True] * 4 + [False] * 3
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(first))
    assert bench.table.counts() == (1, 0, 0)
    # After the TIMEOUT any counter resynchronises.
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_LOW, step=7), 4.0),
                (FEEDBACK, bench.frame(FEEDBACK, POSITIONS), 4.0)])
    assert bench.valid.all() and not bench.integrity_now.any()


def test_a_burst_that_piled_up_costs_no_error_and_gives_no_value():
    bench = Bench()
    first = bench.frame(SENSORS, LEVEL_AT)
    bench.read([(SENSORS, first, 1.0)])
    burst = [(SENSORS, bench.frame(SENSORS, values), 2.0) for values in (LEVEL_LOW, LEVEL_AT, LEVEL_LOW)]
    bench.read(burst)  # OK, then two EARLY: the first of the burst is the read's value
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(burst[0][1]))
    assert bench.table.counts() == (0, 0, 0) and not bench.integrity_now.any()


def test_feedback_entries_without_a_row_are_left_as_they_are():
    bench = Bench(boiler_setup(fb_rows=(4, -1, 6)))
    feedback = bench.frame(FEEDBACK, POSITIONS)
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_AT), 1.0), (FEEDBACK, feedback, 1.0)])
    decoded = FEEDBACK.decode(feedback)
    assert bits(bench.fb.tolist()) == bits((decoded[0], SENTINEL, decoded[2]))
    assert bench.valid[5]  # its row is still watched


def test_the_table_keeps_its_own_copy_of_the_frame_it_compares_repeats_with():
    bench = Bench()
    bench.read([(SENSORS, bench.frame(SENSORS, LEVEL_AT), 1.0)])
    frame = bench.frame(SENSORS, LEVEL_LOW)
    buffer = bytearray(frame)
    bench.table.begin(-math.inf)
    bench.table.take(SENSORS.frame_id, buffer, 2.0)
    buffer[:] = bytes(len(buffer))  # the caller reuses its buffer for the next frame
    bench.table.take(SENSORS.frame_id, frame, 2.0)  # the same frame again: REPEATED, not STALE
    bench.table.close(bench.y, bench.fb)
    assert bits(bench.y.tolist()) == bits(SENSORS.decode(frame))
    assert bench.table.counts() == (0, 1, 0)


# --- refusals -------------------------------------------------------------------------------


def _arguments() -> dict:
    setup = boiler_setup()
    valid, integrity_now, timeout_now = flag_arrays(setup.rows)
    return {"messages": table_messages(setup), "rows": setup.rows, "p": setup.p, "fb_rows": setup.fb_rows,
            "crc_table": H2F_TABLE, "valid": valid, "integrity_now": integrity_now, "timeout_now": timeout_now}


def _with_field(arguments: dict, message: int, index: int, **changes) -> dict:
    names = ("row", "shift", "bits", "signed", "little_endian", "integral", "scale", "offset")
    messages = [list(m) for m in arguments["messages"]]
    fields = list(messages[message][5])
    values = dict(zip(names, fields[index]))
    values.update(changes)
    fields[index] = tuple(values[n] for n in names)
    messages[message][5] = tuple(fields)
    return dict(arguments, messages=tuple(tuple(m) for m in messages))


def _with_length(arguments: dict, message: int, length: int) -> dict:
    messages = [list(m) for m in arguments["messages"]]
    messages[message][1] = length
    return dict(arguments, messages=tuple(tuple(m) for m in messages))


REFUSED = {
    "row past the rows": (lambda a: _with_field(a, 0, 0, row=a["rows"]), "row"),
    "negative row": (lambda a: _with_field(a, 0, 1, row=-1), "row"),
    "a row twice": (lambda a: _with_field(a, 1, 0, row=0), "row"),
    "signal beyond the frame": (lambda a: _with_field(a, 0, 3, shift=64 - 12 + 1), "shift|bits"),
    "signal past a 64-byte frame": (lambda a: _with_field(_with_length(a, 0, 64), 0, 3, shift=512 - 11), "shift|bits"),
    "a shift that would overflow the fit check": (lambda a: _with_field(a, 0, 3, shift=2**31 - 1), "shift|bits"),
    "frame longer than 64 bytes": (lambda a: _with_length(a, 0, 65), "length"),
    "valid of the wrong length": (lambda a: dict(a, valid=np.zeros(a["rows"] + 1, dtype=bool)), "valid"),
    "integrity_now of the wrong length": (lambda a: dict(a, integrity_now=np.zeros(a["rows"] - 1, dtype=bool)),
                                          "integrity_now"),
    "timeout_now of the wrong dtype": (lambda a: dict(a, timeout_now=np.zeros(a["rows"], dtype=np.uint8)),
                                       "timeout_now"),
    "valid of the wrong dtype": (lambda a: dict(a, valid=np.zeros(a["rows"], dtype=np.float64)), "valid"),
    "valid as a list": (lambda a: dict(a, valid=[False] * a["rows"]), "valid"),
}


@pytest.mark.parametrize("change", REFUSED.values(), ids=REFUSED.keys())
def test_the_table_refuses_what_it_cannot_hold_naming_it(change):
    arguments = _arguments()
    ReceiveTable(**arguments)  # the unchanged arguments are fine
    make, name = change
    with pytest.raises((ValueError, TypeError), match=name):
        ReceiveTable(*make(arguments).values())


def _frozen(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


NOT_WRITABLE = {"read-only": lambda rows: _frozen(np.zeros(rows, dtype=bool)),
                "strided": lambda rows: np.zeros(2 * rows, dtype=bool)[::2]}


@pytest.mark.parametrize("flag", ["valid", "integrity_now", "timeout_now"])
@pytest.mark.parametrize("kind", NOT_WRITABLE.keys())
def test_the_table_refuses_flag_vectors_it_cannot_write_in_place(flag, kind):
    arguments = _arguments()
    ReceiveTable(**arguments)  # the unchanged arguments are fine
    with pytest.raises((ValueError, TypeError, BufferError), match=flag):
        ReceiveTable(*dict(arguments, **{flag: NOT_WRITABLE[kind](arguments["rows"])}).values())


WRONG_VECTORS = {
    "y too short": lambda p, m: (np.zeros(p - 1), np.zeros(m)),
    "y too long": lambda p, m: (np.zeros(p + 1), np.zeros(m)),
    "y of float32": lambda p, m: (np.zeros(p, dtype=np.float32), np.zeros(m)),
    "y as a list": lambda p, m: ([0.0] * p, np.zeros(m)),
    "fb too short": lambda p, m: (np.zeros(p), np.zeros(m - 1)),
    "fb too long": lambda p, m: (np.zeros(p), np.zeros(m + 1)),
    "fb of int64": lambda p, m: (np.zeros(p), np.zeros(m, dtype=np.int64)),
    "y read-only": lambda p, m: (_frozen(np.zeros(p)), np.zeros(m)),
    "fb over immutable bytes": lambda p, m: (np.zeros(p), np.frombuffer(bytes(8 * m), dtype=np.float64)),
}


@pytest.mark.parametrize("vectors", WRONG_VECTORS.values(), ids=WRONG_VECTORS.keys())
def test_close_refuses_output_vectors_of_the_wrong_kind(vectors):
    bench = Bench()
    bench.table.begin(-math.inf)
    bench.table.take(SENSORS.frame_id, bench.frame(SENSORS, LEVEL_AT), 1.0)
    with pytest.raises((ValueError, TypeError), match=r"\b(y|fb)\b"):
        bench.table.close(*vectors(bench.setup.p, len(bench.setup.fb_rows)))
