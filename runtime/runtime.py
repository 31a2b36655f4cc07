"""The runtime as one object: the bus adapter, the supervisor, the cycle log, the executor and
the optional Zenoh link (deployments, status, commands, events, telemetry).

Everything that runs the runtime builds it here, in one process or as its own process::

    with Runtime(bus, db, {"pi": coeffs}, cycles=601) as rt:
        stats = rt.run(VirtualClock(plant.advance_to))

The bus is any python-can bus (``virtual``, ``socketcan``, a python-can-remote client, or
:class:`runtime.zenoh_bus.ZenohBus`), or a function that opens one on the link's Zenoh
session; the DBC says what the runtime reads and drives (:func:`runtime.io_map.runtime_io`);
the controllers are loaded coefficient files.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from typing import TYPE_CHECKING

import can

from protocol.coefficients import CoefficientSet, SignatureVerifier
from runtime.can_io import CanIO
from runtime.clock import Clock
from runtime.config import SupervisorConfig
from runtime.executor import CycleProbe, Executor, OverrunPolicy, RunStats
from runtime.io_map import RuntimeIo, runtime_io
from runtime.record import CycleLog, ring_rows
from runtime.supervisor import Supervisor
from runtime.telemetry import TelemetryPublisher, TelemetryRing

if TYPE_CHECKING:  # zenoh loads only with a link
    import os

    import zenoh

    from protocol.secoc import SecOcKey
    from runtime.zenoh_link import ZenohSettings

BusOpener = Callable[["zenoh.Session | None"], can.BusABC]
"""Opens the runtime's bus given the link's Zenoh session (None without a link)."""


class LinkOpenError(RuntimeError):
    """The runtime's Zenoh link could not be opened (endpoint taken or malformed)."""


@dataclass(frozen=True)
class LinkOptions:
    """The runtime's Zenoh peer: ``listen``/``connect`` endpoints (``tcp/127.0.0.1:7447``),
    the bench name in its key expressions, how long a query waits for a cycle boundary (give it
    several wall periods), ``durable()``, which an applied request's reply waits for (True once
    it is persisted), the keys a deployment must be signed by (None: signatures are not
    checked), and the session's settings (runtime.zenoh_link.ZenohSettings)."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    bench: str = "default"
    reply_timeout_s: float = 5.0
    durable: Callable[[], bool] | None = None
    trusted: SignatureVerifier | None = None
    settings: ZenohSettings | None = None  # TLS identity, ACL, allowed operators (None: a plain peer)


class Runtime:
    """One runtime on one bus; a context manager that closes the link, and the bus if it
    opened it (a bus it was given belongs to the caller)."""

    def __init__(self, bus: can.BusABC | BusOpener, db, controllers: dict[str, CoefficientSet], cycles: int,
                 supervision: SupervisorConfig = SupervisorConfig(), active: Sequence[str] | None = None,
                 tracking: bool = True, link: LinkOptions | None = None, timeout_cycles: int | None = None,
                 can_command_key: SecOcKey | str | os.PathLike[str] | None = None):
        """``bus``: a python-can bus, or a :data:`BusOpener` (anything callable) called once the
        link is open (plant I/O on the link's own session, :class:`runtime.zenoh_bus.ZenohBus`);
        a bus opened so is the runtime's, shut down by :meth:`close` before the link.
        ``cycles``: the run's length; the cycle log keeps all of them, or the newest that
        :data:`runtime.record.RING_BYTES` holds (:func:`runtime.record.ring_rows`). ``timeout_cycles``: the CAN
        adapter's input timeout, cycles (default: the supervision's detection timeout; a
        replay sets the recorded adapter's). ``can_command_key``: the key, or its file, that CAN
        commands must be authenticated with (:class:`runtime.can_io.CanIO`; None: unauthenticated)."""
        self.db = db
        self.io_map: RuntimeIo = runtime_io(db)
        self.supervisor = Supervisor(self.io_map, controllers, supervision,
                                     active=list(active) if active is not None else None, tracking=tracking)
        rio = self.io_map
        self.cycles = cycles
        inputs, outputs = _columns(rio.inputs), _columns(rio.outputs)
        self.log = CycleLog(ring_rows(cycles, len(inputs), len(outputs)), inputs, outputs)
        self.link = self._ring = self._publisher = None
        self.executor: Executor | None = None
        self._opened_bus: can.BusABC | None = None
        try:
            if link is not None and (link.listen or link.connect):
                self._open_link(link)
            if callable(bus):
                bus = self._opened_bus = bus(self.link.session if self.link is not None else None)
            self.bus = bus
            timeout = supervision.detection.timeout_cycles if timeout_cycles is None else timeout_cycles
            # Two frames a cycle of every message the DBC has (64 at least): a large plant's frames
            # are all read in their cycle, and a flood still costs bounded work.
            self.io = CanIO(bus, db, rio, timeout_cycles=timeout, command_key=can_command_key,
                            max_frames_per_cycle=max(64, 2 * len(db.messages)))
        except BaseException:
            self.close()  # what is open so far: the link, the bus it opened
            raise

    def _open_link(self, options: LinkOptions) -> None:
        # Imported here: zenoh costs a third of a second at start-up, and most runs have no link.
        from runtime.zenoh_link import ZenohLink, zenoh_failure

        try:
            self.link = ZenohLink(self.supervisor, self.db, options.bench, listen=options.listen,
                                  connect=options.connect,
                                  reply_timeout_s=options.reply_timeout_s, durable=options.durable,
                                  trusted=options.trusted, settings=options.settings)
        except Exception as exc:  # zenoh.ZError: the endpoint is taken or malformed
            raise LinkOpenError(zenoh_failure(exc, [*options.listen, *options.connect])) from exc
        self.supervisor.set_event_sink(self.link.publish_event)
        self._ring = TelemetryRing(self.io_map)
        self._publisher = TelemetryPublisher(self.link.session, options.bench, self.io_map, self._ring)

    def run(self, clock: Clock, cycles: int | None = None, policy: OverrunPolicy = OverrunPolicy.SKIP,
            sync: bool = False, input_wait_s: float = 0.0, stop=None, disable_gc: bool = True,
            judge_age: bool = True, probe: CycleProbe | None = None) -> RunStats:
        """Run ``cycles`` cycles (default: the run's length given at construction) on ``clock``; see
        :class:`runtime.executor.Executor` for ``sync``, ``input_wait_s``, ``stop``, ``probe`` and
        ``disable_gc`` (the garbage collector off inside a wall-time loop). ``judge_age``: in
        wall time, frames older than the detection timeout by their receive stamp are stale
        (:meth:`runtime.can_io.CanIO.use_clock`); False where the bus stamps frames on another
        host's clock (a python-can-remote server elsewhere)."""
        if judge_age:
            self.io.use_clock(clock, self.supervisor.Ts)
        self.executor = Executor(self.supervisor, self.io, clock, self.log, policy, disable_gc=disable_gc,
                                 telemetry=self._ring, sync=sync, input_wait_s=input_wait_s, stop=stop,
                                 probe=probe)
        return self.executor.run(self.cycles if cycles is None else cycles)

    def close(self) -> None:
        if self._publisher is not None:
            self._publisher.close()
            self._publisher = None
        if self._opened_bus is not None:  # before the link: a ZenohBus lives on its session
            self._opened_bus.shutdown()
            self._opened_bus = None
        if self.link is not None:
            self.link.close()
            self.link = None

    def __enter__(self) -> Runtime:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _columns(names: Sequence[str]) -> list[str]:
    """The cycle log's column names for qualified signal names: the bare signal names, or the
    qualified ones when two messages share a signal name (the multi-boiler's five DrumLevel)."""
    bare = [n.split(".", 1)[1] for n in names]
    return bare if len(set(bare)) == len(bare) else list(names)
