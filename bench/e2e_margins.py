"""E2E integrity margins: undetected bit errors of the old and the new E2E CRC on real frames,
replayed frames against the old and the new counter rules, and what the SecOC MAC costs a frame.

Run ``python -m bench.e2e_margins [--quick] [--samples N] [--frames N] [--repeat R] [--scan]``.

**Bit errors.** Every E2E-protected frame of the fieldloop DBCs (``boiler_header.dbc``,
``multi_boiler.dbc``, the generated plant DBCs) is 8 bytes: the CRC covers the two data-ID bytes
(never sent) and bytes 1..7, and an error can hit any of the 64 bits sent. For the polynomial of
wire format 1 (0x1D, CRC-8 SAE J1850, AUTOSAR profile 1) and of format 2 (0x2F, CRC-8H2F, AUTOSAR
profile 2), every pattern of 1, 2, 3 and 4 flipped bits (64, 2,016, 41,664 and 635,376
patterns) is applied to two real frames (``BoilerSensors`` and ``RuntimeCommand`` as the codec
encodes them, CRC byte recomputed under each polynomial), and each corrupted frame is checked
the way the receiver checks it (crcmod; no syndrome algebra). Then ``--samples`` random
patterns of each weight 1..6 on random real frames (any protected message of the three DBCs,
random in-range values and counter) show the rates do not depend on the frame (the CRC is
affine, so they should not). The residual row weighs the exhaustive counts A_k with a bit error
rate p: the probability that a frame is corrupted in k <= 4 bits and passes, sum A_k p^k
(1 - p)^(64 - k). ``--scan``: all 128 degree-8 polynomials, Hamming distance and 4-bit misses at
this length (by linearity; exact), to see whether any beats 0x2F.

**Replays** (the review's experiment). A periodic sensor stream, one frame per receiver cycle,
each frame's content distinct (``HeaderLoad`` carries the frame number). In each trial a frame
of random age (1..256 frames before the genuine frame of its cycle) is injected once, before or
after that cycle's genuine frame. A cycle's value is what ``runtime.can_io.CanIO`` takes: the
last OK frame of the cycle, or the value held before the cycle when a STALE frame withdrew it.
Counted: trials in which the injected frame became a cycle's value. Format 1's counter rule is
modelled in a few lines (:class:`FormatOneCounterRule`); format 2 is :class:`protocol.e2e.E2EChecker`
itself. A genuine stream with jitter (two frames in one cycle after an empty one) and stalls
(a read that finds several frames) shows what the rules cost fresh traffic.

**CMAC cost.** Microseconds per frame of the SecOC MAC (:mod:`protocol.secoc`): authenticate
(key schedule computed once, context copied per frame), verify (preallocated MAC input), and
for comparison a CMAC whose key schedule is computed per frame, and the E2E protect and check.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import itertools
import random
import statistics
import sys
import time
from dataclasses import dataclass
from math import comb
from pathlib import Path

import crcmod
import cryptography
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from bench.machine import command_line, header_lines, warm_up
from protocol import database
from protocol.codec import MessageCodec
from protocol.database import e2e_data_id, load_database
from protocol.e2e import E2EChecker, E2EStatus, data_id_crc, protect_with_prefix
from protocol.plant_dbc import plant_database
from protocol.plant_file import load_plant_description
from protocol.secoc import FreshnessCounter, SecOcKey, SecOcVerifier

FRAME_BYTES = 8
FRAME_BITS = 8 * FRAME_BYTES
WEIGHTS_EXHAUSTIVE = (1, 2, 3, 4)
WEIGHTS_SAMPLED = (1, 2, 3, 4, 5, 6)
BIT_ERROR_RATES = (1e-5, 1e-4, 1e-3)
REPLAY_TRIALS, REPLAY_MAX_AGE = 9000, 256
DEFAULT_SAMPLES, QUICK_SAMPLES = 200_000, 3_000
DEFAULT_FRAMES, DEFAULT_REPEAT = 20_000, 7
QUICK_FRAMES, QUICK_REPEAT = 500, 2
REPO = Path(__file__).resolve().parents[1]
PLANT_FILE = REPO / "examples" / "plants" / "wood_berry.json"
NOISE_NOTE = (
    "Figures are noisy single-machine measurements for the timings (a shared guest: 10-20 % "
    "between runs); the error and replay counts are exact for the patterns and seed used."
)


@dataclass(frozen=True)
class Polynomial:
    """One E2E CRC: its name, the wire format that used it, crcmod's function (init 0xFF,
    xorout 0xFF, not reflected)."""

    name: str
    poly: int
    wire_format: int

    def function(self):
        return crcmod.mkCrcFun(0x100 | self.poly, initCrc=0x00, rev=False, xorOut=0xFF)


OLD = Polynomial("0x1D (CRC-8 SAE J1850)", 0x1D, 1)
NEW = Polynomial("0x2F (CRC-8H2F)", 0x2F, 2)
POLYNOMIALS = (OLD, NEW)


# --- real frames ------------------------------------------------------------------------------


def _databases() -> list:
    """The packaged DBCs and one generated plant DBC: every protected message fieldloop sends."""
    boiler = load_database()
    multi = load_database(Path(database.__file__).with_name("multi_boiler.dbc"))
    plant, _ = plant_database(load_plant_description(PLANT_FILE))
    return [boiler, multi, plant]


def _random_values(codec: MessageCodec, db, rng: random.Random) -> dict[str, float]:
    message = db.get_message_by_name(codec.name)
    values = {}
    for name in codec.signal_names:
        s = message.get_signal_by_name(name)
        lo, hi = float(s.minimum), float(s.maximum)
        integral = float(s.scale).is_integer() and float(s.offset).is_integer()
        values[name] = float(rng.randint(int(lo), int(hi))) if integral else rng.uniform(lo, hi)
    return values


def real_frames(rng: random.Random, n: int) -> list[tuple[int, bytes]]:
    """``n`` (data ID, frame) of random protected messages of the three DBCs, random values."""
    codecs = [(db, MessageCodec(db, m.name)) for db in _databases() for m in db.messages
              if e2e_data_id(m) is not None]
    out = []
    for _ in range(n):
        db, codec = rng.choice(codecs)
        frame = codec.encode(_random_values(codec, db, rng), rng.randrange(16))
        out.append((codec.data_id, frame))
    return out


def reference_frames() -> list[tuple[str, int, bytes]]:
    """(name, data ID, frame): a BoilerSensors and a RuntimeCommand frame at typical values."""
    db = load_database()
    sensors = MessageCodec(db, "BoilerSensors")
    command = MessageCodec(db, "RuntimeCommand")
    return [
        ("BoilerSensors", sensors.data_id,
         sensors.encode({"DrumLevel": 1.0, "HeaderPressure": 6.306, "SteamTemp": 500.0, "HeaderLoad": 438.75}, 5)),
        ("RuntimeCommand", command.data_id,
         command.encode({"CommandSeq": 42, "Opcode": 2, "Target": 2, "Mode": 0, "Value": 0.45}, 9)),
    ]


def _protected_under(fn, data_id: int, frame: bytes) -> tuple[int, bytes]:
    """(CRC state after the data ID, ``frame`` with its CRC byte recomputed under ``fn``)."""
    prefix = fn(bytes((data_id & 0xFF, data_id >> 8)))
    return prefix, bytes((fn(frame[1:], prefix),)) + frame[1:]


# --- bit errors -------------------------------------------------------------------------------


def count_exhaustive(fn, data_id: int, frame: bytes, weight: int) -> tuple[int, int]:
    """(undetected, patterns) over every ``weight``-bit error of the 64 bits sent."""
    prefix, good = _protected_under(fn, data_id, frame)
    base = int.from_bytes(good, "big")
    masks = [1 << i for i in range(FRAME_BITS)]
    missed = patterns = 0
    for combo in itertools.combinations(masks, weight):
        bad = (base ^ sum(combo)).to_bytes(FRAME_BYTES, "big")  # distinct bits: sum is OR
        patterns += 1
        if fn(bad[1:], prefix) == bad[0]:
            missed += 1
    return missed, patterns


def count_sampled(fn, frames: list[tuple[int, bytes]], weight: int, samples: int,
                  rng: random.Random) -> tuple[int, int]:
    """(undetected, patterns) for ``samples`` random ``weight``-bit errors on random frames."""
    prepared = [_protected_under(fn, data_id, frame) for data_id, frame in frames]
    missed = 0
    for _ in range(samples):
        prefix, good = prepared[rng.randrange(len(prepared))]
        error = sum(1 << b for b in rng.sample(range(FRAME_BITS), weight))
        bad = (int.from_bytes(good, "big") ^ error).to_bytes(FRAME_BYTES, "big")
        if fn(bad[1:], prefix) == bad[0]:
            missed += 1
    return missed, samples


def residual(counts: dict[int, int], p: float) -> float:
    """Probability that a frame is corrupted in at most 4 bits and passes, at bit error rate p."""
    return sum(a * p**k * (1 - p) ** (FRAME_BITS - k) for k, a in counts.items())


def scan_polynomials() -> list[dict]:
    """Every degree-8 polynomial with a constant term: Hamming distance (up to 5) and the count of
    undetected 4-bit errors at this frame length, from the per-bit syndromes (exact: the CRC is
    linear in the error)."""
    rows = []
    for poly in range(1, 256, 2):
        fn = crcmod.mkCrcFun(0x100 | poly, initCrc=0x00, rev=False, xorOut=0x00)
        syndromes = []
        for i in range(FRAME_BITS):  # bit i of the 8 bytes sent, byte 0 (the CRC) first
            byte, bit = divmod(i, 8)
            if byte == 0:
                syndromes.append(1 << bit)
            else:
                error = bytearray(2 + FRAME_BYTES - 1)  # data ID bytes (error-free), bytes 1..7
                error[2 + byte - 1] = 1 << bit
                syndromes.append(fn(bytes(error)))
        ways = [{0: 1}]  # ways[k][s]: k-bit errors with syndrome s; s == 0: undetected
        for k in range(1, 6):
            ways.append({})
        for s in syndromes:
            for k in range(5, 0, -1):
                target = ways[k]
                for value, n in ways[k - 1].items():
                    target[value ^ s] = target.get(value ^ s, 0) + n
        undetected = [ways[k].get(0, 0) for k in range(1, 6)]
        hd = next((k for k, u in enumerate(undetected, 1) if u), 6)
        rows.append({"poly": poly, "hd": hd, "w4": undetected[3]})
    return rows


# --- replays ----------------------------------------------------------------------------------


class FormatOneCounterRule:
    """Wire format 1's counter rule (the CRC aside: every frame here has a good one): the first
    frame resynchronises; delta 0 is REPEATED, 1..max_delta OK, else WRONG_SEQUENCE; every frame
    becomes the reference. No STALE, no EARLY."""

    def __init__(self, max_delta: int = 1) -> None:
        self.max_delta = max_delta
        self.reference: int | None = None

    def check(self, frame: bytes) -> E2EStatus:
        counter = frame[1] & 0x0F
        reference, self.reference = self.reference, counter
        if reference is None:
            return E2EStatus.OK
        delta = (counter - reference) & 0x0F
        if delta == 0:
            return E2EStatus.REPEATED
        return E2EStatus.OK if delta <= self.max_delta else E2EStatus.WRONG_SEQUENCE

    def end_cycle(self) -> None:
        return None


def _cycle(checker, frames: list[bytes], held: bytes) -> tuple[bytes, int]:
    """(the cycle's value, frames that were errors): CanIO's rule, frames in arrival order."""
    value, errors = held, 0
    for frame in frames:
        status = checker.check(frame)
        if status is E2EStatus.OK:
            value = frame
        elif status is E2EStatus.STALE:
            value, errors = held, errors + 1
        elif status is not E2EStatus.EARLY:
            errors += 1
    checker.end_cycle()
    return value, errors


def _stream(n: int) -> list[bytes]:
    """``n`` BoilerSensors frames, frame k with counter k mod 16 and HeaderLoad k/4 kpph."""
    db = load_database()
    codec = MessageCodec(db, "BoilerSensors")
    base = {"DrumLevel": 1.0, "HeaderPressure": 6.306, "SteamTemp": 500.0}
    return [codec.encode(dict(base, HeaderLoad=(k % 4096) * 0.25), k) for k in range(n)]


def replay_trials(make_checker, trials: int, max_age: int, rng: random.Random) -> dict:
    """Inject one old frame per trial into a live stream; count the trials it became a value."""
    stream = _stream(max_age + 40)
    used = errors = lost = 0
    for _ in range(trials):
        checker = make_checker()
        now = max_age + 20  # the cycle of the injection; cycles before it warm the stream up
        age = rng.randint(1, max_age)
        replay = bytes(bytearray(stream[now - age]))  # its own object: identity marks its use
        before = rng.random() < 0.5
        held = b""
        for k in range(now - 10, now + 4):
            frames = [stream[k]]
            if k == now:
                frames = [replay, stream[k]] if before else [stream[k], replay]
            value, bad = _cycle(checker, frames, held)
            if k >= now:
                errors += bad
                lost += value is not stream[k]
                used += value is replay and replay is not stream[k]
            held = value
    return {"trials": trials, "replays_used": used, "errors": errors, "cycles_without_fresh_value": lost}


def genuine_traffic(checker: E2EChecker, cycles: int, rng: random.Random) -> dict:
    """A fresh stream read with jitter and stalls: what the rules refuse of genuine frames."""
    stream = _stream(cycles * 5 + 10)
    sent = 0
    backlog: list[bytes] = []
    late = False
    for _ in range(cycles):  # one receiver cycle each
        backlog.append(stream[sent])
        sent += 1
        roll = rng.random()
        late = roll < 0.05 and not late
        if late:  # jitter: this cycle's frame is read with the next one (late by one cycle at most)
            checker.end_cycle()
            continue
        if roll < 0.07:  # a stall: the receiver missed deadlines, the sender did not
            for _ in range(rng.randint(1, 4)):
                backlog.append(stream[sent])
                sent += 1
        for frame in backlog:
            checker.check(frame)
        backlog.clear()
        checker.end_cycle()
    c = checker.counters()
    errors = c.repeated + c.wrong_sequence + c.stale + c.bad_crc + c.bad_length
    return {"cycles": cycles, "frames": sent, "errors": errors, "early": c.early, "timeouts": c.timeout}


# --- CMAC cost --------------------------------------------------------------------------------


def _per_call(fn, n: int, repeat: int) -> tuple[float, float]:
    """(best, median) microseconds per call of ``fn(n)``, which makes n calls."""
    fn(n)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        times.append((time.perf_counter() - t0) / n * 1e6)
    return min(times), statistics.median(times)


def cmac_costs(n: int, repeat: int) -> list[dict]:
    """Microseconds per frame of the MAC paths and, for scale, of the E2E CRC paths."""
    raw = bytes(range(16))
    key = SecOcKey(raw)
    _, data_id, frame = reference_frames()[1]
    fresh = FreshnessCounter()
    now = time.time_ns() // 1_000_000
    verifier = SecOcVerifier(key, data_id, len(frame), not_before=0)
    macs = [(f, key.authenticate(data_id, frame, f)) for f in (fresh.next(now) for _ in range(n * (repeat + 1)))]
    position = iter(macs)
    prefix = data_id_crc(data_id)
    checker = E2EChecker(data_id, len(frame))
    counting = [protect_with_prefix(frame, prefix, i) for i in range(16)]  # every check OK

    def authenticate(k: int) -> None:
        for i in range(k):
            key.authenticate(data_id, frame, i)

    def verify(k: int) -> None:
        for _ in range(k):
            f, mac = next(position)
            verifier.verify(frame, f & 0xFFFFFFFF, mac, now)

    def naive(k: int) -> None:
        for i in range(k):
            c = cmac.CMAC(algorithms.AES128(raw))
            c.update(data_id.to_bytes(2, "big") + frame + i.to_bytes(8, "big"))
            c.finalize()

    def e2e_protect(k: int) -> None:
        for i in range(k):
            protect_with_prefix(frame, prefix, i)

    def e2e_check(k: int) -> None:
        for i in range(k):
            checker.check(counting[i & 15])

    rows = []
    for path, fn in (("SecOC authenticate (precomputed key, context copied)", authenticate),
                     ("SecOC verify (MAC + freshness, preallocated input)", verify),
                     ("CMAC with the key schedule computed per frame", naive),
                     ("E2E protect (CRC-8H2F + counter)", e2e_protect),
                     ("E2E check (CRC-8H2F + counter rules)", e2e_check)):
        best, median = _per_call(fn, n, repeat)
        rows.append({"path": path, "us_best": best, "us_median": median})
    return rows


# --- report -----------------------------------------------------------------------------------


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="python -m bench.e2e_margins", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"exhaustive up to 3 bits, {QUICK_SAMPLES} samples, {QUICK_FRAMES} timed frames (CI)")
    parser.add_argument("--samples", type=int, help=f"random error patterns per weight (default {DEFAULT_SAMPLES})")
    parser.add_argument("--frames", type=int, help=f"calls per timed pass (default {DEFAULT_FRAMES})")
    parser.add_argument("--repeat", type=int, help=f"timed passes (default {DEFAULT_REPEAT})")
    parser.add_argument("--scan", action="store_true", help="scan all degree-8 polynomials (about 10 s)")
    args = parser.parse_args(argv)
    args.samples = args.samples or (QUICK_SAMPLES if args.quick else DEFAULT_SAMPLES)
    args.frames = args.frames or (QUICK_FRAMES if args.quick else DEFAULT_FRAMES)
    args.repeat = args.repeat or (QUICK_REPEAT if args.quick else DEFAULT_REPEAT)
    if min(args.samples, args.frames, args.repeat) < 1:
        parser.error("--samples, --frames and --repeat must be >= 1")
    return args


def _rate(missed: int, patterns: int) -> str:
    return f"{missed:,} / {patterns:,} = {100.0 * missed / patterns:.3f} %"


def main(argv=None, out=None) -> dict:
    """Run every part, print the report, return the figures."""
    out = out or sys.stdout
    args = parse_args(argv)
    for line in header_lines("E2E margins: CRC bit errors, replays, SecOC MAC cost",
                             command_line("bench.e2e_margins", argv),
                             f"crcmod-plus {importlib.metadata.version('crcmod-plus')}, "
                             f"cryptography {cryptography.__version__}"):
        print(line, file=out)
    rng = random.Random(20240601)
    result: dict = {"exhaustive": {}, "sampled": {}, "residual": {}}

    weights = (1, 2, 3) if args.quick else WEIGHTS_EXHAUSTIVE
    print(file=out)
    print("Undetected errors, exhaustive over the 64 bits sent of real 8-byte frames "
          "(CRC over 2 data-ID bytes + bytes 1..7):", file=out)
    print(file=out)
    print("| polynomial | wire format | frame | " + " | ".join(f"{k}-bit" for k in weights) + " |", file=out)
    print("|---|---|---|" + "---|" * len(weights), file=out)
    for poly in POLYNOMIALS:
        fn = poly.function()
        for name, data_id, frame in reference_frames():
            counts = {k: count_exhaustive(fn, data_id, frame, k) for k in weights}
            result["exhaustive"][(poly.poly, name)] = counts
            cells = " | ".join(_rate(*counts[k]) for k in weights)
            print(f"| {poly.name} | {poly.wire_format} | {name} | {cells} |", file=out)

    print(file=out)
    frames = real_frames(rng, 2000)
    print(f"Undetected errors, {args.samples:,} random patterns per weight on random real frames "
          f"({len(frames)} frames of every protected message of boiler_header.dbc, multi_boiler.dbc and "
          f"the plant DBC of {PLANT_FILE.name}):", file=out)
    print(file=out)
    print("| polynomial | " + " | ".join(f"{k}-bit" for k in WEIGHTS_SAMPLED) + " |", file=out)
    print("|---|" + "---|" * len(WEIGHTS_SAMPLED), file=out)
    for poly in POLYNOMIALS:
        fn = poly.function()
        counts = {k: count_sampled(fn, frames, k, args.samples, rng) for k in WEIGHTS_SAMPLED}
        result["sampled"][poly.poly] = counts
        print(f"| {poly.name} | " + " | ".join(f"{100.0 * m / n:.3f} %" for m, n in counts.values()) + " |",
              file=out)

    print(file=out)
    print("Residual: probability per frame of an error in at most "
          f"{max(weights)} bits that passes the CRC, at bit error rate p (exhaustive counts):", file=out)
    print(file=out)
    print("| polynomial | " + " | ".join(f"p = {p:g}" for p in BIT_ERROR_RATES) + " |", file=out)
    print("|---|" + "---|" * len(BIT_ERROR_RATES), file=out)
    for poly in POLYNOMIALS:
        counts = {k: m for k, (m, _) in result["exhaustive"][(poly.poly, "BoilerSensors")].items()}
        result["residual"][poly.poly] = {p: residual(counts, p) for p in BIT_ERROR_RATES}
        print(f"| {poly.name} | " + " | ".join(f"{result['residual'][poly.poly][p]:.2e}" for p in BIT_ERROR_RATES)
              + " |", file=out)

    if args.scan:
        rows = scan_polynomials()
        best = sorted((r for r in rows if r["hd"] >= 4), key=lambda r: r["w4"])
        result["scan"] = rows
        print(file=out)
        print(f"Scan: {len(rows)} polynomials; Hamming distance at 64 bits: "
              f"{max(r['hd'] for r in rows)} at most, {len(best)} reach 4. Fewest undetected 4-bit errors:",
              file=out)
        for r in best[:5]:
            print(f"- 0x{r['poly']:02X}: {r['w4']:,} of {comb(FRAME_BITS, 4):,}", file=out)
        print(f"- 0x2F: {next(r['w4'] for r in rows if r['poly'] == 0x2F):,}", file=out)

    print(file=out)
    trials = max(200, args.samples // 25) if args.quick else REPLAY_TRIALS
    print(f"Replays: {trials:,} trials, one frame of age 1..{REPLAY_MAX_AGE} injected into a live periodic "
          "stream before or after its cycle's genuine frame (max_delta_counter 1):", file=out)
    print(file=out)
    print("| rule | replays that became a cycle's value | error frames counted | cycles without a fresh value |",
          file=out)
    print("|---|---|---|---|", file=out)
    data_id = MessageCodec(load_database(), "BoilerSensors").data_id
    rules = (("format 1 counter rule", lambda: FormatOneCounterRule(1)),
             ("format 2 E2EChecker(periodic=True)", lambda: E2EChecker(data_id, 8, 1, 3, periodic=True)))
    result["replays"] = {}
    for name, make in rules:
        r = replay_trials(make, trials, REPLAY_MAX_AGE, random.Random(7))
        result["replays"][name] = r
        print(f"| {name} | {r['replays_used']:,} | {r['errors']:,} | {r['cycles_without_fresh_value']:,} |",
              file=out)
    g = genuine_traffic(E2EChecker(data_id, 8, 1, 3, periodic=True), 2_000 if args.quick else 20_000,
                        random.Random(11))
    result["genuine"] = g
    print(file=out)
    print(f"Genuine stream, format 2, {g['cycles']:,} cycles with 5 % jitter and 2 % stalls of 1-4 periods "
          f"({g['frames']:,} frames): {g['errors']} error frames, {g['timeouts']} timeouts, {g['early']} EARLY "
          "(a stall's backlog: not used, no error).", file=out)

    print(file=out)
    print(f"Per-frame cost, {args.frames} calls per pass, best and median of {args.repeat} passes "
          "(8-byte RuntimeCommand frame):", file=out)
    print(file=out)
    warm_up(0.1 if args.quick else 0.5)
    costs = cmac_costs(args.frames, args.repeat)
    result["costs"] = costs
    print("| path | us/frame best | us/frame median |", file=out)
    print("|---|---|---|", file=out)
    for r in costs:
        print(f"| {r['path']} | {r['us_best']:.2f} | {r['us_median']:.2f} |", file=out)
    print(NOISE_NOTE, file=out)
    return result


if __name__ == "__main__":
    main()
