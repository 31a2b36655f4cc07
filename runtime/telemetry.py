"""Per-cycle telemetry over Zenoh, off the cycle thread.

The cycle thread only copies the cycle's numbers into a preallocated ring (a few ``copyto``
calls, no allocation, no encoding, no I/O); a publisher thread encodes whatever rows are new
as JSON and puts one sample per cycle on ``fieldloop/<bench>/runtime/telemetry``::

    {"k": 1201, "t": 7206.0, "lateness_s": 3.1e-05, "compute_s": ..., "io_s": ...,
     "y": {"DrumLevel": 1.0, ...}, "valid": {...}, "u": {"FeedwaterFlow": 55.27, ...},
     "modes": {"FeedwaterFlow": "AUTO", ...}, "faults": {"FeedwaterFlow": [], ...},
     "integrity_errors": 0, "timeouts": 0}

If the publisher falls behind by more than the ring, the oldest rows are dropped and counted
(``dropped``): telemetry never slows the loop. It encodes a few rows per hold of the
interpreter lock (about 50 us a row here) and pauses after each group
(:func:`runtime.lock_pacing.pause_until_next`): a 1 kHz loop's 20 rows at once held it for
about a millisecond, which the cycle thread, woken meanwhile, waited for.
"""

from __future__ import annotations

import json
import math
import threading

import numpy as np

from protocol import keys
from runtime.io_map import RuntimeIo
from runtime.lock_pacing import pause_until_next
from runtime.modes import Fault, LoopMode

_ROWS_PER_HOLD = 2  # rows encoded and put per hold of the interpreter lock


def telemetry_key(bench: str) -> str:
    return keys.key(bench, keys.RUNTIME_NODE, "telemetry")


class TelemetryRing:
    """Fixed rows written by the cycle thread, read by the publisher thread."""

    def __init__(self, io: RuntimeIo, capacity: int = 512):
        p, m = len(io.inputs), len(io.outputs)
        self.capacity = capacity
        self.scalars = np.zeros((capacity, 7))  # k, t, lateness, compute, io, integrity, timeouts
        self.y = np.zeros((capacity, p))
        self.valid = np.zeros((capacity, p), dtype=bool)
        self.u = np.zeros((capacity, m))
        self.modes = np.zeros((capacity, m), dtype=np.int8)
        self.faults = np.zeros((capacity, m), dtype=np.int64)
        self.head = 0  # rows written so far (monotonic); the writer's only shared variable

    def record(self, k, t, lateness, compute, io_s, y, valid, u, modes, faults, integrity, timeouts) -> None:
        r = self.head % self.capacity
        s = self.scalars[r]
        s[0], s[1], s[2], s[3], s[4], s[5], s[6] = k, t, lateness, compute, io_s, integrity, timeouts
        np.copyto(self.y[r], y)
        np.copyto(self.valid[r], valid)
        np.copyto(self.u[r], u)
        np.copyto(self.modes[r], modes)
        np.copyto(self.faults[r], faults)
        self.head += 1  # published last: a reader never sees a half-written row as new


class TelemetryPublisher:
    """Drains a :class:`TelemetryRing` onto Zenoh from its own thread."""

    def __init__(self, session, bench: str, io: RuntimeIo, ring: TelemetryRing, period_s: float = 0.02):
        self._pub = session.declare_publisher(telemetry_key(bench))
        self._io, self._ring, self._period = io, ring, period_s
        self._inputs = [n.split(".", 1)[1] for n in io.inputs]
        self._outputs = [io.loop_label(j) for j in range(len(io.outputs))]
        self._next = 0
        self.dropped = 0
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._flush(final=True)
        self._pub.undeclare()

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self._flush()

    def _flush(self, final: bool = False) -> None:
        """Publish the rows written since the last flush; ``final``: at once, without pauses."""
        ring = self._ring
        head = ring.head
        if head - self._next > ring.capacity:
            self.dropped += head - self._next - ring.capacity
            self._next = head - ring.capacity
        while self._next < head:
            row = self._row(self._next % ring.capacity)
            if ring.head - self._next > ring.capacity:
                self.dropped += 1  # the writer lapped this row while it was read: torn, skip it
            else:
                self._pub.put(json.dumps(row))
                self.published += 1
            self._next += 1
            if not final and self._next % _ROWS_PER_HOLD == 0 and self._next < head:
                pause_until_next(self._head, ring.head)

    def _head(self) -> int:
        return self._ring.head

    def _row(self, r: int) -> dict:
        ring = self._ring
        k, t, lateness, compute, io_s, integrity, timeouts = ring.scalars[r].tolist()
        return {
            "k": int(k), "t": t, "lateness_s": lateness, "compute_s": compute, "io_s": io_s,
            "y": {n: _finite(v) for n, v in zip(self._inputs, ring.y[r].tolist())},
            "valid": {n: bool(v) for n, v in zip(self._inputs, ring.valid[r].tolist())},
            "u": {n: _finite(v) for n, v in zip(self._outputs, ring.u[r].tolist())},
            "modes": {n: LoopMode(int(v)).name for n, v in zip(self._outputs, ring.modes[r].tolist())},
            "faults": {n: Fault.names(int(v)) for n, v in zip(self._outputs, ring.faults[r].tolist())},
            "integrity_errors": int(integrity), "timeouts": int(timeouts),
        }


def _finite(v: float):
    return v if math.isfinite(v) else None  # JSON has no NaN
