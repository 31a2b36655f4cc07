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
it.

**How samples reach the reader.** By default each subscriber is a Zenoh ring channel that the
reading thread empties itself (``recv``, ``holds``, ``wait_frame``): no Python runs on Zenoh's
threads when a sample arrives, so nothing there competes with a runtime cycle for the
interpreter, and a waiting reader is woken by Zenoh directly, not through a callback thread and
a queue. A wait blocks on one sender's channel (``wait_frame``: the sender of the frame waited
for; ``recv``: the node this one takes most messages from); what other senders sent meanwhile
is taken when the wait ends, and during a ``recv`` longer than a tenth of a second at least every
tenth of a second (a command that comes while the runtime waits for the plant, say). A waiting
reader's deadline is kept by runtime.zenoh_channel.WakeTimer (zenoh-python's channels have no
timed receive), which ends the wait with a delete on the same key for this session only: a
delete carries no frames, whoever sends it. With a shared ``wakeup`` condition (one thread
waiting for whichever of many buses has news), the subscribers are callbacks instead, which
queue each sample's frames and notify it.

**Frame stamps.** A frame's ``timestamp`` is when its sample was put, by its Zenoh timestamp
(runtime.zenoh_channel.sent_time; the sessions of runtime.zenoh_link stamp what they put, and
what reaches them unstamped on its arrival), so the runtime's frame-age check (runtime.can_io)
treats a backlog that waited in a channel as old, as it treats one that waited in a CAN receive
queue. The stamping clock may lead this host's (zenoh_channel says why): an age is then short by
the lead, and a stamp later than the reading's time is not used. A sample without a usable
stamp is stamped with the earliest it can have come: when the reader last emptied its channel;
in a callback, the callback's time, which is later than its arrival by Zenoh's hand-over to the
callback's thread.

Bounds: each channel keeps the newest :data:`QUEUE_SAMPLES` samples (what it lets go shows as a
gap in the sender's counter, ``lost_samples``, as samples lost on the way do), the callbacks'
queue as many (``overflowed`` counts the frames of the samples it lets go), and the frames a
reader has looked at but not taken at most :data:`QUEUE_FRAMES` (``overflowed`` again): a
flooding peer costs the oldest frames. A sample waiting in a channel or in Zenoh's own callback
channel is refused by its size only when it is read, so what the samples held before then may
take is bounded by Zenoh's largest message (its ``transport/link/rx/max_message_size``), not by
:data:`~protocol.zenoh_sample.MAX_SAMPLE_LENGTH`.

Zenoh runs in peer mode with explicit endpoints (runtime.zenoh_link.ZenohSettings: a plain
peer, or mutual TLS with access control), or as a client of a router. The access control admits
plant I/O by these keys: the plant's samples under ``fieldloop/<bench>/plant/``, the runtime's
under ``fieldloop/<bench>/runtime/`` (the DBC's node names, lower case; runtime.zenoh_link.SENDS).
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
from collections.abc import Sequence

import can
import zenoh

from protocol import keys
from protocol.zenoh_sample import MAX_DATA_LENGTH, MAX_FRAMES, key_crc
from runtime import _cycle_sample
from runtime.zenoh_channel import WakeTimer
from runtime.zenoh_incoming import Incoming

# Samples arrived and not yet looked at, per channel (or in the callbacks' queue): a reader
# lagging by 256 cycles has stopped.
QUEUE_SAMPLES = 256
# Frames looked at (``holds``) and not yet taken: about 340 cycles of the boiler plant's three.
QUEUE_FRAMES = 1024
_POLL_S = 0.001  # how a wait goes on if its timer has stopped (it logged why)
_OTHERS_S = 0.1  # how often a longer wait on one sender's channel looks at the other senders'


class _Outgoing:
    """This node's cycle key, its counter and the frames gathered since the last sample."""

    __slots__ = ("key", "prefix", "publisher", "seq", "batch")

    def __init__(self, session: zenoh.Session, key: str):
        self.key, self.prefix = key, key_crc(key)
        self.publisher = session.declare_publisher(key, priority=zenoh.Priority.REAL_TIME)
        self.seq = 0
        self.batch: list[tuple[int, bytes]] = []


class ZenohBus:
    """One node's plant I/O over Zenoh (duck-types the parts of ``can.BusABC`` that CanIO and
    the plant node use: ``send``, ``recv``, ``shutdown``; and, as the in-process bus,
    ``send_bytes``; and ``end_of_cycle``)."""

    def __init__(self, session: zenoh.Session, db, bench: str, node: str, wakeup: threading.Condition | None = None,
                 wake_on: frozenset[int] | None = None, batch_cycles: bool = False):
        """``node``: this node's name in the DBC (``Plant``, ``Runtime``); it sends the
        messages the DBC says it sends and receives those every other node sends. ``wakeup``:
        notified when frames arrive (none by default: ``recv`` and ``wait_frame`` wait by
        themselves, on Zenoh's channels); buses sharing one let a single thread wait for
        whichever of them has news. ``wake_on``: notify ``wakeup`` only for samples holding a
        frame with one of these IDs (None: every sample; what the others are, a waiter does not
        wait for). ``batch_cycles``: gather frames until :meth:`end_of_cycle` (one sample per
        cycle); False: one sample per frame, sent at once.

        One thread reads the bus (``recv``, ``holds``, ``wait_frame``), as one CAN adapter or
        plant node does."""
        self.node = node
        self._session = session
        self._wakeup = wakeup
        self._wake_on = wake_on
        self._batching = batch_cycles
        self._incoming: list[Incoming] = []
        self._channels: tuple[Incoming, ...] = ()  # those whose samples wait in a channel
        self._sender_of: dict[int, Incoming] = {}  # frame ID -> the entry whose channel a wait for it blocks on
        self._timer: WakeTimer | None = None  # ends waits on the channels, if there are any
        self._closed = False
        self._shut = threading.Event()  # set at shutdown: ends a wait with nobody to wait for
        # With callbacks: each sample's frames, as one item, in a queue.SimpleQueue (C: its put
        # and timed get cost a fraction of a threading.Condition's wait and notify).
        self._arrived: queue.SimpleQueue[Sequence[can.Message]] = queue.SimpleQueue()
        self._held: collections.deque[can.Message] = collections.deque()  # looked at, not yet taken
        self._counting = threading.Lock()  # ``overflowed``, which the reader and every callback thread update
        self._putting = threading.Lock()  # the callbacks' queue bound, checked and kept by one at a time
        self._out: _Outgoing | None = None
        self._subscribers: list = []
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
                entry = Incoming(keys.cycle_key(bench, sender.lower()), sent, takes, time.time())
                self._subscribers.append(self._subscribe(entry))
        except BaseException:
            self.shutdown()  # what was declared so far
            raise
        # recv waits on the channel of the node this one takes most messages from (its inputs).
        self._primary = max(self._incoming, key=lambda e: len(e.takes), default=None)
        if self._channels:
            self._timer = WakeTimer(session)

    def _subscribe(self, entry: Incoming):
        if self._wakeup is None:
            subscriber = self._session.declare_subscriber(entry.key, zenoh.handlers.RingChannel(QUEUE_SAMPLES))
            entry.handler = subscriber.handler
            self._channels += (entry,)
        else:
            # A thread of its own per subscriber (Zenoh's default, said here: Incoming's counts
            # rely on one thread reading one sender), never Zenoh's network thread.
            handler = zenoh.handlers.Callback(self._receiver(entry), indirect=True)
            subscriber = self._session.declare_subscriber(entry.key, handler)
        self._incoming.append(entry)
        for frame_id in entry.takes:
            self._sender_of[frame_id] = entry
        return subscriber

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
        """The oldest frame received, waiting up to ``timeout`` (wall, s; 0: not at all; None, as
        python-can's: until one comes, or None when the bus shuts down, which must be
        :meth:`shutdown`: with callbacks, closing the session alone does not end the wait). Each
        sender's frames come in order; several senders' in the order their channels are emptied."""
        held = self._held
        if not held:
            self._collect()
            if not held and (timeout is None or timeout > 0):
                forever = timeout is None or timeout >= threading.TIMEOUT_MAX  # what a wait can be given
                self._wait_for_any(math.inf if forever else time.monotonic() + timeout)
        return held.popleft() if held else None

    def _wait_for_any(self, deadline: float) -> None:
        """Wait until a frame is held, the bus shuts down or ``deadline`` (time.monotonic(), s;
        inf: none) passes. A wait blocks on the primary sender's channel; while others send too,
        in slices of :data:`_OTHERS_S`, after each of which their channels are looked at."""
        if self._primary is None:  # nobody sends this node anything
            self._shut.wait(None if deadline == math.inf else max(deadline - time.monotonic(), 0.0))
            return
        held, others = self._held, len(self._channels) > 1
        while not held and not self._closed:
            end = min(deadline, time.monotonic() + _OTHERS_S) if others else deadline
            while not held and self._await(self._primary, end):
                pass
            if not held:
                self._collect()  # what the other senders sent meanwhile
            if time.monotonic() >= deadline:
                return

    def holds(self, *frame_ids: int) -> bool:
        """True if a frame of each of ``frame_ids`` is queued (not taken: ``recv`` still gets it)."""
        self._collect()
        held = self._held
        return all(any(m.arbitration_id == frame_id for m in held) for frame_id in frame_ids)

    def wait_frame(self, frame_id: int, timeout: float) -> bool:
        """Wait up to ``timeout`` (wall, s) until a frame with ``frame_id`` is queued, and leave
        it there for ``recv``: True if one is (a lock-stepped peer waits for the answer to its
        last frames so)."""
        if self.holds(frame_id):
            return True
        entry = self._sender_of.get(frame_id)
        if entry is None:
            return False  # nobody sends it to this node
        deadline = time.monotonic() + timeout
        held = self._held
        while self._await(entry, deadline):  # each wait holds what woke it: no look at every channel again
            if any(m.arbitration_id == frame_id for m in held):
                return True
        return False

    def _collect(self) -> None:
        """Move what has arrived (samples in the channels, at most :data:`QUEUE_SAMPLES` a
        channel: a flood cannot keep the reader here; frames the callbacks queued) to ``_held``."""
        try:
            for entry in self._channels:
                handler, unstamped, now = entry.handler, entry.looked_at, time.time()
                for _ in range(QUEUE_SAMPLES):
                    sample = handler.try_recv()
                    if sample is None:
                        entry.looked_at = now  # emptied: what is found next came after now
                        break
                    self._hold(self._frames(entry, sample, unstamped, now))
        except zenoh.ZError:  # the bus shut down meanwhile (its channels went with their subscribers)
            pass
        arrived = self._arrived
        for _ in range(arrived.qsize()):
            try:
                frames = arrived.get_nowait()
            except queue.Empty:  # a full queue's oldest sample was dropped meanwhile
                break
            self._hold(frames)

    def _await(self, entry: Incoming, deadline: float) -> bool:
        """Wait for the next sample from ``entry`` (with callbacks: from anyone) and hold its
        frames: False if ``deadline`` (time.monotonic(), s) passes first, or the bus closes."""
        remaining = deadline - time.monotonic()
        if remaining <= 0 or self._closed:
            return False
        handler = entry.handler
        if handler is None:
            try:  # an empty item is the shut-down's wake-up
                self._hold(self._arrived.get(timeout=None if remaining == math.inf else remaining))
            except queue.Empty:
                return False
            return True
        timer = self._timer
        if not timer.running:  # nothing would end a blocking wait: poll
            time.sleep(min(remaining, _POLL_S))
            self._collect()
            return True
        timer.arm(entry.key, deadline)
        try:
            sample = handler.recv()  # the interpreter released; a sample, or the timer's delete
        except zenoh.ZError:  # the subscriber is gone (shut down, or its session closed): no wait can end well
            self._closed = True
            return False
        finally:
            timer.disarm()
        self._hold(self._frames(entry, sample, entry.looked_at, time.time()))
        return True

    def _hold(self, frames: Sequence[can.Message]) -> None:
        """Keep one sample's frames for ``recv``; beyond :data:`QUEUE_FRAMES` the oldest go."""
        held = self._held
        held.extend(frames)
        excess = len(held) - QUEUE_FRAMES
        if excess > 0:  # the reader's side of the bound
            for _ in range(excess):
                held.popleft()
            with self._counting:
                self.overflowed += excess

    @property
    def bad_samples(self) -> int:
        """Samples refused by their own check (protocol.zenoh_sample), from every sender."""
        return sum(entry.bad_samples for entry in self._incoming)

    @property
    def lost_samples(self) -> int:
        """Gaps in the senders' 32-bit counters, in samples."""
        return sum(entry.lost_samples for entry in self._incoming)

    def matched(self) -> bool:
        """True once this node's cycle key has a subscriber somewhere (a peer that starts
        exchanging before then loses its first samples)."""
        return self._out is None or self._out.publisher.matching_status.matching

    def shutdown(self) -> None:
        try:
            self.end_of_cycle()  # what was gathered goes out, not down with the bus
        finally:
            self._closed = True  # first: a reader on another thread starts no wait from now on
            self._shut.set()
            self._arrived.put(())  # ends a reader's wait on the callbacks' queue: no frames, then _closed
            for sub in self._subscribers:
                sub.undeclare()  # which ends a wait in progress
            if self._out is not None:
                self._out.publisher.undeclare()
            if self._timer is not None:
                self._timer.close()
            self._subscribers, self._channels, self._out = [], (), None

    # --- a sample's frames ----------------------------------------------------------------------

    def _frames(self, entry: Incoming, sample: zenoh.Sample, unstamped: float, now: float) -> Sequence[can.Message]:
        """``entry.frames``: the one place the bus reads a sample, in either mode (a bench times it here)."""
        return entry.frames(sample, unstamped, now)

    # --- with a shared wakeup: callbacks on Zenoh's threads -------------------------------------

    def _receiver(self, entry: Incoming):
        wake_on, wakeup = self._wake_on, self._wakeup

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.time()
            frames = self._frames(entry, sample, now, now)
            if frames:
                with self._putting:
                    self._queue(frames)
            if wake_on is None or any(m.arbitration_id in wake_on for m in frames):
                with wakeup:
                    wakeup.notify_all()

        return on_sample

    def _queue(self, frames: Sequence[can.Message]) -> None:
        """Queue one sample's frames as one item, on a Zenoh thread that holds ``_putting``; a
        full queue lets its oldest sample go (one the reader has not looked at)."""
        arrived = self._arrived
        dropped = 0
        if arrived.qsize() >= QUEUE_SAMPLES:
            try:
                dropped = len(arrived.get_nowait())
            except queue.Empty:  # the reader took every sample meanwhile
                pass
        arrived.put(frames)
        if dropped:  # counted once its replacement is queued, so the count never runs ahead of the queue
            with self._counting:
                self.overflowed += dropped
