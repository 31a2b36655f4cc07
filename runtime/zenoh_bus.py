"""Plant I/O over Zenoh, behind python-can's bus interface: the same frames, other wires.

``ZenohBus`` is what ``--bus zenoh`` gives the runtime's CAN adapter and the plant node instead
of a CAN bus, so neither changes: every frame a node sends is one Zenoh sample on
``fieldloop/<bench>/<node>/<Message>`` (protocol.keys.frame_key) carrying the frame's bytes as
its sender protected them (protocol.zenoh_sample: why bytes, not values), and every sample of
another node's message is handed to ``recv`` as that frame. The receiver's E2E checks
(CRC under the data ID, alive counter, timeout, freshness, signal ranges) therefore apply
exactly as on CAN. A sample that fails its own check (size, CRC over key and payload, version,
length, a frame ID that is not its key's message) is counted in ``bad_samples`` and, for an
E2E-protected message, handed on as a frame of that message with no data, which the E2E check
refuses as BAD_LENGTH: the receiver counts an integrity error on that message's loops, as for
a damaged frame on CAN. A bad sample of an unprotected message (SYNC, heartbeat) is dropped.

One publisher per message the node sends and one subscriber per message it receives, declared
up front: no key is built, looked up or matched per frame. Plant I/O is published at
``REAL_TIME`` priority, so the runtime's telemetry on the same session never queues ahead of
it. The receive queue is bounded (:data:`QUEUE_FRAMES`): a flooding peer costs the oldest
frames (``overflowed``), never the receiver's memory.

Zenoh runs in peer mode with explicit endpoints (runtime.zenoh_link.ZenohSettings: a plain
peer, or mutual TLS with access control), or as a client of a router. The access control admits
plant I/O by these keys: the plant's frames under ``fieldloop/<bench>/plant/``, the runtime's
under ``fieldloop/<bench>/runtime/`` (the DBC's node names, lower case; runtime.zenoh_link.SENDS).
"""

from __future__ import annotations

import collections
import threading
import time

import can
import zenoh

from protocol import keys
from protocol.database import e2e_data_id
from protocol.zenoh_sample import MAX_SAMPLE_LENGTH, SampleError, decode_frame, encode_frame, key_crc

QUEUE_FRAMES = 1024  # about 170 cycles of the boiler's six frames: far more than a reader ever lags


class _Outgoing:
    __slots__ = ("key", "prefix", "publisher", "seq")

    def __init__(self, session: zenoh.Session, key: str):
        self.key, self.prefix = key, key_crc(key)
        self.publisher = session.declare_publisher(key, priority=zenoh.Priority.REAL_TIME)
        self.seq = 0


class _Incoming:
    __slots__ = ("key", "prefix", "frame_id", "extended", "protected", "last_seq")

    def __init__(self, key: str, message):
        self.key, self.prefix = key, key_crc(key)
        self.frame_id, self.extended = message.frame_id, message.is_extended_frame
        self.protected = e2e_data_id(message) is not None
        self.last_seq: int | None = None


class ZenohBus:
    """One node's plant I/O over Zenoh (duck-types the parts of ``can.BusABC`` that CanIO and
    the plant node use: ``send``, ``recv``, ``shutdown``)."""

    def __init__(self, session: zenoh.Session, db, bench: str, node: str, wakeup: threading.Condition | None = None,
                 wake_on: frozenset[int] | None = None):
        """``node``: this node's name in the DBC (``Plant``, ``Runtime``); it publishes the
        messages the DBC says it sends and receives those every other node sends. ``wakeup``:
        notified on every frame received (default: one of its own); buses sharing one let a
        single thread wait for whichever of them has news. ``wake_on``: notify only for frames
        with these IDs (None: every frame; what the others are, a waiter does not wait for)."""
        self.node = node
        self._ready = wakeup if wakeup is not None else threading.Condition()
        self._wake_on = wake_on
        self._queue: collections.deque[can.Message] = collections.deque()
        self._out: dict[int, _Outgoing] = {}
        self._subscribers: list = []
        self.bad_samples = 0  # refused by their own check (protocol.zenoh_sample)
        self.lost_samples = 0  # gaps in a sender's 32-bit counter
        self.overflowed = 0  # frames dropped from a full receive queue
        try:
            for m in db.messages:
                if node in m.senders:
                    self._out[m.frame_id] = _Outgoing(session, keys.frame_key(bench, node.lower(), m.name))
                for sender in (m.senders if node not in m.senders else ()):
                    entry = _Incoming(keys.frame_key(bench, sender.lower(), m.name), m)
                    self._subscribers.append(session.declare_subscriber(entry.key, self._receiver(entry)))
        except BaseException:
            self.shutdown()  # what was declared so far
            raise

    # --- python-can side ----------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        out = self._out.get(msg.arbitration_id)
        if out is None:
            raise can.CanError(f"{self.node} does not send frame 0x{msg.arbitration_id:X} in this DBC")
        out.seq = (out.seq + 1) & 0xFFFFFFFF
        try:
            payload = encode_frame(out.key, msg.arbitration_id, out.seq, bytes(msg.data), out.prefix)
        except SampleError as exc:
            raise can.CanError(str(exc)) from exc
        out.publisher.put(payload)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        with self._ready:
            if not self._queue and timeout:
                self._ready.wait_for(lambda: bool(self._queue), timeout)
            return self._queue.popleft() if self._queue else None

    def holds(self, *frame_ids: int) -> bool:
        """True if a frame of each of ``frame_ids`` is queued (not taken: ``recv`` still gets it)."""
        with self._ready:
            return all(any(m.arbitration_id == frame_id for m in self._queue) for frame_id in frame_ids)

    def wait_frame(self, frame_id: int, timeout: float) -> bool:
        """Wait up to ``timeout`` (wall, s) until a frame with ``frame_id`` is queued, and leave
        it there for ``recv``: True if one is (a lock-stepped peer waits for the answer to its
        last frames so)."""
        with self._ready:
            return self._ready.wait_for(lambda: self.holds(frame_id), timeout)

    def matched(self) -> bool:
        """True once every message this node sends has a subscriber somewhere (a peer that
        starts exchanging before then loses its first frames)."""
        return all(out.publisher.matching_status.matching for out in self._out.values())

    def shutdown(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
        for out in self._out.values():
            out.publisher.undeclare()
        self._subscribers, self._out = [], {}

    # --- Zenoh side (its threads) -------------------------------------------------------------

    def _receiver(self, entry: _Incoming):
        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload
            try:
                if len(payload) > MAX_SAMPLE_LENGTH:  # refused before it is copied out of Zenoh
                    raise SampleError(entry.key, "size", f"sample of {len(payload)} bytes, at most "
                                                         f"{MAX_SAMPLE_LENGTH}")
                frame = decode_frame(entry.key, payload.to_bytes(), entry.frame_id, entry.prefix)
            except SampleError:
                with self._ready:
                    self.bad_samples += 1
                    if entry.protected:
                        self._put(entry, b"")
                return
            with self._ready:
                if entry.last_seq is not None:
                    gap = (frame.seq - entry.last_seq) & 0xFFFFFFFF
                    if 1 < gap < 0x80000000:
                        self.lost_samples += gap - 1
                entry.last_seq = frame.seq
                self._put(entry, frame.data)

        return on_sample

    def _put(self, entry: _Incoming, data: bytes) -> None:
        """Queue a frame (the caller holds ``_ready``)."""
        if len(self._queue) >= QUEUE_FRAMES:
            self._queue.popleft()
            self.overflowed += 1
        self._queue.append(can.Message(arbitration_id=entry.frame_id, data=data, is_extended_id=entry.extended,
                                       timestamp=time.time()))
        if self._wake_on is None or entry.frame_id in self._wake_on:
            self._ready.notify_all()
