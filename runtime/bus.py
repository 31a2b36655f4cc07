"""A python-can bus that survives its transport: a lost remote CAN server, an unplugged adapter.

``ResilientBus`` wraps a bus factory. Any error from ``recv`` or ``send`` (python-can's
``CanError``, an ``OSError``, python-can-remote's closed websocket) marks the bus down and is
counted, never raised; while it is down, receives return nothing (so the runtime's timeouts
put the affected loops in FALLBACK) and sends are dropped, and the factory is retried at most
every ``retry_s`` wall seconds. When it succeeds the bus is up again and the E2E checks
resynchronize on the first frames, as after any gap.
"""

from __future__ import annotations

import time
from typing import Callable, Protocol, runtime_checkable

import can


@runtime_checkable
class CycleBatchingBus(Protocol):
    """A bus that gathers what a node sends in one cycle and puts it on the wire at
    :meth:`end_of_cycle` (Zenoh: one sample per node and cycle instead of one per frame). A
    node calls it once its cycle's frames are all sent; on other buses there is nothing to call."""

    def end_of_cycle(self) -> None:
        """Send every frame gathered since the last call."""


class ResilientBus:
    """Duck-types the parts of ``can.BusABC`` the runtime and the plant use."""

    def __init__(self, factory: Callable[[], can.BusABC], retry_s: float = 0.5):
        self._factory = factory
        self._retry_s = retry_s
        self._bus: can.BusABC | None = None
        self._next_try = 0.0
        self.errors = 0
        self.reconnects = 0
        self._open(first=True)

    @property
    def up(self) -> bool:
        return self._bus is not None

    def _open(self, first: bool = False) -> None:
        try:
            self._bus = self._factory()
        except Exception:  # noqa: BLE001 - any transport failure: try again later
            if first:
                raise
            self._bus = None
            self._next_try = time.monotonic() + self._retry_s
            return
        if not first:
            self.reconnects += 1

    def _down(self) -> None:
        self.errors += 1
        bus, self._bus = self._bus, None
        self._next_try = time.monotonic() + self._retry_s
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # noqa: BLE001 - it is already broken
                pass

    def _ensure(self) -> bool:
        if self._bus is None and time.monotonic() >= self._next_try:
            self._open()
        return self._bus is not None

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self._ensure():
            if timeout:
                time.sleep(min(timeout, self._retry_s))
            return None
        try:
            return self._bus.recv(timeout=timeout)
        except Exception:  # noqa: BLE001 - transport gone (see module docstring)
            self._down()
            return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._ensure():
            return
        try:
            self._bus.send(msg, timeout=timeout)
        except Exception:  # noqa: BLE001
            self._down()

    def shutdown(self) -> None:
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
