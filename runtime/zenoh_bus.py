"""Plant I/O over Zenoh, behind python-can's bus interface: the same frames, other wires.

``ZenohBus`` is what ``--bus zenoh`` gives the runtime's CAN adapter and the plant node instead
of a CAN bus, so neither changes: the frames a node sends in one cycle go out as one Zenoh
sample on ``fieldloop/<bench>/<node>/cycle`` (protocol.keys.cycle_key) carrying each frame's ID
and bytes as its sender protected them (protocol.zenoh_sample: why bytes, not values), and
every frame of another node's sample that this node receives per the DBC is handed to ``recv``
as that frame. The receiver's E2E checks (CRC under the data ID, alive counter, timeout,
freshness, signal ranges) therefore apply exactly as on CAN. A sample that fails its own check
(size, CRC over key and payload, version, frame count, length, a frame ID its key's node does
not send) is counted in ``bad_samples`` and every E2E-protected message of that node this one
receives is handed on as a frame with no data, which the E2E check refuses as BAD_LENGTH: the
receiver counts an integrity error on those messages' loops, as for damaged frames on CAN.
Unprotected messages of a bad sample (SYNC, heartbeat) are dropped.

**Where a cycle ends.** Only the sender knows: with ``batch_cycles`` the bus gathers what
``send`` is given and puts it on the wire at :meth:`ZenohBus.end_of_cycle`
(runtime.bus.CycleBatchingBus), which the runtime's CAN adapter calls after its cycle's write
and its SYNC, and the plant node after each exchange's frames. Without it (the default) every
frame is a sample of its own at once, so a sender that never says where its cycles end loses
nothing. A batch never holds more than :data:`~protocol.zenoh_sample.MAX_FRAMES`: the frame
that fills it sends it.

One publisher (this node's cycle key) and one subscriber per other sending node, declared up
front: no key is built, looked up or matched per frame. Plant I/O is published at
``REAL_TIME`` priority, so the runtime's telemetry on the same session never queues ahead of
it. The receive queue is bounded (:data:`QUEUE_FRAMES` frames arrived and as many that
``holds`` has looked at): a flooding peer costs the oldest frames (``overflowed``), never the
receiver's memory.

Zenoh runs in peer mode with explicit endpoints (runtime.zenoh_link.ZenohSettings: a plain
peer, or mutual TLS with access control), or as a client of a router. The access control admits
plant I/O by these keys: the plant's samples under ``fieldloop/<bench>/plant/``, the runtime's
under ``fieldloop/<bench>/runtime/`` (the DBC's node names, lower case; runtime.zenoh_link.SENDS).
"""

from __future__ import annotations

import collections
import queue
import struct
import threading
import time

import can
import zenoh

from protocol import keys
from protocol.database import e2e_data_id
from protocol.zenoh_sample import (
    MAX_DATA_LENGTH, MAX_FRAMES, MAX_SAMPLE_LENGTH, Frame, SampleError, decode_cycle, key_crc,
)
from runtime import _cycle_sample
from runtime.inproc_bus import data_frame

# Frames arrived and not yet looked at (as many again once ``holds`` has looked): about 340
# cycles of the boiler plant's three frames, far more than a reader ever lags.
QUEUE_FRAMES = 1024


class _Outgoing:
    """This node's cycle key, its counter and the frames gathered since the last sample."""

    __slots__ = ("key", "prefix", "publisher", "seq", "batch")

    def __init__(self, session: zenoh.Session, key: str):
        self.key, self.prefix = key, key_crc(key)
        self.publisher = session.declare_publisher(key, priority=zenoh.Priority.REAL_TIME)
        self.seq = 0
        self.batch: list[tuple[int, bytes]] = []


class _Incoming:
    """Another node's cycle key: what its samples may hold (``sends``), which of it this node
    takes (``takes``: frame ID -> extended), and the E2E-protected ones among those."""

    __slots__ = ("key", "prefix", "sends", "sends_ids", "takes", "protected", "last_seq")

    def __init__(self, key: str, sends: list, takes: list):
        self.key, self.prefix = key, key_crc(key)
        self.sends = frozenset(m.frame_id for m in sends)
        self.sends_ids = struct.pack(f"={len(self.sends)}I", *sorted(self.sends))  # for the compiled reader
        self.takes = {m.frame_id: m.is_extended_frame for m in takes}
        self.protected = tuple((m.frame_id, m.is_extended_frame) for m in takes if e2e_data_id(m) is not None)
        self.last_seq: int | None = None


class ZenohBus:
    """One node's plant I/O over Zenoh (duck-types the parts of ``can.BusABC`` that CanIO and
    the plant node use: ``send``, ``recv``, ``shutdown``; and, as the in-process bus,
    ``send_bytes``; and ``end_of_cycle``)."""

    def __init__(self, session: zenoh.Session, db, bench: str, node: str, wakeup: threading.Condition | None = None,
                 wake_on: frozenset[int] | None = None, batch_cycles: bool = False):
        """``node``: this node's name in the DBC (``Plant``, ``Runtime``); it sends the
        messages the DBC says it sends and receives those every other node sends. ``wakeup``:
        notified when frames arrive (none by default: ``recv`` and ``wait_frame`` wait by
        themselves); buses sharing one let a single thread wait for whichever of them has news.
        ``wake_on``: notify ``wakeup`` only for samples holding a frame with one of these IDs
        (None: every sample; what the others are, a waiter does not wait for).
        ``batch_cycles``: gather frames until :meth:`end_of_cycle` (one sample per cycle);
        False: one sample per frame, sent at once.

        One thread reads the bus (``recv``, ``holds``, ``wait_frame``), as one CAN adapter or
        plant node does; Zenoh's threads only add to it."""
        self.node = node
        self._wakeup = wakeup
        self._wake_on = wake_on
        self._batching = batch_cycles
        # Frames arrive on Zenoh's threads into a queue.SimpleQueue (C: its put and its timed get
        # cost a fraction of a threading.Condition's wait and notify, which are Python, on the
        # path of every round trip); ``holds`` moves them to ``_held``, which ``recv`` takes first.
        self._arrived: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._held: collections.deque[can.Message] = collections.deque()
        self._counting = threading.Lock()  # the counters below, which every callback thread updates
        # Zenoh's threads queue one sample's frames together, and check and keep the bound, under
        # this lock (the reader does not take it: it may take a sample's first frames before the
        # rest are in, as it may on CAN).
        self._putting = threading.Lock()
        self._out: _Outgoing | None = None
        self._subscribers: list = []
        self.bad_samples = 0  # refused by their own check (protocol.zenoh_sample)
        self.lost_samples = 0  # gaps in a sender's 32-bit counter
        self.overflowed = 0  # frames dropped from a full receive queue
        self.samples_sent = 0  # samples this node put (one per cycle when batching)
        by_sender: dict[str, list] = {}
        for m in db.messages:
            for sender in m.senders:
                by_sender.setdefault(sender, []).append(m)
        own = by_sender.get(node, [])
        self._sends = frozenset(m.frame_id for m in own)
        try:
            if own:
                self._out = _Outgoing(session, keys.cycle_key(bench, node.lower()))
            for sender, sent in by_sender.items():
                takes = [m for m in sent if m.frame_id not in self._sends]  # never its own messages
                if sender == node or not takes:
                    continue
                entry = _Incoming(keys.cycle_key(bench, sender.lower()), sent, takes)
                self._subscribers.append(session.declare_subscriber(entry.key, self._receiver(entry)))
        except BaseException:
            self.shutdown()  # what was declared so far
            raise

    # --- python-can side ----------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Gather ``msg`` for this cycle's sample (sent at once without ``batch_cycles``, or
        when the batch is full); can.CanError for a frame this node does not send or one too
        long for a sample, so the sender learns of it, not the receiver."""
        self.send_bytes(msg.arbitration_id, bytes(msg.data))

    def send_bytes(self, frame_id: int, data: bytes) -> None:
        """:meth:`send` for a frame given as its ID and bytes (no can.Message built for it)."""
        if frame_id not in self._sends:
            raise can.CanError(f"{self.node} does not send frame 0x{frame_id:X} in this DBC")
        if self._out is None:
            raise can.CanError(f"{self.node}: the bus is shut down")
        if len(data) > MAX_DATA_LENGTH:
            raise can.CanError(f"frame 0x{frame_id:X} of {len(data)} bytes, at most {MAX_DATA_LENGTH}")
        batch = self._out.batch
        batch.append((frame_id, data))
        if not self._batching or len(batch) >= MAX_FRAMES:
            self.end_of_cycle()

    def end_of_cycle(self) -> None:
        """Put the frames gathered since the last sample on the wire, as one sample (none if
        there are none)."""
        out = self._out
        if out is None or not out.batch:
            return
        batch, out.batch = out.batch, []  # a frame sent meanwhile goes into the next sample
        out.seq = (out.seq + 1) & 0xFFFFFFFF
        # protocol.zenoh_sample.pack_cycle in C: send_bytes checked each frame, the batch is bounded.
        out.publisher.put(_cycle_sample.pack(out.seq, batch, out.prefix))
        self.samples_sent += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The oldest frame received, waiting up to ``timeout`` (wall, s). None or 0 returns at
        once, as before: unlike python-can's ``recv(None)``, which blocks until a frame comes."""
        if self._held:
            return self._held.popleft()
        try:
            if timeout is not None and timeout > 0:
                return self._arrived.get(timeout=timeout)
            return self._arrived.get_nowait()
        except queue.Empty:
            return None

    def holds(self, *frame_ids: int) -> bool:
        """True if a frame of each of ``frame_ids`` is queued (not taken: ``recv`` still gets it)."""
        arrived, held = self._arrived, self._held
        for _ in range(arrived.qsize()):
            try:
                frame = arrived.get_nowait()
            except queue.Empty:  # a full queue's oldest frames were dropped meanwhile
                break
            self._hold(frame)
        return all(any(m.arbitration_id == frame_id for m in held) for frame_id in frame_ids)

    def wait_frame(self, frame_id: int, timeout: float) -> bool:
        """Wait up to ``timeout`` (wall, s) until a frame with ``frame_id`` is queued, and leave
        it there for ``recv``: True if one is (a lock-stepped peer waits for the answer to its
        last frames so)."""
        deadline = time.monotonic() + timeout
        while not self.holds(frame_id):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:
                self._hold(self._arrived.get(timeout=remaining))
            except queue.Empty:
                return False
        return True

    def _hold(self, frame: can.Message) -> None:
        held = self._held
        if len(held) >= QUEUE_FRAMES:  # the reader's side of the bound: the oldest goes
            held.popleft()
            with self._counting:
                self.overflowed += 1
        held.append(frame)

    def matched(self) -> bool:
        """True once this node's cycle key has a subscriber somewhere (a peer that starts
        exchanging before then loses its first samples)."""
        return self._out is None or self._out.publisher.matching_status.matching

    def shutdown(self) -> None:
        try:
            self.end_of_cycle()  # what was gathered goes out, not down with the bus
        finally:
            for sub in self._subscribers:
                sub.undeclare()
            if self._out is not None:
                self._out.publisher.undeclare()
            self._subscribers, self._out = [], None

    # --- Zenoh side (its threads) -------------------------------------------------------------

    def _receiver(self, entry: _Incoming):
        wake_on, wakeup, counting, putting = self._wake_on, self._wakeup, self._counting, self._putting

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload
            try:
                if len(payload) > MAX_SAMPLE_LENGTH:  # refused before it is copied out of Zenoh
                    raise SampleError(entry.key, "size", f"sample of {len(payload)} bytes, at most "
                                                         f"{MAX_SAMPLE_LENGTH}")
                seq, frames = _decode(entry, payload.to_bytes())
            except SampleError:
                with counting:
                    self.bad_samples += 1
                with putting:
                    stamp = time.time()
                    for frame_id, extended in entry.protected:
                        self._put(frame_id, extended, b"", stamp)
                if wakeup is not None and (wake_on is None or any(i in wake_on for i, _ in entry.protected)):
                    with wakeup:
                        wakeup.notify_all()
                return
            with counting:
                if entry.last_seq is not None:
                    gap = (seq - entry.last_seq) & 0xFFFFFFFF
                    if 1 < gap < 0x80000000:
                        self.lost_samples += gap - 1
                entry.last_seq = seq
            takes = entry.takes
            wake = wake_on is None
            with putting:
                stamp = time.time()
                for frame_id, data in frames:
                    extended = takes.get(frame_id)
                    if extended is not None:  # None: a message this node sends too, not one it takes
                        self._put(frame_id, extended, data, stamp)
                        wake = wake or frame_id in wake_on
            if wake and wakeup is not None:
                with wakeup:
                    wakeup.notify_all()

        return on_sample

    def _put(self, frame_id: int, extended: bool, data: bytes, stamp: float) -> None:
        """Queue a frame received at ``stamp`` (time.time(), s), on a Zenoh thread that holds
        ``_putting``; a full queue lets its oldest frame go (one the reader has not looked at)."""
        arrived = self._arrived
        dropped = False
        if arrived.qsize() >= QUEUE_FRAMES:
            try:
                arrived.get_nowait()
                dropped = True
            except queue.Empty:  # the reader took every frame meanwhile
                pass
        # An 11-bit frame as the in-process bus builds it (read-only, a quarter of can.Message's
        # cost: this runs on Zenoh's callback thread, for every frame of every sample).
        arrived.put(data_frame(frame_id, data, stamp) if not extended else
                    can.Message(arbitration_id=frame_id, data=data, is_extended_id=True, timestamp=stamp))
        if dropped:  # counted once its replacement is queued, so the count never runs ahead of the queue
            with self._counting:
                self.overflowed += 1


def _decode(entry: _Incoming, payload: bytes) -> tuple[int, tuple[Frame, ...]]:
    """The sample's counter and frames (protocol.zenoh_sample.decode_cycle, read in C), or the
    reference's SampleError naming the field for a sample the compiled reader refuses."""
    decoded = _cycle_sample.decode(payload, entry.sends_ids, entry.prefix)
    if decoded is None:
        decode_cycle(entry.key, payload, entry.sends, entry.prefix)  # raises the SampleError that says why
        raise SampleError(entry.key, "sample", "refused by the compiled reader though the reference accepts it")
    return decoded
