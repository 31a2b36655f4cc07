"""The runtime's whole cycle, 3 to 1000 loops, against a hand-written minimal loop in the same run.

Run ``python -m bench.cycle [--quick] [--cycles N] [--repeat R]``.

One cycle is what :class:`runtime.executor.Executor` does between two deadlines, built from the
same public classes :mod:`runtime.runtime` builds it from: :meth:`runtime.can_io.CanIO.read`
(drain the bus, E2E check, decode), :meth:`runtime.supervisor.Supervisor.update` (detection,
modes, every controller, limits), :meth:`runtime.can_io.CanIO.write` (actuator frames, status,
heartbeat). Only the cycle log's row is left out (it is the executor's bookkeeping, not the
loop's). The plant's side is outside the timed span: before each cycle a second bus on the same
in-process channel (:mod:`runtime.inproc_bus`, the main job's bus) sends that cycle's sensor and feedback frames (encoded before the
run, 16 cycles of them, so the E2E counters advance as a plant's would), and after it the
runtime's frames are drained.

Sizes: the boiler (its DBC, ``examples/boiler_pi.json``: 3 loops), and synthetic plants of 30,
100, 300 and 1000 loops (a DBC generated here: three 16-bit signals per frame, a sensor, a
feedback and an actuator frame per three loops; block-diagonal PI files of at most 100 loops
each, so 1000 loops are 10 files). The measurements sit a few quanta around the setpoints in a
pattern that sums to zero over its 16 cycles, so the integrators stay put and the feedback the
plant reports stays within the mismatch tolerance of the commands.

The baseline, :class:`MinimalLoop`, is the same job written by hand for exactly these frames:
receive, check length, CRC and alive counter, unpack the raw values, scale, one PI per loop in
Python floats (rate and range limits, the actuator grid, Hanus anti-windup), pack, protect, send
on the same kind of bus. No supervision: no fault detection, no modes, no status frame.

Printed per size: the median cycle of each (best of the passes), the ratio, the runtime's
phases (CanIO.read, Supervisor.update, CanIO.write: medians of its best pass, so they need not
add up to the median cycle exactly), and the growth ratio
``cycle(1000) / cycle(100)`` (10 for a cycle linear in loops). Targets: the runtime within 2x the
minimal loop at every size, the boiler cycle under 50 us, growth at most 11, and 1000 loops at
100 Hz on one core (the 1000-loop cycle under 10 ms).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
import statistics
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
from cantools.database.can import Bus, Database, Message, Signal
from cantools.database.can.formats.dbc import DbcAttribute, DbcSpecifics
from cantools.database.conversion import LinearConversion

from bench.machine import command_line, header_lines, timing_args, warm_up
from protocol.codec import MessageCodec
from protocol.coefficients import CoefficientSet, load_coefficients, parse_coefficients, seal
from protocol.database import (E2E_COUNTER_SIGNAL, E2E_CRC_SIGNAL, E2E_DATA_ID_ATTRIBUTE, E2E_SIGNALS,
                               FEEDBACK_ATTRIBUTE, load_database)
from protocol.e2e import COUNTER_MASK, crc8_h2f_update, data_id_crc
from runtime.can_io import CanIO
from runtime.config import SupervisorConfig
from runtime.inproc_bus import InProcNetwork
from runtime.io_map import RuntimeIo, runtime_io
from runtime.supervisor import Supervisor

SIZES = (3, 30, 100, 300, 1000)
LOOPS_PER_FILE = 100
SIGNALS_PER_FRAME = 3
SIGNAL_BITS = 16
FIRST_SIGNAL_BIT = 12  # after the CRC byte and the counter nibble
PATTERN_CYCLES = 16  # one E2E counter period
# Frame IDs of the synthetic plant's frames, clear of the runtime's own (0x080, 0x300-0x312, 0x70x).
SENSOR_BASE, FEEDBACK_BASE, ACTUATOR_BASE = 0x100, 0x320, 0x480
DATA_ID_BASE = 0x1000
RUNTIME_MESSAGES = ("Sync", "RuntimeStatus", "RuntimeCommand", "CommandAck", "RuntimeCommandAuth",
                    "Heartbeat_Plant", "Heartbeat_Runtime")
# Synthetic signals: 0..100 % with the generated DBCs' headroom (protocol.plant_dbc), so a value
# at the setpoint is far from the range ends the detector treats as implausible.
SPAN, HEADROOM = 100.0, 4096
SCALE = SPAN / ((1 << SIGNAL_BITS) - 1 - 2 * HEADROOM)
OFFSET = -HEADROOM * SCALE
SETPOINT, U0, DU_MAX = 50.0, 50.0, 5.0
KP, KI = 0.5, 0.01  # per loop: u = u0 + KI x + KP e, x+ = x + e
NOISE_QUANTA = (0, 2, -1, 3, -2, 1, -3, 0, 0, -2, 1, -3, 2, -1, 3, 0)  # sums to 0 over the period
TARGET_RATIO, TARGET_BOILER_US, TARGET_GROWTH, TARGET_1000_US = 2.0, 50.0, 11.0, 10_000.0
NOISE_NOTE = ("Figures are noisy single-machine measurements (a shared 2 vCPU guest): compare the ratios "
              "within one run, not microseconds across runs.")
BOILER_PI = Path(__file__).resolve().parents[1] / "examples" / "boiler_pi.json"


@dataclass(frozen=True, eq=False)
class Case:
    """One plant size: its DBC, the runtime's view of it and the controllers that drive it."""

    label: str
    loops: int
    db: Database
    io: RuntimeIo
    controllers: dict[str, CoefficientSet]


def boiler_case() -> Case:
    db = load_database()
    return Case("boiler", 3, db, runtime_io(db), {"pi": load_coefficients(BOILER_PI, db=db)})


def synthetic_case(loops: int) -> Case:
    db = synthetic_database(loops)
    controllers = {}
    for first in range(0, loops, LOOPS_PER_FILE):
        count = min(LOOPS_PER_FILE, loops - first)
        name = f"pi{first // LOOPS_PER_FILE + 1}"
        controllers[name] = parse_coefficients(pi_document(first, count), db=db, source=name)
    return Case(f"{loops} loops", loops, db, runtime_io(db), controllers)


def synthetic_database(loops: int) -> Database:
    """Sensors<k>, Feedback<k> and Actuators<k> (three 16-bit signals each, E2E protected) for
    ``loops`` loops, beside the runtime's own messages copied from the boiler DBC."""
    boiler = load_database()
    specifics = copy.deepcopy(boiler.dbc)
    data_id_def = specifics.attribute_definitions[E2E_DATA_ID_ATTRIBUTE]
    feedback_def = specifics.attribute_definitions[FEEDBACK_ATTRIBUTE]
    frames = -(-loops // SIGNALS_PER_FRAME)
    messages, data_id = [], DATA_ID_BASE

    def frame(base: int, k: int, name: str, sender: str, receiver: str, signal_name, link=None) -> Message:
        nonlocal data_id
        signals = [Signal(E2E_CRC_SIGNAL, 0, 8, minimum=0, maximum=255, receivers=[receiver]),
                   Signal(E2E_COUNTER_SIGNAL, 8, 4, minimum=0, maximum=15, receivers=[receiver])]
        for slot, loop in enumerate(range(k * SIGNALS_PER_FRAME, min(loops, (k + 1) * SIGNALS_PER_FRAME))):
            attrs = None
            if link is not None:
                attrs = DbcSpecifics(attributes=OrderedDict([(FEEDBACK_ATTRIBUTE,
                                                              DbcAttribute(link(k, loop), feedback_def))]))
            wire = receiver == "Runtime"  # sensors and feedback: the whole raw range
            signals.append(Signal(signal_name(loop), FIRST_SIGNAL_BIT + SIGNAL_BITS * slot, SIGNAL_BITS,
                                  conversion=LinearConversion(scale=SCALE, offset=OFFSET, is_float=False),
                                  minimum=OFFSET if wire else 0.0,
                                  maximum=OFFSET + ((1 << SIGNAL_BITS) - 1) * SCALE if wire else SPAN,
                                  unit="%", receivers=[receiver], dbc_specifics=attrs))
        data_id += 1
        attributes = OrderedDict([(E2E_DATA_ID_ATTRIBUTE, DbcAttribute(data_id, data_id_def))])
        return Message(base + k, f"{name}{k + 1}", 8, signals, senders=[sender],
                       dbc_specifics=DbcSpecifics(attributes=attributes))

    for k in range(frames):
        messages.append(frame(SENSOR_BASE, k, "Sensors", "Plant", "Runtime", lambda i: f"Y{i + 1}"))
    for k in range(frames):
        messages.append(frame(FEEDBACK_BASE, k, "Feedback", "Plant", "Runtime", lambda i: f"U{i + 1}Fb",
                              link=lambda k, i: f"Actuators{k + 1}.U{i + 1}"))
    for k in range(frames):
        messages.append(frame(ACTUATOR_BASE, k, "Actuators", "Runtime", "Plant", lambda i: f"U{i + 1}"))
    messages += [copy.deepcopy(boiler.get_message_by_name(n)) for n in RUNTIME_MESSAGES]
    messages.sort(key=lambda m: m.frame_id)
    built = Database(messages=messages, nodes=copy.deepcopy(boiler.nodes), buses=[Bus("")],
                     version="fieldloop bench.cycle 2", dbc_specifics=specifics, strict=True)
    return built


def pi_document(first: int, count: int) -> dict:
    """A block-diagonal PI coefficient document for loops ``first .. first + count - 1``."""
    eye = np.eye(count).tolist()
    loops = range(first, first + count)
    return seal({
        "format": "fieldloop.coeffs/1", "kind": "lti", "Ts": 0.01,
        "controller": {"A": eye, "B": eye, "C": (KI * np.eye(count)).tolist(), "D": (KP * np.eye(count)).tolist(),
                       "Kaw": (np.eye(count) / KP).tolist(), "declared_stable": False},
        "operating_point": {"u0": [U0] * count, "y0": [SETPOINT] * count, "setpoints": [SETPOINT] * count},
        "limits": {"u_min": [0.0] * count, "u_max": [SPAN] * count, "du_max": [DU_MAX] * count},
        "bindings": {"inputs": [{"name": f"y{i + 1}", "signal": f"Sensors{i // 3 + 1}.Y{i + 1}"} for i in loops],
                     "outputs": [{"name": f"u{i + 1}", "signal": f"Actuators{i // 3 + 1}.U{i + 1}"} for i in loops]},
        "metadata": {"plant": "bench.cycle synthetic", "method": "pi", "design": {}, "created": "2026-12-22",
                     "tool_version": "bench"},
    })


# --- the plant's side (untimed) -------------------------------------------------------------


class PlantFeed:
    """The plant's frames of every cycle, encoded before the run; sends a cycle's, drains the
    runtime's. Measurements: the setpoints plus a few quanta; feedback: the operating point."""

    def __init__(self, case: Case, bus: can.BusABC):
        self._bus = bus
        self._cycles = plant_frames(case)

    @property
    def frames(self) -> int:
        return len(self._cycles[0])

    def send(self, k: int) -> None:
        for msg in self._cycles[k % PATTERN_CYCLES]:
            self._bus.send(msg)

    def drain(self) -> int:
        n = 0
        while self._bus.recv(timeout=0.0) is not None:
            n += 1
        return n


@functools.cache
def plant_frames(case: Case) -> list[list[can.Message]]:
    """The plant's frames of each cycle of the pattern, encoded once per case."""
    db, io = case.db, case.io
    setpoints, u0 = _operating_point(case)
    values: dict[str, float] = {}
    quanta = dict(zip(io.inputs, (io.input_quantum if io.input_quantum is not None else np.zeros(0)).tolist()))
    for j, name in enumerate(io.outputs):
        fb = io.feedback[j]
        if fb is not None:
            values[fb] = u0[j]
    codecs = [(message, MessageCodec(db, message.name)) for message in db.messages
              if "Plant" in message.senders and not message.name.startswith("Heartbeat")]
    cycles = []
    for c in range(PATTERN_CYCLES):
        for i, name in enumerate(io.inputs):
            values[name] = setpoints[i] + NOISE_QUANTA[(c + i) % PATTERN_CYCLES] * quanta[name]
        cycles.append([can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                                   data=codec.encode({s: values.get(f"{message.name}.{s}", _middle(message, s))
                                                      for s in codec.signal_names}, c))
                       for message, codec in codecs])
    return cycles


def _middle(message: Message, signal: str) -> float:
    s = message.get_signal_by_name(signal)
    return round(((s.minimum + s.maximum) / 2 - s.offset) / s.scale) * s.scale + s.offset


def _operating_point(case: Case) -> tuple[list[float], list[float]]:
    """Setpoint per runtime input (mid-range where no controller binds it) and u0 per loop."""
    io = case.io
    setpoints = [float(lo + hi) / 2 for lo, hi in io.input_range.tolist()]
    u0 = [0.0] * len(io.outputs)
    for coeffs in case.controllers.values():
        for local, b in enumerate(coeffs.inputs):
            setpoints[io.input_index(b.signal)] = float(coeffs.setpoints[local])
        for local, b in enumerate(coeffs.outputs):
            u0[io.output_index(b.signal)] = float(coeffs.u0[local])
    return setpoints, u0


# --- the runtime's cycle ---------------------------------------------------------------------


def run_runtime(case: Case, cycles: int) -> list[tuple[float, float, float]]:
    """Seconds per cycle of each phase of the runtime's cycle (read, update, write), ``cycles``
    of them."""
    network = InProcNetwork()  # the in-process bus the main job runs on: frames shared, not copied
    with network.open("bench-cycle") as bus, network.open("bench-cycle") as pbus:
        plant = PlantFeed(case, pbus)
        # Every frame of a cycle read in that cycle (the adapter's default bound, 64, is for the boiler).
        io = CanIO(bus, case.db, case.io, timeout_cycles=SupervisorConfig().detection.timeout_cycles,
                   max_frames_per_cycle=2 * plant.frames)
        core = Supervisor(case.io, case.controllers, active=list(case.controllers))
        y, fb = np.zeros(len(case.io.inputs)), np.zeros(len(case.io.outputs))
        fb_valid = np.zeros(len(case.io.outputs), dtype=bool)
        times = []
        for k in range(cycles):
            plant.send(k)
            t0 = time.perf_counter()
            io.read(y, fb)
            for seq, command in io.commands:
                io.acknowledge(seq, core.handle(command, k))
            t1 = time.perf_counter()
            u = core.update(k, y, io.input_valid, io.input_integrity_error, io.input_timeout, fb,
                            io.feedback_valid(fb_valid))
            t2 = time.perf_counter()
            io.write(u, core.modes, core.faults, k)
            times.append((t1 - t0, t2 - t1, time.perf_counter() - t2))
            plant.drain()
        if any(e.kind in ("fault", "mode") for e in core.events):
            raise RuntimeError(f"{case.label}: the runtime left steady state: {list(core.events)[:3]}")
    return times


# --- the hand-written minimal loop -----------------------------------------------------------


class MinimalLoop:
    """Decode, check, PI and encode for exactly this DBC and these (diagonal PI) controllers,
    written by hand: the least a loop over these frames must do."""

    def __init__(self, case: Case, bus: can.BusABC):
        self._bus = bus
        db, io = case.db, case.io
        setpoints, _ = _operating_point(case)
        self._receive: dict[int, tuple[int, int, list[tuple[int, int, float, float, int]]]] = {}
        watched = {name: i for i, name in enumerate(io.inputs)}
        self._y = [0.0] * len(io.inputs)
        for message in db.messages:
            if "Plant" not in message.senders or message.name.startswith("Heartbeat"):
                continue
            fields = [(i, *_field(s)) for s in message.signals
                      if s.name not in E2E_SIGNALS and (i := watched.get(f"{message.name}.{s.name}")) is not None]
            self._receive[message.frame_id] = (data_id_crc(int(message.dbc.attributes[E2E_DATA_ID_ATTRIBUTE].value)),
                                               -1, fields)
        # One PI per loop: (input, output, r, u0, c, d, kaw, u_min, u_max, du_max).
        self._loops = []
        for coeffs in case.controllers.values():
            c = coeffs.controller
            for local, b in enumerate(coeffs.outputs):
                i = io.input_index(coeffs.inputs[local].signal)
                self._loops.append([i, io.output_index(b.signal), setpoints[i], float(coeffs.u0[local]),
                                    float(c.C[local, local]), float(c.D[local, local]), float(c.Kaw[local, local]),
                                    float(coeffs.u_min[local]), float(coeffs.u_max[local]),
                                    float(coeffs.du_max[local])])
        self._x = [0.0] * len(self._loops)
        self._u = [loop[3] for loop in self._loops]
        self._send = []  # (frame id, prefix crc, [(output, start bit, scale, offset)])
        for message in db.messages:
            if "Runtime" in message.senders and message.name in {o.split(".")[0] for o in io.outputs}:
                fields = [(io.output_index(f"{message.name}.{s.name}"), s.start, s.scale, s.offset)
                          for s in message.signals if s.name not in E2E_SIGNALS]
                self._send.append((message.frame_id,
                                   data_id_crc(int(message.dbc.attributes[E2E_DATA_ID_ATTRIBUTE].value)), fields))
        self._out = [0.0] * len(io.outputs)
        self._counter = 0

    def cycle(self) -> None:
        y, receive = self._y, self._receive
        while (msg := self._bus.recv(timeout=0.0)) is not None:
            entry = receive.get(msg.arbitration_id)
            data = msg.data
            if entry is None or len(data) != 8:
                continue
            prefix, last, fields = entry
            counter = data[1] & COUNTER_MASK
            if data[0] != crc8_h2f_update(prefix, data[1:]) or counter == last:
                continue
            receive[msg.arbitration_id] = (prefix, counter, fields)
            word = int.from_bytes(data, "little")
            for i, start, mask, scale, offset in fields:
                y[i] = ((word >> start) & mask) * scale + offset
        out, x, u = self._out, self._x, self._u
        for n, (i, j, r, u0, c, d, kaw, lo, hi, du) in enumerate(self._loops):
            e = r - y[i]
            raw = u0 + c * x[n] + d * e
            v = min(max(raw, u[n] - du, lo), u[n] + du, hi)
            x[n] += e + kaw * (v - raw)
            u[n] = out[j] = v
        counter = self._counter = (self._counter + 1) & COUNTER_MASK
        for frame_id, prefix, fields in self._send:
            word = counter << 8
            for j, start, scale, offset in fields:
                word |= round((out[j] - offset) / scale) << start
            data = bytearray(word.to_bytes(8, "little"))
            data[0] = crc8_h2f_update(prefix, data[1:])
            self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))


def _field(signal: Signal) -> tuple[int, int, float, float]:
    if signal.byte_order != "little_endian" or signal.is_signed:
        raise ValueError(f"{signal.name}: the minimal loop reads unsigned Intel signals only")
    return signal.start, (1 << signal.length) - 1, float(signal.scale), float(signal.offset)


def run_minimal(case: Case, cycles: int) -> list[float]:
    network = InProcNetwork()  # the in-process bus the main job runs on: frames shared, not copied
    with network.open("bench-cycle") as bus, network.open("bench-cycle") as pbus:
        plant = PlantFeed(case, pbus)
        loop = MinimalLoop(case, bus)
        times = []
        for k in range(cycles):
            plant.send(k)
            t0 = time.perf_counter()
            loop.cycle()
            times.append(time.perf_counter() - t0)
            plant.drain()
    return times


# --- the report ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    label: str
    loops: int
    runtime_us: float  # median cycle, best of the passes
    minimal_us: float
    phases_us: tuple[float, float, float]  # median read, update and write of that best pass

    @property
    def ratio(self) -> float:
        return self.runtime_us / self.minimal_us


def measure(case: Case, cycles: int, repeat: int) -> Row:
    """Median per cycle of each, best over ``repeat`` interleaved passes (the first cycles of a
    pass, the start from feedback and the caches warming, are left out)."""
    skip = min(10, cycles // 4)
    runtime, minimal = [], []
    for _ in range(repeat):
        phases = run_runtime(case, cycles)[skip:]
        runtime.append((statistics.median(sum(p) for p in phases),
                        tuple(statistics.median(p[i] for p in phases) * 1e6 for i in range(3))))
        minimal.append(statistics.median(run_minimal(case, cycles)[skip:]))
    best, phases_us = min(runtime)
    return Row(case.label, case.loops, best * 1e6, min(minimal) * 1e6, phases_us)


def report(rows: list[Row], command: str) -> list[str]:
    lines = header_lines("Runtime cycle: the whole cycle against a hand-written minimal loop", command,
                         f"python-can {can.__version__}, cantools {cantools.__version__}")
    lines += [NOISE_NOTE, "",
              "| plant | loops | runtime cycle us (median) | minimal loop us (median) | runtime / minimal "
              "| read / update / write us |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.label} | {r.loops} | {r.runtime_us:.1f} | {r.minimal_us:.1f} | {r.ratio:.2f} | "
                     + " / ".join(f"{t:.1f}" for t in r.phases_us) + " |")
    by_loops = {r.loops: r for r in rows}
    lines.append("")
    worst = max(rows, key=lambda r: r.ratio)
    lines.append(f"target: runtime within {TARGET_RATIO:g}x the minimal loop at every size: worst {worst.ratio:.2f}x "
                 f"({worst.label}): {'met' if worst.ratio <= TARGET_RATIO else 'not met'}")
    if 3 in by_loops:
        b = by_loops[3].runtime_us
        lines.append(f"target: boiler cycle under {TARGET_BOILER_US:g} us: {b:.1f} us: "
                     f"{'met' if b < TARGET_BOILER_US else 'not met'}")
    if 100 in by_loops and 1000 in by_loops:
        growth = by_loops[1000].runtime_us / by_loops[100].runtime_us
        minimal_growth = by_loops[1000].minimal_us / by_loops[100].minimal_us
        lines.append(f"growth: cycle(1000) / cycle(100) = {growth:.2f} (minimal loop {minimal_growth:.2f})")
        lines.append(f"target: growth at most {TARGET_GROWTH:g}: {'met' if growth <= TARGET_GROWTH else 'not met'}")
    if 1000 in by_loops:
        t = by_loops[1000].runtime_us
        lines.append(f"target: 1000 loops at 100 Hz on one core (cycle under {TARGET_1000_US:g} us): {t:.0f} us, "
                     f"{t / TARGET_1000_US:.0%} of the period: {'met' if t < TARGET_1000_US else 'not met'}")
    return lines


@contextlib.contextmanager
def _quiet(logger: str):
    """``logger`` at ERROR for the block, its level restored after (main() also runs in tests)."""
    log = logging.getLogger(logger)
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def main(argv: list[str] | None = None) -> int:
    args = timing_args("python -m bench.cycle", "The runtime's whole cycle against a hand-written minimal loop.",
                       "cycles", quick=(20, 1), full=(300, 3), argv=argv)
    with _quiet("runtime.can_io"):  # the unauthenticated-commands warning, once per runtime built
        cases = [boiler_case()] + [synthetic_case(n) for n in SIZES if n != 3]
        warm_up(0.2)
        rows = [measure(case, args.cycles, args.repeat) for case in cases]
    print("\n".join(report(rows, command_line("bench.cycle", argv))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
