"""Plant I/O over Zenoh, behind python-can's bus interface: the same frames, other wires.

``ZenohBus`` is what ``--io zenoh`` gives the runtime's CAN adapter and the plant node instead
of a CAN bus, so neither changes: every frame a node sends is published as one sample per
application signal on ``fieldloop/<bench>/<node>/<signal>`` (value, sequence, timestamp, CRC;
protocol/zenoh_sample.py), and the samples of the other nodes' messages are reassembled into
frames for ``recv``. The frame rebuilt from a complete, valid set of samples carries the
sequence number as its E2E alive counter and a fresh E2E CRC, so the receiver's own checks
(sequence, timeout, range) apply unchanged; a sample that fails its CRC or length check
becomes a frame that fails its E2E CRC, so it is counted and its loop's INTEGRITY detection
sees it exactly as on CAN.

Zenoh runs in peer mode with explicit endpoints (runtime.zenoh_link.ZenohSettings: a plain
peer, or mutual TLS with access control). The access control admits plant I/O by these keys:
the plant's samples under ``fieldloop/<bench>/plant/``, the runtime's under
``fieldloop/<bench>/runtime/`` (the DBC's node names, lower case; runtime.zenoh_link.SENDS).
"""

from __future__ import annotations

import collections
import threading
import time

import can

from protocol import keys
from protocol.codec import MessageCodec
from protocol.database import E2E_SIGNALS, e2e_data_id
from protocol.errors import ProtocolError
from protocol.zenoh_sample import SampleError, decode_sample, encode_sample

_KEEP_SEQS = 4  # incomplete messages older than this many sequence numbers are dropped


class _Outgoing:
    def __init__(self, session, db, bench: str, node: str, message):
        self.message = message
        self.signals = [s.name for s in message.signals if s.name not in E2E_SIGNALS]
        self.keys = [keys.key(bench, node, name) for name in self.signals]
        self.publishers = [session.declare_publisher(k) for k in self.keys]
        self.seq = 0


class _Incoming:
    def __init__(self, db, message):
        self.message = message
        self.protected = e2e_data_id(message) is not None
        self.codec = MessageCodec(db, message.name) if self.protected else None
        self.signals = [s.name for s in message.signals if s.name not in E2E_SIGNALS]
        self.partial: dict[int, dict[str, float]] = {}
        self.last_good: bytes | None = None


class ZenohBus:
    """One node's plant I/O over Zenoh (duck-types the parts of ``can.BusABC`` that CanIO and
    the plant node use: ``send``, ``recv``, ``shutdown``)."""

    def __init__(self, session, db, bench: str, node: str):
        """``node``: this node's name in the DBC (``Plant``, ``Runtime``); it publishes the
        messages the DBC says it sends and receives those every other node sends."""
        self._session, self._db = session, db
        self.node = node
        self._out = {m.frame_id: _Outgoing(session, db, bench, node.lower(), m)
                     for m in db.messages if node in m.senders}
        self._in_by_key: dict[str, tuple[_Incoming, str]] = {}
        self._incoming: list[_Incoming] = []
        for m in db.messages:
            if node in m.senders or not m.senders:
                continue
            entry = _Incoming(db, m)
            self._incoming.append(entry)
            for signal in entry.signals:
                key = keys.key(bench, m.senders[0].lower(), signal)
                if key in self._in_by_key:
                    raise ValueError(f"{key}: two messages of node {m.senders[0]} share signal {signal}")
                self._in_by_key[key] = (entry, signal)
        self._queue: collections.deque[can.Message] = collections.deque()
        self._ready = threading.Condition()
        self._lock = threading.Lock()
        self._subscribers = [session.declare_subscriber(keys.node_signals(bench, sender), self._on_sample)
                             for sender in sorted({m.senders[0].lower() for m in (e.message for e in self._incoming)})]
        self.bad_samples = 0
        self.dropped_incomplete = 0

    # --- python-can side ----------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        out = self._out.get(msg.arbitration_id)
        if out is None:
            raise can.CanError(f"{self.node} does not send frame 0x{msg.arbitration_id:X} in this DBC")
        values = out.message.decode(bytes(msg.data), decode_choices=False)
        out.seq = (out.seq + 1) & 0xFFFFFFFF
        t = time.time()
        for name, key, publisher in zip(out.signals, out.keys, out.publishers):
            publisher.put(encode_sample(key, float(values[name]), out.seq, t))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        with self._ready:
            if not self._queue and timeout:
                self._ready.wait_for(lambda: bool(self._queue), timeout)
            return self._queue.popleft() if self._queue else None

    def shutdown(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
        for out in self._out.values():
            for publisher in out.publishers:
                publisher.undeclare()

    # --- Zenoh side (its threads) -------------------------------------------------------------

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        found = self._in_by_key.get(key)
        if found is None:
            return
        entry, signal = found
        with self._lock:
            try:
                s = decode_sample(key, sample.payload.to_bytes())
            except SampleError:
                self.bad_samples += 1
                self._emit(entry, self._corrupted(entry))
                return
            parts = entry.partial.setdefault(s.seq, {})
            parts[signal] = s.value
            if len(parts) == len(entry.signals):
                del entry.partial[s.seq]
                self._emit(entry, self._frame(entry, parts, s.seq))
            stale = [q for q in entry.partial if (s.seq - q) & 0xFFFFFFFF > _KEEP_SEQS]
            for q in stale:
                del entry.partial[q]
                self.dropped_incomplete += 1

    def _frame(self, entry: _Incoming, values: dict[str, float], seq: int) -> bytes:
        try:
            if entry.protected:
                data = entry.codec.encode(values, seq & 0xF)
            else:
                data = entry.message.encode({k: int(v) if float(v).is_integer() else v for k, v in values.items()})
        except (ProtocolError, ValueError, KeyError):
            self.bad_samples += 1
            return self._corrupted(entry)  # e.g. NaN or out of range: it cannot be a valid frame
        entry.last_good = data
        return data

    def _corrupted(self, entry: _Incoming) -> bytes:
        """A frame of this message whose E2E CRC fails (what a damaged frame looks like)."""
        data = entry.last_good or bytes(entry.message.length)
        return bytes((data[0] ^ 0xFF,)) + data[1:] if entry.protected else data

    def _emit(self, entry: _Incoming, data: bytes) -> None:
        msg = can.Message(arbitration_id=entry.message.frame_id, data=data, is_extended_id=False,
                          timestamp=time.time())
        with self._ready:
            self._queue.append(msg)
            self._ready.notify()
