"""The runtime as one object: the bus adapter, the supervisor, the cycle log, the executor and
the optional Zenoh link (deployments, status, commands, events, telemetry).

Everything that runs the runtime builds it here, in one process or as its own process::

    with Runtime(bus, db, {"pi": coeffs}, cycles=601) as rt:
        stats = rt.run(VirtualClock(plant.advance_to))

The bus is any python-can bus (``virtual``, ``socketcan``, a python-can-remote client, or
:class:`runtime.zenoh_bus.ZenohBus`); the DBC says what the runtime reads and drives
(:func:`runtime.io_map.runtime_io`); the controllers are loaded coefficient files.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from protocol.coefficients import CoefficientSet
from runtime.can_io import CanIO
from runtime.clock import Clock
from runtime.config import SupervisorConfig
from runtime.executor import Executor, OverrunPolicy, RunStats
from runtime.io_map import RuntimeIo, runtime_io
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from runtime.telemetry import TelemetryPublisher, TelemetryRing
from runtime.zenoh_link import ZenohLink


class LinkOpenError(RuntimeError):
    """The runtime's Zenoh link could not be opened (endpoint taken or malformed)."""


@dataclass(frozen=True)
class LinkOptions:
    """The runtime's Zenoh peer: ``listen``/``connect`` endpoints (``tcp/127.0.0.1:7447``),
    the bench name in its key expressions, and a hook called with every accepted deployment's
    bytes (e.g. to persist it)."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    bench: str = "default"
    on_accepted: Callable[[bytes], None] | None = None
    telemetry: bool = True


class Runtime:
    """One runtime on one bus; a context manager that closes the link (not the bus, which
    belongs to the caller)."""

    def __init__(self, bus: can.BusABC, db, controllers: dict[str, CoefficientSet], cycles: int,
                 supervision: SupervisorConfig = SupervisorConfig(), active: Sequence[str] | None = None,
                 tracking: bool = True, link: LinkOptions | None = None):
        """``cycles``: the cycle log's capacity (the run's length)."""
        self.db = db
        self.io_map: RuntimeIo = runtime_io(db)
        self.io = CanIO(bus, db, self.io_map, timeout_cycles=supervision.detection.timeout_cycles)
        self.supervisor = Supervisor(self.io_map, controllers, supervision,
                                     active=list(active) if active is not None else None, tracking=tracking)
        rio = self.io_map
        self.log = CycleLog(cycles, [n.split(".", 1)[1] for n in rio.inputs],
                            [rio.loop_label(j) for j in range(len(rio.outputs))])
        self.link = self._ring = self._publisher = None
        self.executor: Executor | None = None
        if link is not None and (link.listen or link.connect):
            self._open_link(link)

    def _open_link(self, options: LinkOptions) -> None:
        try:
            self.link = ZenohLink(self.supervisor, self.db, options.bench, listen=options.listen,
                                  connect=options.connect, on_accepted=options.on_accepted)
        except Exception as exc:  # zenoh.ZError: the endpoint is taken or malformed
            where = ", ".join(options.listen + options.connect)
            raise LinkOpenError(f"cannot open the Zenoh link on {where}: {exc}") from exc
        self.supervisor.set_event_sink(self.link.publish_event)
        if options.telemetry:
            self._ring = TelemetryRing(self.io_map)
            self._publisher = TelemetryPublisher(self.link.session, options.bench, self.io_map, self._ring)

    def run(self, clock: Clock, cycles: int | None = None, policy: OverrunPolicy = OverrunPolicy.SKIP,
            sync: bool = False, input_wait_s: float = 0.0, stop=None) -> RunStats:
        """Run ``cycles`` cycles (default: the log's capacity) on ``clock``; see
        :class:`runtime.executor.Executor` for ``sync``, ``input_wait_s`` and ``stop``."""
        self.executor = Executor(self.supervisor, self.io, clock, self.log, policy, telemetry=self._ring,
                                 sync=sync, input_wait_s=input_wait_s, stop=stop)
        return self.executor.run(self.log.capacity if cycles is None else cycles)

    def close(self) -> None:
        if self._publisher is not None:
            self._publisher.close()
            self._publisher = None
        if self.link is not None:
            self.link.close()
            self.link = None

    def __enter__(self) -> Runtime:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
