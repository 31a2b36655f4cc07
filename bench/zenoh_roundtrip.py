"""Zenoh I/O round trip, plant -> runtime -> plant, on loopback, between two processes.

The plant side (this process) sends its sensor, feedback and heartbeat frames through
``runtime.zenoh_bus.ZenohBus`` (one Zenoh sample per node and cycle, ``batch_cycles``) and
waits for the actuator frame; the runtime side (a child process) runs the real runtime cycle on
each arrival: ``CanIO.read`` (waiting for the sensor frame), ``Supervisor.update`` and
``CanIO.write`` (actuator, status and heartbeat frames, published as one sample). Measured: the
plant's wall time from sending its frames (after its integration step, which is not counted) to
holding the actuator frame.

Baseline, same run, same two processes, same Zenoh sessions and endpoints, in blocks of ten
rounds taken in turn with the measured path's: a bare ping-pong of one payload the size of the
plant's cycle sample at the same priority, with a subscriber callback on each side. The ratio
says what fieldloop's framing and the runtime cycle add on top of Zenoh itself. Target: the
round trip within 2x the bare one. A reference row, taken in the same blocks: the same echo
sent from a Python thread that a callback hands the ping to, instead of from Zenoh's callback:
what a second thread hop costs (a cycle thread fed by callbacks has it; ZenohBus's reader, which
waits on Zenoh's channel itself, has not). A second reference row: the bare ping-pong
with the plant's integration step before each round, as every framed round has it: the runtime
process idle meanwhile and the plant's caches filled with the integration, what a round that
starts so costs Zenoh itself.

    python -m bench.zenoh_roundtrip [--rounds 2000] [--quick]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from bench.machine import header_lines
from fieldloop.process_bench import free_port

BENCH = "rtt"
ACTUATORS = 0x200  # BoilerActuators, the runtime's answer


def _percentiles(samples_s: list[float]) -> dict:
    a = np.array(samples_s) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()), "n": int(a.size)}


# --- the runtime side (child process) -----------------------------------------------------------

def responder(endpoint: str, rounds: int) -> None:
    import zenoh

    from protocol.database import load_database
    from runtime.zenoh_bus import ZenohBus
    from runtime.zenoh_link import peer_config

    session = zenoh.open(peer_config(connect=[endpoint]))
    # Baseline: echo every ping as a pong, from Zenoh's callback.
    pong = session.declare_publisher(f"fieldloop/{BENCH}/bare/pong", priority=zenoh.Priority.REAL_TIME)
    sub = session.declare_subscriber(f"fieldloop/{BENCH}/bare/ping", lambda s: pong.put(s.payload))
    # Reference: the same echo from a thread that a callback hands the ping to (a second thread hop).
    hop = _HopEcho(session)
    db = load_database()
    answer_arrivals(ZenohBus(session, db, BENCH, "Runtime", batch_cycles=True), db, rounds, _with_controller)
    sub.undeclare()
    hop.close()
    session.close()


def answer_arrivals(bus, db, rounds: int, with_controller: Callable[[int], bool],
                    stamp: Callable[[str], None] = lambda step: None) -> None:
    """The boiler PI runtime on ``bus`` (the boiler DBC ``db``), a cycle per arrival of the plant's frames, ``rounds``
    of them (``with_controller(k)``: cycle ``k`` runs the supervisor's update, else it sends the
    last command again); ``stamp`` is told when a cycle's read (``read_out``) and update
    (``update_out``) are done. Prints ``ready`` first, for the parent.

    The executor paces cycles by deadlines; this side answers each arrival, so it runs the
    executor's cycle (read, update, write) itself, on the runtime's own adapter and supervisor."""
    from protocol.coefficients import load_coefficients
    from runtime.runtime import Runtime

    runtime = Runtime(bus, db, {"pi": load_coefficients("examples/boiler_pi.json", db=db)}, rounds)
    rio, sup, io = runtime.io_map, runtime.supervisor, runtime.io
    y, fb = np.zeros(len(rio.inputs)), np.zeros(len(rio.outputs))
    fb_ok = np.zeros(len(rio.outputs), dtype=bool)
    print("ready", flush=True)
    k = 0
    deadline = time.monotonic() + 600.0
    u = np.array(sup.u)
    while k < rounds and time.monotonic() < deadline:
        io.read(y, fb, wait_s=5.0)
        if not io.input_valid.any():
            continue
        stamp("read_out")
        if with_controller(k):
            u = sup.update(k, y, io.input_valid, io.input_integrity_error, io.input_timeout, fb,
                           io.feedback_valid(fb_ok))
            stamp("update_out")
        io.write(u, sup.modes, sup.faults, k)  # without the controller: the last command again
        k += 1


class _HopEcho:
    """Echoes ``bare-hop/ping`` as ``bare-hop/pong`` from a Python thread of its own."""

    def __init__(self, session):
        import zenoh

        self._ready = threading.Condition()
        self._pending: list[bytes] = []
        self._stop = False
        self._pong = session.declare_publisher(f"fieldloop/{BENCH}/bare-hop/pong", priority=zenoh.Priority.REAL_TIME)
        self._sub = session.declare_subscriber(f"fieldloop/{BENCH}/bare-hop/ping", self._on_ping)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_ping(self, sample) -> None:
        with self._ready:
            self._pending.append(sample.payload.to_bytes())
            self._ready.notify()

    def _run(self) -> None:
        while True:
            with self._ready:
                self._ready.wait_for(lambda: self._pending or self._stop)
                if self._stop:
                    return
                payload = self._pending.pop(0)
            self._pong.put(payload)

    def close(self) -> None:
        with self._ready:
            self._stop = True
            self._ready.notify()
        self._thread.join(2.0)
        self._sub.undeclare()
        self._pong.undeclare()


# --- the plant side (this process) ------------------------------------------------------------------

def measure(rounds: int) -> dict:
    import zenoh

    from protocol.database import load_database
    from runtime.zenoh_bus import ZenohBus
    from runtime.zenoh_link import peer_config
    from simplant.node import PlantNode

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(peer_config(listen=[endpoint]))
    child = subprocess.Popen([sys.executable, "-m", "bench.zenoh_roundtrip", "--responder", endpoint,
                              "--rounds", str(2 * rounds)], stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the runtime side did not start")
        db = load_database()
        bus = ZenohBus(session, db, BENCH, "Plant", batch_cycles=True)
        plant = PlantNode(bus, db)
        size = plant_sample_bytes(db)
        bare, hop = _Bare(session, "bare", size), _Bare(session, "bare-hop", size)
        deadline = time.monotonic() + 10.0
        while not (bus.matched() and bare.matched() and hop.matched()) and time.monotonic() < deadline:
            time.sleep(0.005)  # declarations reach both peers
        paths: dict[str, list[float]] = {"bare": [], "bare_hop": [], "bare_gap": [], "frames": [], "fieldloop": []}
        t = 0.0

        def integrate() -> None:  # the plant's integration step, which no round counts
            nonlocal t
            t += 6.0
            plant.advance_to(t, send=False)

        # Blocks of every path in turn: a shared machine's load then weighs on all alike.
        for k0 in range(0, 2 * rounds, _BLOCK):
            n = min(_BLOCK, 2 * rounds - k0)
            if k0 % (2 * _BLOCK) == 0:  # a block of each bare path per two framed ones
                paths["bare"] += bare.rounds(min(_BLOCK, rounds - len(paths["bare"])))
                paths["bare_hop"] += hop.rounds(min(_BLOCK, rounds - len(paths["bare_hop"])))
                paths["bare_gap"] += bare.rounds(min(_BLOCK, rounds - len(paths["bare_gap"])), integrate)
            framed = paths["fieldloop" if _with_controller(k0) else "frames"]
            for _ in range(n):
                integrate()
                start = time.perf_counter()
                plant.advance_to(t)  # no time to integrate: only the sensor, feedback, heartbeat frames
                if not bus.wait_frame(ACTUATORS, 5.0):  # left queued: the plant takes it at its next exchange
                    raise RuntimeError("no actuator frame within 5 s")
                framed.append(time.perf_counter() - start)
        child.wait(30.0)
        bare.close()
        hop.close()
        bus.shutdown()
    finally:
        if child.poll() is None:
            child.kill()
        session.close()
    return {"sample_bytes": size, **{name: _percentiles(samples) for name, samples in paths.items()}}


_BLOCK = 10
TARGET_RATIO = 2.0


def plant_sample_bytes(db) -> int:
    """The size of the boiler plant's cycle sample: every frame the plant sends in one exchange
    (sensors, feedback, heartbeat) in one sample (protocol.zenoh_sample)."""
    from protocol.zenoh_sample import encode_cycle

    frames = [(m.frame_id, bytes(m.length)) for m in db.messages if "Plant" in m.senders]
    return len(encode_cycle(f"fieldloop/{BENCH}/plant/cycle", 0, frames))


def _with_controller(k: int) -> bool:
    """Round ``k`` runs the supervisor's update (odd blocks); even blocks send the frames
    through CanIO without it, which isolates what the Zenoh framing costs."""
    return (k // _BLOCK) % 2 == 1


class _Bare:
    """The baseline: one payload the size of a cycle sample, echoed by the other process, with
    the same publisher priority as plant I/O; ``name`` ``bare``: echoed from Zenoh's callback,
    ``bare-hop``: from a thread waiting for it (:class:`_HopEcho`)."""

    def __init__(self, session, name: str, size: int):
        import zenoh

        self._payload = bytes(size)
        self._got = threading.Event()
        self._sub = session.declare_subscriber(f"fieldloop/{BENCH}/{name}/pong", lambda s: self._got.set())
        self._ping = session.declare_publisher(f"fieldloop/{BENCH}/{name}/ping", priority=zenoh.Priority.REAL_TIME)

    def rounds(self, n: int, before: Callable[[], None] = lambda: None) -> list[float]:
        """``n`` round trips, each after ``before()`` (not timed), in s."""
        payload = self._payload
        out = []
        for _ in range(n):
            before()
            self._got.clear()
            start = time.perf_counter()
            self._ping.put(payload)
            if not self._got.wait(5.0):
                raise RuntimeError("no pong within 5 s")
            out.append(time.perf_counter() - start)
        return out

    def matched(self) -> bool:
        return self._ping.matching_status.matching

    def close(self) -> None:
        self._sub.undeclare()
        self._ping.undeclare()


def report(result: dict, command: str, out=sys.stdout) -> None:
    for line in header_lines("Zenoh I/O round trip, plant -> runtime -> plant (two processes, loopback)", command):
        print(line, file=out)
    print("", file=out)
    print("| path | rounds | p50 us | p99 us | max us | p50 / bare | p99 / bare |", file=out)
    print("|---|---|---|---|---|---|---|", file=out)
    bare = result["bare"]
    for name, label in (("bare", f"bare Zenoh ping-pong, {result['sample_bytes']} B (baseline)"),
                        ("bare_hop", "the same, echoed from a thread a callback hands the ping to (reference)"),
                        ("bare_gap", "the bare ping-pong, each after the plant's integration step (reference)"),
                        ("frames", "sensor frames -> CanIO read, write -> actuator frame (no controller step)"),
                        ("fieldloop", "sensor frames -> runtime cycle -> actuator frame (ZenohBus)")):
        r = result[name]
        print(f"| {label} | {r['n']} | {r['p50_us']:.0f} | {r['p99_us']:.0f} | {r['max_us']:.0f} | "
              f"{r['p50_us'] / bare['p50_us']:.2f} | {r['p99_us'] / bare['p99_us']:.2f} |", file=out)
    print("", file=out)
    for name, what in (("frames", "the frames alone"), ("fieldloop", "the whole runtime cycle")):
        ratio = result[name]["p50_us"] / bare["p50_us"]
        print(f"target: round trip p50 within {TARGET_RATIO:g}x the bare ping-pong's, {what}: {ratio:.2f}x: "
              f"{'met' if ratio <= TARGET_RATIO else 'not met'}", file=out)
    hop = result["bare_hop"]["p50_us"]
    print(f"reference: the whole runtime cycle against the echo with a thread hop: "
          f"{result['fieldloop']['p50_us'] / hop:.2f}x (the hop alone: {hop / bare['p50_us']:.2f}x the bare echo)",
          file=out)
    gap = result["bare_gap"]["p50_us"]
    print(f"reference: the whole runtime cycle against the bare ping-pong after the integration step: "
          f"{result['fieldloop']['p50_us'] / gap:.2f}x (that ping-pong alone: {gap / bare['p50_us']:.2f}x "
          f"the bare one)",
          file=out)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2000)
    parser.add_argument("--quick", action="store_true", help="50 rounds (CI: the script cannot rot)")
    parser.add_argument("--responder", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    rounds = 50 if args.quick else args.rounds
    if args.responder:
        responder(args.responder, rounds)
        return
    command = "python -m bench.zenoh_roundtrip" + (" --quick" if args.quick else f" --rounds {rounds}")
    report(measure(rounds), command)


if __name__ == "__main__":
    main()
