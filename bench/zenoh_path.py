"""Where a Zenoh plant I/O round trip's time goes: stamps along the path, in both processes.

The same two processes as :mod:`bench.zenoh_roundtrip` (the plant here, the runtime cycle in a
child), every round with the controller step. Each process stamps its steps on
``time.perf_counter`` (CLOCK_MONOTONIC on Linux: one clock for every process of the host, so a
stamp in one process can be subtracted from one in the other): the plant's exchange and its
put, the runtime's reading of the sample (once its wait on the Zenoh channel has returned it),
the rest of its read, its update and write and its put, the plant's reading of the answer and
the rest of its wait. Printed: the median of each segment over the rounds (the first tenth left
out), and their sum against the median round trip.

The stamps come from a ZenohBus that times its put and its reading of each sample
(:class:`_StampedBus`) and from the loops below; each costs a ``perf_counter`` call and an
append (~0.2 us), so the round trip here is a little longer than :mod:`bench.zenoh_roundtrip`'s.
Linux only (the shared monotonic clock).

    python -m bench.zenoh_path [--rounds 1500] [--quick]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench.machine import header_lines
from fieldloop.process_bench import free_port
from bench.zenoh_roundtrip import ACTUATORS, BENCH, answer_arrivals
from runtime.zenoh_bus import ZenohBus

# (segment, from stamp, to stamp, the process each stamp is taken in: p plant, r runtime)
SEGMENTS = (
    ("plant: the exchange before its put", "p:start", "p:put_in"),
    ("plant: the put", "p:put_in", "p:put_out"),
    ("wire to the runtime, to its reader holding the sample", "p:put_out", "r:take_in"),
    ("runtime: the sample's frames", "r:take_in", "r:take_out"),
    ("runtime: the rest of CanIO.read", "r:take_out", "r:read_out"),
    ("runtime: Supervisor.update", "r:read_out", "r:update_out"),
    ("runtime: CanIO.write up to its put", "r:update_out", "r:put_in"),
    ("runtime: the put", "r:put_in", "r:put_out"),
    ("wire to the plant, to its reader holding the sample", "r:put_out", "p:take_in"),
    ("plant: the sample's frames", "p:take_in", "p:take_out"),
    ("plant: the rest of its wait", "p:take_out", "p:got"),
)


class _StampedBus(ZenohBus):
    """A ZenohBus that stamps its puts and its reading of each sample into ``stamps``."""

    def __init__(self, stamps: dict[str, list[float]], *args, **kwargs):
        self._stamps = stamps
        super().__init__(*args, **kwargs)

    def end_of_cycle(self) -> None:
        t0 = time.perf_counter()
        super().end_of_cycle()
        self._stamps["put_in"].append(t0)
        self._stamps["put_out"].append(time.perf_counter())

    def _frames(self, entry, sample, unstamped, now):
        t0 = time.perf_counter()
        frames = super()._frames(entry, sample, unstamped, now)
        self._stamps["take_in"].append(t0)
        self._stamps["take_out"].append(time.perf_counter())
        return frames


def _stamps(*names: str) -> dict[str, list[float]]:
    return {name: [] for name in names}


def responder(endpoint: str, rounds: int, out: str) -> None:
    """The runtime side: the runtime's cycle on every arrival, stamped; the stamps to ``out``."""
    import zenoh

    from protocol.database import load_database
    from runtime.zenoh_link import peer_config

    stamps = _stamps("take_in", "take_out", "read_out", "update_out", "put_in", "put_out")
    session = zenoh.open(peer_config(connect=[endpoint]))
    db = load_database()
    answer_arrivals(_StampedBus(stamps, session, db, BENCH, "Runtime", batch_cycles=True), db, rounds,
                    lambda k: True, lambda step: stamps[step].append(time.perf_counter()))
    session.close()
    with open(out, "w", encoding="utf-8") as fh:
        json.dump(stamps, fh)


def measure(rounds: int, scratch: str) -> dict[str, list[float]]:
    """The plant side; returns every stamp of both processes, ``p:``/``r:`` prefixed."""
    import zenoh

    from protocol.database import load_database
    from runtime.zenoh_link import peer_config
    from simplant.node import PlantNode

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stamps = _stamps("start", "put_in", "put_out", "take_in", "take_out", "got")
    session = zenoh.open(peer_config(listen=[endpoint]))
    child = subprocess.Popen([sys.executable, "-m", "bench.zenoh_path", "--responder", endpoint, "--out", scratch,
                              "--rounds", str(rounds)], stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the runtime side did not start")
        db = load_database()
        bus = _StampedBus(stamps, session, db, BENCH, "Plant", batch_cycles=True)
        plant = PlantNode(bus, db)
        deadline = time.monotonic() + 10.0
        while not bus.matched() and time.monotonic() < deadline:
            time.sleep(0.005)
        t = 0.0
        for _ in range(rounds):
            t += 6.0
            plant.advance_to(t, send=False)  # the plant's integration is not part of the trip
            stamps["start"].append(time.perf_counter())
            plant.advance_to(t)
            if not bus.wait_frame(ACTUATORS, 5.0):
                raise RuntimeError("no actuator frame within 5 s")
            stamps["got"].append(time.perf_counter())
        child.wait(30.0)
        bus.shutdown()
    finally:
        if child.poll() is None:
            child.kill()
        session.close()
    with open(scratch, encoding="utf-8") as fh:
        runtime = json.load(fh)
    return {**{f"p:{k}": v for k, v in stamps.items()}, **{f"r:{k}": v for k, v in runtime.items()}}


def segments(stamps: dict[str, list[float]]) -> list[tuple[str, float]]:
    """(segment, median us) per segment, and the round trip last (the first tenth left out)."""
    n = min(len(v) for v in stamps.values())
    if n < 2:
        raise RuntimeError("too few rounds stamped")
    keep = slice(n // 10, n)
    column = {name: np.array(v[:n])[keep] for name, v in stamps.items()}
    rows = [(label, float(np.median(column[b] - column[a])) * 1e6) for label, a, b in SEGMENTS]
    rows.append(("round trip (start to got)", float(np.median(column["p:got"] - column["p:start"])) * 1e6))
    return rows


def report(rows: list[tuple[str, float]], rounds: int, command: str, out=sys.stdout) -> None:
    for line in header_lines("Zenoh plant I/O round trip, segment by segment (two processes, loopback)", command):
        print(line, file=out)
    print("", file=out)
    print(f"| segment ({rounds} rounds) | median us |", file=out)
    print("|---|---|", file=out)
    for label, us in rows:
        print(f"| {label} | {us:.1f} |", file=out)
    total = sum(us for _, us in rows[:-1])
    print("", file=out)
    print(f"sum of the segments' medians {total:.0f} us against the median round trip {rows[-1][1]:.0f} us", file=out)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1500)
    parser.add_argument("--quick", action="store_true", help="50 rounds (CI: the script cannot rot)")
    parser.add_argument("--responder", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    rounds = 50 if args.quick else args.rounds
    if args.responder:
        responder(args.responder, rounds, args.out)
        return
    with tempfile.TemporaryDirectory() as scratch:
        stamps = measure(rounds, f"{scratch}/runtime.json")
    command = "python -m bench.zenoh_path" + (" --quick" if args.quick else f" --rounds {rounds}")
    report(segments(stamps), rounds, command)


if __name__ == "__main__":
    main()
