"""Bus captures with python-can's own writers: every frame of a run, stamped in loop time.

The recorder is one more node on the bus that only listens. In virtual time it is drained
at every exchange, so the capture is complete and in bus order, and its timestamps are the
plant time of the exchange (a replay needs cycles, not wall-clock jitter). In wall time the
frames keep their reception timestamps. The writer follows the file suffix (``can.Logger``):
``.asc`` (Vector ASCII), ``.blf`` (Vector binary), ``.log`` (candump -L).
"""

from __future__ import annotations

import collections
import copy
import threading
import time
from pathlib import Path
from typing import Sequence

import can


class BusRecorder:
    """Writes everything the bus carries to one or more capture files."""

    def __init__(self, bus: can.BusABC, paths: Sequence[str | Path]):
        self.bus = bus
        self._writers = [can.Logger(str(p)) for p in paths]
        self.frames = 0
        self.last_t: float | None = None  # loop time of the last exchange (virtual time)

    def drain(self, t: float | None = None) -> None:
        """Write every frame waiting; stamp them with loop time ``t`` (s) when given."""
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            if t is not None:
                msg = copy.copy(msg)  # a received frame may be shared (runtime.inproc_bus): stamp a copy
                msg.timestamp = t
            self.write(msg)

    def write(self, msg: can.Message) -> None:
        for writer in self._writers:
            writer.on_message_received(msg)
        self.frames += 1

    def close(self) -> None:
        """Write what is left (stamped with the last exchange's loop time, if any) and close the
        files (the bus stays open: its owner shuts it)."""
        self.drain(self.last_t)
        for writer in self._writers:
            writer.stop()


class TappedBus:
    """A bus whose every received and sent frame is also captured, by a writer thread: the
    cycle thread only appends to a deque (python-can's writers format text, which is slow)."""

    def __init__(self, bus, paths: Sequence[str | Path]):
        self._bus = bus
        self._send_bytes = getattr(bus, "send_bytes", None)  # a bus that takes (ID, bytes) gets them so
        self._writers = [can.Logger(str(p)) for p in paths]
        self._pending: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)
        self._thread.start()
        self.frames = 0

    def recv(self, timeout: float | None = None):
        msg = self._bus.recv(timeout=timeout)
        if msg is not None:
            self._pending.append(msg)
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout=timeout)
        msg.timestamp = time.time()  # python-can leaves sent frames unstamped
        self._pending.append(msg)

    def send_bytes(self, arbitration_id: int, data: bytes) -> None:
        """A classic 11-bit data frame as (ID, bytes): sent as the wrapped bus takes it, captured
        as a message."""
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, timestamp=time.time())
        if self._send_bytes is not None:
            self._send_bytes(arbitration_id, data)
        else:
            self._bus.send(msg)
        self._pending.append(msg)

    def __getattr__(self, name):  # errors, reconnects, up, a batching bus's end_of_cycle... of the wrapped bus
        return getattr(self._bus, name)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self._flush()

    def _flush(self) -> None:
        while self._pending:
            msg = self._pending.popleft()
            for writer in self._writers:
                writer.on_message_received(msg)
            self.frames += 1

    def shutdown(self) -> None:
        self._stop.set()
        self._thread.join()
        self._flush()
        for writer in self._writers:
            writer.stop()
        self._bus.shutdown()
