"""Codec throughput against the 1 Mbit/s classic-CAN bus limit (the codec's speed target).

Run ``python -m bench.codec [--quick] [--frames N] [--repeat R]``.

For the two E2E-protected frames of the boiler loop, ``BoilerSensors`` (0x100, plant to
runtime) and ``BoilerActuators`` (0x200, runtime to plant), each with typical operating values
and a counter that advances every frame (so every check is OK), the paths timed are:

- ``encode + E2E protect``: ``protocol.codec.MessageCodec.encode(values, counter)``;
- ``E2E check + decode``: ``protocol.codec.Receiver.receive(frame)`` (status OK, values);
- ``encode + protect + check + decode``: both, i.e. one frame through the software codec;
- ``virtual bus send + recv``: python-can ``virtual`` interface, two buses on one channel in one
  process, ``bus_a.send(msg)`` then ``bus_b.recv(timeout=0)`` of a prebuilt ``can.Message``;
- ``full path via virtual bus``: encode + protect, ``can.Message``, send, recv, check + decode
  (what one frame costs the HIL end to end, both nodes' share).

Each path runs N frames per pass, best and median of R passes after one untimed pass.

Then the same run compares pipelines of one frame each (encode + E2E protect + E2E check +
decode) and full paths, as ratios measured side by side:

- ``compiled``: :class:`protocol.compiled_codec.CompiledCodec` ``encode(values, counter)``,
  :class:`protocol.e2e.E2EChecker` ``check``, ``decode`` (values as tuples, no dict), what the
  runtime's and the plant node's cycles run;
- ``cantools``: ``Message.encode(strict=False)`` of a dict, the E2E counter and CRC written on
  its bytes, ``E2EChecker.check``, ``Message.decode_simple`` (fieldloop's codec before);
- ``struct baseline``: hand-written for each of the two messages (:func:`_struct_pipeline`): one
  precompiled ``struct.Struct('<Q')``, the shifts, masks and scales typed in, the same range
  checks and CRC, a bare counter-sequence check instead of the checker's state machine, written
  as one would by hand: ``round()`` and the public ``protocol.crc.crc8_h2f_update`` (the
  compiled codec and the checker call ``x.__round__()`` and crcmod's C loop directly);
- ``full path, in-process bus``: compiled encode + E2E, ``can.Message``, send and recv over
  :class:`runtime.inproc_bus.InProcBus`, check + decode;
- ``plain python-can + cantools``: ``Message.encode`` (strict, a dict), ``can.Message``, send
  and recv over python-can's ``virtual`` bus, ``Message.decode``: no E2E at all.

The bus limit (computed, the baseline of every ratio): a classic CAN base frame (11-bit
identifier) with DLC d has ``34 + 8 d`` bits from SOF through the CRC sequence (SOF 1,
identifier 11, RTR 1, IDE 1, r0 1, DLC 4, data 8 d, CRC 15), the region in which the
transmitter stuffs a complement bit after five equal bits, then 13 bits that are never stuffed
(CRC delimiter 1, ACK slot 1, ACK delimiter 1, end of frame 7, and the 3-bit interframe space
that must separate it from the next frame). Unstuffed that is ``47 + 8 d`` bits: 111 for d = 8.
Worst case, the first stuff bit comes after 5 bits and every further one after 4 (the stuff bit
starts the next run), so ``floor((34 + 8 d - 1) / 4)`` stuff bits: 24 for d = 8, i.e. the
standard worst-case figure ``55 + 10 d = 135`` bits (Davis et al., Real-Time Systems 35, 2007:
``g + 8 d + 13 + floor((g + 8 d - 1) / 4)`` with g = 34). At 1 Mbit/s an 8-byte frame therefore
takes 111 to 135 us: 9,009 to 7,407 frames/s on a bus carrying nothing else. The table also
gives the exact stuffed length of the benchmark's own frames (real CRC-15, every counter value).
"""

from __future__ import annotations

import statistics
import struct
import sys
import time
import uuid

import can
import cantools

from bench.machine import command_line, header_lines, timing_args, warm_up
from protocol.codec import MessageCodec, Receiver
from protocol.compiled_codec import CompiledCodec
from protocol.crc import crc8_h2f_update
from protocol.database import E2E_COUNTER_SIGNAL, E2E_CRC_SIGNAL, load_database
from protocol.e2e import E2EChecker, E2EStatus, data_id_crc, protect_with_prefix
from runtime.inproc_bus import InProcNetwork

BITRATE = 1_000_000
DEFAULT_FRAMES, DEFAULT_REPEAT = 20_000, 7
QUICK_FRAMES, QUICK_REPEAT = 300, 2
TARGET_RATIO = 10.0
# Typical values at the operating point (the HIL sends these give or take a transient).
MESSAGES = {
    "BoilerSensors": {"DrumLevel": 1.0, "HeaderPressure": 6.306, "SteamTemp": 500.0, "HeaderLoad": 438.75},
    "BoilerActuators": {"FeedwaterFlow": 55.27, "FiringRate": 0.4, "SprayFlow": 2.1425},
}
NOISE_NOTE = (
    "Figures are noisy single-machine measurements (a shared 2 vCPU guest): repeated runs move "
    "per-frame times by 10-20 %; the bus limit is exact, the software figures are not."
)

# --- classic CAN frame length ---------------------------------------------------------------

_TRAILER_BITS = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, interframe space
_CRC15_POLY = 0x4599


def stuffable_bits(dlc: int) -> int:
    """Bits from SOF through the CRC sequence of a base (11-bit id) data frame."""
    return 34 + 8 * dlc


def worst_case_stuff_bits(dlc: int) -> int:
    return (stuffable_bits(dlc) - 1) // 4


def frame_bits(dlc: int, stuffing: str = "worst") -> int:
    """Bits on the wire for one base data frame incl. the 3-bit interframe space."""
    bits = stuffable_bits(dlc) + _TRAILER_BITS
    if stuffing == "worst":
        return bits + worst_case_stuff_bits(dlc)
    if stuffing == "none":
        return bits
    raise ValueError(f"stuffing must be 'worst' or 'none', got {stuffing!r}")


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits: list[int]) -> int:
    """The CAN CRC-15 (x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1, init 0) of a bit list."""
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= _CRC15_POLY
    return crc


def count_stuff_bits(bits: list[int]) -> int:
    """Stuff bits a transmitter inserts into ``bits`` (one complement bit after 5 equal bits)."""
    count, previous, run = 0, None, 0
    for bit in bits:
        if bit == previous:
            run += 1
        else:
            previous, run = bit, 1
        if run == 5:
            count += 1
            previous, run = 1 - bit, 1  # the stuff bit starts the next run
    return count


def exact_frame_bits(frame_id: int, data: bytes) -> int:
    """Bits on the wire for this base data frame (real CRC and stuffing) incl. interframe space."""
    if not 0 <= frame_id < 0x800 or len(data) > 8:
        raise ValueError("classic CAN base frame: 11-bit id, at most 8 data bytes")
    head = [0] + _bits(frame_id, 11) + [0, 0, 0] + _bits(len(data), 4)
    for byte in data:
        head += _bits(byte, 8)
    stuffable = head + _bits(crc15(head), 15)
    return len(stuffable) + count_stuff_bits(stuffable) + _TRAILER_BITS


# --- measurement ----------------------------------------------------------------------------


def _time(fn, n: int, repeat: int) -> tuple[float, float]:
    """(best, median) seconds per frame; ``fn(n)`` runs n frames."""
    fn(n)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        times.append((time.perf_counter() - t0) / n)
    return min(times), statistics.median(times)


def _paths(db, name: str, values: dict):
    codec = MessageCodec(db, name)
    receiver = Receiver(MessageCodec(db, name), timeout_cycles=1_000_000)
    frames = [codec.encode(values, k) for k in range(16)]
    ok = E2EStatus.OK
    # Counters run on across passes (and paths), so the receiver sees every frame in sequence.
    state = {"k": 0, "bad": 0}

    def counters(n: int) -> range:
        k0 = state["k"]
        state["k"] = k0 + n
        return range(k0, k0 + n)

    def encode(n: int) -> None:
        enc = codec.encode
        for k in counters(n):
            enc(values, k)

    def decode(n: int) -> None:
        receive = receiver.receive
        bad = 0
        for k in counters(n):
            if receive(frames[k & 15]).status is not ok:
                bad += 1
        state["bad"] += bad

    def round_trip(n: int) -> None:
        enc, receive = codec.encode, receiver.receive
        bad = 0
        for k in counters(n):
            if receive(enc(values, k)).status is not ok:
                bad += 1
        state["bad"] += bad

    channel = f"bench-codec-{uuid.uuid4().hex[:8]}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    prebuilt = can.Message(arbitration_id=codec.frame_id, data=frames[0], is_extended_id=False)

    def bus_only(n: int) -> None:
        send, recv = tx.send, rx.recv
        lost = 0
        for _ in range(n):
            send(prebuilt)
            if recv(timeout=0.0) is None:
                lost += 1
        state["bad"] += lost

    def full(n: int) -> None:
        enc, receive, send, recv = codec.encode, receiver.receive, tx.send, rx.recv
        frame_id, message = codec.frame_id, can.Message
        bad = 0
        for k in counters(n):
            send(message(arbitration_id=frame_id, data=enc(values, k), is_extended_id=False))
            msg = recv(timeout=0.0)
            if msg is None or receive(bytes(msg.data)).status is not ok:
                bad += 1
        state["bad"] += bad

    def close() -> None:
        tx.shutdown()
        rx.shutdown()

    paths = [
        ("encode + E2E protect", encode),
        ("E2E check + decode", decode),
        ("encode + protect + check + decode", round_trip),
        ("virtual bus send + recv", bus_only),
        ("full path via virtual bus", full),
    ]
    return codec, frames, paths, state, close


def bus_limits(codec: MessageCodec, frames: list[bytes]) -> dict:
    exact = [exact_frame_bits(codec.frame_id, f) for f in frames]
    dlc = codec.length
    return {
        "message": codec.name,
        "frame_id": codec.frame_id,
        "dlc": dlc,
        "bits_unstuffed": frame_bits(dlc, "none"),
        "bits_worst": frame_bits(dlc, "worst"),
        "bits_exact_min": min(exact),
        "bits_exact_max": max(exact),
        "fps_worst": BITRATE / frame_bits(dlc, "worst"),
        "fps_unstuffed": BITRATE / frame_bits(dlc, "none"),
        "fps_exact": BITRATE / max(exact),
    }


def measure(db, n: int, repeat: int) -> tuple[list[dict], list[dict]]:
    limits, rows = [], []
    for name, values in MESSAGES.items():
        codec, frames, paths, state, close = _paths(db, name, values)
        try:
            lim = bus_limits(codec, frames)
            limits.append(lim)
            for label, fn in paths:
                best, median = _time(fn, n, repeat)
                fps = 1.0 / best
                rows.append({
                    "message": name, "path": label, "us_best": best * 1e6, "us_median": median * 1e6,
                    "fps": fps, "x_worst": fps / lim["fps_worst"], "x_exact": fps / lim["fps_exact"],
                })
            if state["bad"]:
                raise RuntimeError(f"{name}: {state['bad']} frames were lost or not OK")
        finally:
            close()
    return limits, rows


# --- pipelines compared side by side --------------------------------------------------------

_Q = struct.Struct("<Q")


def _struct_pipeline(name: str, prefix: int):
    """One frame of ``name`` encoded, protected, checked and decoded by code typed in for it."""
    pack, unpack, crc = _Q.pack, _Q.unpack, crc8_h2f_update
    state = {"last": -1}

    def check(frame: bytes) -> bool:
        if len(frame) != 8 or frame[0] != crc(prefix, frame[1:]):
            return False
        counter = frame[1] & 0xF
        ok = state["last"] < 0 or counter == (state["last"] + 1) & 0xF
        state["last"] = counter
        return ok

    def protect(n: int) -> bytes:
        body = pack(n)[1:]
        return bytes((crc(prefix, body),)) + body

    if name == "BoilerSensors":
        def one(v: tuple, k: int):
            level, pressure, temp, load = v
            if not (0 <= level <= 2.047 and 4 <= pressure <= 10.5535 and 0 <= temp <= 819.1
                    and 0 <= load <= 1023.75):
                raise ValueError("out of range")
            frame = protect((k & 0xF) << 8 | round(level / 0.001) << 12 | round((pressure - 4) / 0.0001) << 23
                            | round(temp / 0.1) << 39 | round(load / 0.25) << 52)
            if not check(frame):
                return None
            n = unpack(frame)[0]
            return ((n >> 12 & 0x7FF) * 0.001, (n >> 23 & 0xFFFF) * 0.0001 + 4, (n >> 39 & 0x1FFF) * 0.1,
                    (n >> 52 & 0xFFF) * 0.25)
        return one
    if name == "BoilerActuators":
        def one(v: tuple, k: int):
            feedwater, firing, spray = v
            if not (0 <= feedwater <= 163.83 and 0 <= firing <= 1.6383 and 0 <= spray <= 8.1915):
                raise ValueError("out of range")
            frame = protect((k & 0xF) << 8 | round(feedwater / 0.01) << 12 | round(firing / 0.0001) << 26
                            | round(spray / 0.0005) << 40)
            if not check(frame):
                return None
            n = unpack(frame)[0]
            return ((n >> 12 & 0x3FFF) * 0.01, (n >> 26 & 0x3FFF) * 0.0001, (n >> 40 & 0x3FFF) * 0.0005)
        return one
    raise ValueError(f"no hand-written pipeline for {name}")


def _comparison_paths(db, name: str, values: dict):
    """(label, fn(n)) per pipeline and full path; fn counts frames that were not OK in ``bad``."""
    message = db.get_message_by_name(name)
    compiled = CompiledCodec(db, name)
    ordered = tuple(values[s] for s in compiled.signal_names)
    prefix = data_id_crc(compiled.data_id)
    bad = {"n": 0}

    def run_compiled(n: int) -> None:
        checker = E2EChecker(compiled.data_id, compiled.length)
        encode, decode, check, ok = compiled.encode, compiled.decode, checker.check, E2EStatus.OK
        for k in range(n):
            frame = encode(ordered, k)
            if check(frame) is ok:
                decode(frame)
            else:
                bad["n"] += 1

    def run_cantools(n: int) -> None:
        checker = E2EChecker(compiled.data_id, compiled.length)
        data = {**values, E2E_CRC_SIGNAL: 0, E2E_COUNTER_SIGNAL: 0}
        encode, decode, check, ok = message.encode, message.decode_simple, checker.check, E2EStatus.OK
        for k in range(n):
            data[E2E_COUNTER_SIGNAL] = k & 0xF
            frame = protect_with_prefix(encode(data, scaling=True, padding=False, strict=False), prefix, k)
            if check(frame) is ok:
                decode(frame, decode_choices=False)
            else:
                bad["n"] += 1

    def run_struct(n: int) -> None:
        one = _struct_pipeline(name, prefix)
        for k in range(n):
            if one(ordered, k) is None:
                bad["n"] += 1

    network = InProcNetwork()
    tx_in, rx_in = network.open("bench"), network.open("bench")
    channel = f"bench-codec-plain-{uuid.uuid4().hex[:8]}"
    tx_v, rx_v = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)

    def run_inproc(n: int) -> None:
        checker = E2EChecker(compiled.data_id, compiled.length)
        encode, decode, check, ok = compiled.encode, compiled.decode, checker.check, E2EStatus.OK
        send, recv, frame_id, build = tx_in.send, rx_in.recv, compiled.frame_id, can.Message
        for k in range(n):
            send(build(arbitration_id=frame_id, data=encode(ordered, k), is_extended_id=False))
            msg = recv(timeout=0.0)
            data = bytes(msg.data)
            if check(data) is ok:
                decode(data)
            else:
                bad["n"] += 1

    def run_plain(n: int) -> None:
        data = {**values, E2E_CRC_SIGNAL: 0, E2E_COUNTER_SIGNAL: 0}
        encode, decode, send, recv = message.encode, message.decode, tx_v.send, rx_v.recv
        frame_id, build = message.frame_id, can.Message
        for _ in range(n):
            send(build(arbitration_id=frame_id, data=encode(data), is_extended_id=False))
            msg = recv(timeout=0.0)
            if msg is None:
                bad["n"] += 1
            else:
                decode(msg.data)

    def close() -> None:
        for bus in (tx_in, rx_in, tx_v, rx_v):
            bus.shutdown()

    paths = [("compiled", run_compiled), ("cantools", run_cantools), ("struct baseline", run_struct),
             ("full path, in-process bus", run_inproc), ("plain python-can + cantools", run_plain)]
    return paths, bad, close


# Each ratio: (numerator path, denominator path, what is wanted of it).
RATIOS = [("compiled", "cantools", None), ("compiled", "struct baseline", 1.0),
          ("full path, in-process bus", "plain python-can + cantools", 1.0)]


def compare(db, n: int, repeat: int) -> list[dict]:
    """Frames/s of every compared path, per message. The passes of the paths alternate (one
    pass of each in turn, ``repeat`` rounds), so a change of the machine's load hits all."""
    rows = []
    for name, values in MESSAGES.items():
        paths, bad, close = _comparison_paths(db, name, values)
        try:
            times: dict[str, list[float]] = {label: [] for label, _ in paths}
            for label, fn in paths:
                fn(n)  # untimed
            for _ in range(repeat):
                for label, fn in paths:
                    t0 = time.perf_counter()
                    fn(n)
                    times[label].append((time.perf_counter() - t0) / n)
        finally:
            close()
        if bad["n"]:
            raise RuntimeError(f"{name}: {bad['n']} frames were lost or not OK in the comparison")
        for label, _ in paths:
            best, median = min(times[label]), statistics.median(times[label])
            rows.append({"message": name, "path": label, "us_best": best * 1e6, "us_median": median * 1e6,
                         "fps": 1.0 / best, "fps_median": 1.0 / median})
    return rows


def format_comparison(rows: list[dict]) -> str:
    lines = ["| message | path | us/frame best | us/frame median | frames/s (best) |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['message']} | {r['path']} | {r['us_best']:.2f} | {r['us_median']:.2f} | {r['fps']:,.0f} |")
    lines.append("")
    for name in MESSAGES:
        fps = {r["path"]: r for r in rows if r["message"] == name}
        for top, bottom, wanted in RATIOS:
            best = fps[top]["fps"] / fps[bottom]["fps"]
            median = fps[top]["fps_median"] / fps[bottom]["fps_median"]
            verdict = "" if wanted is None else f"; {'meets' if best >= wanted else 'misses'} >= {wanted:g}x"
            lines.append(f"ratio: {name}: {top} / {bottom} = {best:.2f}x (best), {median:.2f}x (median){verdict}")
    return "\n".join(lines)


def format_limits(limits: list[dict]) -> str:
    lines = [
        "| message | id | DLC | bits unstuffed | bits worst-case stuffed | bits exact (these frames, 16 counters) "
        "| frames/s at 1 Mbit/s, worst case | unstuffed | exact, longest of these |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for L in limits:
        lines.append(
            f"| {L['message']} | 0x{L['frame_id']:03X} | {L['dlc']} | {L['bits_unstuffed']} | {L['bits_worst']} | "
            f"{L['bits_exact_min']}-{L['bits_exact_max']} | {L['fps_worst']:,.0f} | {L['fps_unstuffed']:,.0f} | "
            f"{L['fps_exact']:,.0f} |"
        )
    return "\n".join(lines)


def format_table(rows: list[dict]) -> str:
    lines = [
        "| message | path | us/frame best | us/frame median | frames/s | x bus limit (worst case) "
        "| x bus limit (exact) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['message']} | {r['path']} | {r['us_best']:.2f} | {r['us_median']:.2f} | {r['fps']:,.0f} | "
            f"{r['x_worst']:.1f} | {r['x_exact']:.1f} |"
        )
    return "\n".join(lines)


def parse_args(argv=None):
    return timing_args("python -m bench.codec", __doc__.splitlines()[0], "frames",
                       (QUICK_FRAMES, QUICK_REPEAT), (DEFAULT_FRAMES, DEFAULT_REPEAT), argv)


def main(argv=None, out=None) -> tuple[list[dict], list[dict]]:
    """Run the benchmark, print the report, return (bus limits, rows)."""
    out = out or sys.stdout
    args = parse_args(argv)
    for line in header_lines("Codec: encode + E2E + decode against the 1 Mbit/s classic-CAN limit",
                             command_line("bench.codec", argv),
                             f"python-can {can.__version__}, cantools {cantools.__version__}"):
        print(line, file=out)
    print(f"{args.frames} frames per pass, best and median of {args.repeat} passes after one untimed pass",
          file=out)
    db = load_database()
    warm_up(0.1 if args.quick else 0.5)
    limits, rows = measure(db, args.frames, args.repeat)
    print(file=out)
    print(format_limits(limits), file=out)
    print(file=out)
    print("Bits per frame: SOF through CRC (34 + 8 DLC, stuffable) + CRC delimiter, ACK slot and delimiter, "
          "EOF 7, interframe space 3; worst case adds floor((34 + 8 DLC - 1) / 4) stuff bits (135 bits for "
          "DLC 8); exact: these frames' real CRC-15 and stuffing.", file=out)
    print(file=out)
    print(format_table(rows), file=out)
    print(file=out)
    print("x bus limit: software frames/s over the frames/s a saturated 1 Mbit/s bus carries (worst-case "
          "stuffed; exact: the longest of these frames), same run.", file=out)
    for name in MESSAGES:
        r = next(r for r in rows if r["message"] == name and r["path"] == "encode + protect + check + decode")
        verdict = "meets" if r["x_worst"] >= TARGET_RATIO else "misses"
        print(f"target: {name}: the codec sustains {r['x_worst']:.1f}x the worst-case bus limit; "
              f"{verdict} the {TARGET_RATIO:g}x target", file=out)
    print(file=out)
    print("Pipelines side by side (one frame: encode + E2E protect + check + decode; full paths add the bus):",
          file=out)
    print(format_comparison(compare(db, args.frames, args.repeat)), file=out)
    print(NOISE_NOTE, file=out)
    return limits, rows


if __name__ == "__main__":
    main()
