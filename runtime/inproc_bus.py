"""A python-can bus for nodes in one process that shares each frame instead of copying it.

python-can's ``virtual`` interface deep-copies every frame once per receiver (about 5 us of
its 9 us a frame here, BENCHMARKS.md). :class:`InProcBus` hands every receiver the same
:class:`SharedFrame`, a :class:`can.Message` that cannot be changed after it is built, so
sharing it is safe; ``copy.copy(frame)`` gives an ordinary, mutable ``can.Message``.

Buses opened on one :class:`InProcNetwork` with one channel name hear each other, as
``virtual`` buses on one channel do; the network is an object, not module state, so two
benches in one process never meet by accident. Every frame is stamped once, when it is
sent, on the network's clock (``time.time`` by default, python-can's convention: what
``virtual`` and SocketCAN stamp with), and that stamp is its receive time on every bus.

Receive queues are bounded (``queue_size`` frames per bus). A send never blocks: when a
receiver's queue is full its oldest frame is dropped and counted (:attr:`InProcBus.dropped`),
as a CAN controller's receive FIFO overruns. Sends from several threads are serialized per
channel; a receiver may wait in ``recv(timeout)`` on another thread.

Written here because python-can has no interface that shares frames: ``virtual`` copies
them and has no drop policy (its queues are unbounded, or a full one makes ``send`` raise).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

import can

INPROC = "inproc"  # the interface name benches select it by (fieldloop.hil.BusConfig)
DEFAULT_QUEUE_SIZE = 4096  # frames per receiver: a 6 s stall of a 20 Hz loop at 6 frames a cycle is 720

_set = object.__setattr__


class SharedFrame(can.Message):
    """A received frame shared by every receiver: read-only (its data is ``bytes``)."""

    __slots__ = ()

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"a frame of an in-process bus is shared by every receiver: {name} is read-only "
                             "(copy.copy(frame) is a mutable can.Message)")

    def __delattr__(self, name: str) -> None:
        self.__setattr__(name, None)


class DataFrame(SharedFrame):
    """A received classic data frame with an 11-bit ID, as :meth:`InProcBus.send_bytes` builds
    it: the flags every such frame has are class constants (they shadow can.Message's slots),
    so building one fills five slots, not twelve."""

    __slots__ = ()
    is_extended_id = False
    is_remote_frame = False
    is_error_frame = False
    is_fd = False
    is_rx = True
    bitrate_switch = False
    error_state_indicator = False


def data_frame(arbitration_id: int, data: bytes, timestamp: float, channel: str | None = None) -> SharedFrame:
    """A received, read-only classic data frame with an 11-bit ID (``data``: bytes, at most 8;
    ``timestamp``: s), built with five slot writes instead of can.Message's checks and twelve."""
    frame = object.__new__(DataFrame)
    _set(frame, "arbitration_id", arbitration_id)
    _set(frame, "channel", channel)
    _set(frame, "dlc", len(data))
    _set(frame, "data", data)
    _set(frame, "timestamp", timestamp)
    return frame


def _shared(msg: can.Message, timestamp: float, channel: str, is_rx: bool) -> SharedFrame:
    # can.Message.__init__ assigns every attribute, which SharedFrame forbids: fill the slots here.
    frame = object.__new__(SharedFrame)
    _set(frame, "timestamp", timestamp)
    _set(frame, "arbitration_id", msg.arbitration_id)
    _set(frame, "is_extended_id", msg.is_extended_id)
    _set(frame, "is_remote_frame", msg.is_remote_frame)
    _set(frame, "is_error_frame", msg.is_error_frame)
    _set(frame, "channel", channel)
    _set(frame, "dlc", msg.dlc)
    _set(frame, "data", bytes(msg.data))
    _set(frame, "is_fd", msg.is_fd)
    _set(frame, "is_rx", is_rx)
    _set(frame, "bitrate_switch", msg.bitrate_switch)
    _set(frame, "error_state_indicator", msg.error_state_indicator)
    return frame


class _Channel:
    __slots__ = ("name", "buses", "lock")

    def __init__(self, name: str) -> None:
        self.name = name
        self.buses: tuple[InProcBus, ...] = ()  # replaced, never mutated: senders iterate it unlocked
        self.lock = threading.Lock()


class InProcNetwork:
    """The channels in-process buses meet on. ``clock``: what frames are stamped with, s."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self.clock = clock
        self._channels: dict[str, _Channel] = {}
        self._lock = threading.Lock()

    def open(self, channel: str, queue_size: int = DEFAULT_QUEUE_SIZE,
             receive_own_messages: bool = False) -> InProcBus:
        """A new bus on ``channel`` (the same name: the same channel)."""
        return InProcBus(channel, network=self, queue_size=queue_size, receive_own_messages=receive_own_messages)

    def shutdown(self) -> None:
        """Shut down every bus still open on this network."""
        with self._lock:
            buses = [bus for channel in self._channels.values() for bus in channel.buses]
        for bus in buses:
            bus.shutdown()

    def _join(self, name: str, bus: InProcBus) -> _Channel:
        with self._lock:
            channel = self._channels.setdefault(name, _Channel(name))
        with channel.lock:
            channel.buses = (*channel.buses, bus)
        return channel

    def _leave(self, channel: _Channel, bus: InProcBus) -> None:
        with channel.lock:
            channel.buses = tuple(b for b in channel.buses if b is not bus)
        with self._lock:
            if not channel.buses and self._channels.get(channel.name) is channel:
                del self._channels[channel.name]


class InProcBus(can.BusABC):
    """One node's connection to a channel of an :class:`InProcNetwork`."""

    def __init__(self, channel: str, can_filters=None, *, network: InProcNetwork,
                 queue_size: int = DEFAULT_QUEUE_SIZE, receive_own_messages: bool = False, **kwargs: object) -> None:
        """``queue_size``: frames this bus holds unread before it drops the oldest (>= 1)."""
        if not isinstance(channel, str) or not channel:
            raise ValueError(f"channel must be a non-empty name, got {channel!r}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.channel_info = f"in-process channel {channel!r}"
        self._network = network
        self._clock = network.clock
        self._queue: collections.deque[SharedFrame] = collections.deque()
        self._queue_size = queue_size
        self._receive_own = receive_own_messages
        self._dropped = 0
        self._waiting = False
        self._wake = threading.Condition(threading.Lock())
        super().__init__(channel, can_filters, **kwargs)
        self._channel = network._join(channel, self)

    @property
    def dropped(self) -> int:
        """Frames dropped unread because this bus's queue was full."""
        return self._dropped

    @property
    def pending(self) -> int:
        """Frames waiting to be received."""
        return len(self._queue)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel (never blocks; ``timeout`` unused)."""
        if self._is_shutdown:
            raise can.CanOperationError("the bus is shut down")
        channel = self._channel
        with channel.lock:
            timestamp = self._clock()
            frame = _shared(msg, timestamp, channel.name, True)
            for bus in channel.buses:
                if bus is self:
                    if self._receive_own:
                        bus._deliver(_shared(msg, timestamp, channel.name, False))
                    continue
                bus._deliver(frame)

    def send_bytes(self, arbitration_id: int, data: bytes) -> None:
        """Deliver a classic data frame with an 11-bit ID: what :meth:`send` does for
        ``can.Message(arbitration_id=..., data=..., is_extended_id=False)``, without building
        that message first (the runtime sends every actuator frame this way).
        ``data``: at most 8 bytes."""
        if self._is_shutdown:
            raise can.CanOperationError("the bus is shut down")
        if self._receive_own:  # its own copy is a transmitted frame (is_rx False): the general path
            self.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
            return
        channel = self._channel
        frame = data_frame(arbitration_id, bytes(data), 0.0, channel.name)
        with channel.lock:  # stamped in delivery order; built outside, so senders wait the least
            _set(frame, "timestamp", self._clock())
            for bus in channel.buses:
                if bus is not self:
                    bus._deliver(frame)

    def _deliver(self, frame: SharedFrame) -> None:
        queue = self._queue
        if len(queue) >= self._queue_size:
            try:
                queue.popleft()  # the oldest goes: a fresh frame is worth more than a stale one
                self._dropped += 1
            except IndexError:  # the receiver emptied it meanwhile
                pass
        queue.append(frame)
        if self._waiting:
            with self._wake:
                self._wake.notify()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # The poll of an unfiltered bus (every cycle, every exchange) skips python-can's loop.
        if timeout == 0 and self._filters is None and not self._is_shutdown:
            try:
                return self._queue.popleft()
            except IndexError:
                return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError("the bus is shut down")
        queue = self._queue
        try:
            return queue.popleft(), False
        except IndexError:
            if timeout == 0:
                return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._wake:
            self._waiting = True  # set before looking, so a send after the look notifies
            try:
                while not queue:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None, False
                    self._wake.wait(remaining)
            finally:
                self._waiting = False
        return queue.popleft(), False

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self._network._leave(self._channel, self)
        super().shutdown()
