"""``fieldloop monitor``: a live terminal view of one bench over Zenoh, read-only.

The monitor subscribes to the runtime's telemetry (``fieldloop/<bench>/runtime/telemetry``,
one JSON sample per cycle, format in :mod:`runtime.telemetry`) and events
(``fieldloop/<bench>/runtime/events``) and declares nothing else: no publisher, no queryable,
no query, no liveliness token, and it opens no CAN bus. It cannot change the bench.

Two parts, kept apart so the view is testable without a terminal:

- :class:`MonitorModel` folds samples and events into a :class:`MonitorView` (pure: the wall
  time is an argument);
- :func:`render` turns a view into ``rich`` tables; the command shows them with
  ``rich.live.Live`` (or prints one frame with ``--once``).

Lateness and compute time are in wall seconds as the executor measures them (zero in virtual
time); the statistics are over the last ``window`` samples received. Integrity counters are
the runtime's cumulative CAN adapter counts, with their increase over the window.
"""

from __future__ import annotations

import collections
import json
import queue
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import click
import numpy as np

from fieldloop_cli.certs import zenoh_options, zenoh_settings
from protocol import keys
from protocol.database import load_database, resolve_signal

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
FALLBACK = "FALLBACK"
_SAMPLE_KEYS = ("k", "t", "lateness_s", "compute_s", "y", "valid", "u", "modes", "faults",
                "integrity_errors", "timeouts")


@dataclass(frozen=True)
class Stats:
    """p50 / p99 / max of a windowed quantity, s; None without samples."""

    p50: float | None
    p99: float | None
    max: float | None


@dataclass(frozen=True)
class SignalRow:
    name: str
    unit: str
    value: float | None  # None: the runtime had no value (JSON null)
    valid: bool


@dataclass(frozen=True)
class LoopRow:
    name: str
    unit: str
    output: float | None
    mode: str
    since: int  # the cycle the mode was entered, or (not since_seen) the first sample in it
    since_seen: bool  # the monitor saw the change (else the mode began at or before ``since``)
    faults: tuple[str, ...]


@dataclass(frozen=True)
class EventRow:
    cycle: int
    kind: str
    loop: str | None
    detail: str


@dataclass(frozen=True)
class MonitorView:
    """What one frame of the monitor shows."""

    bench: str
    samples: int  # telemetry samples folded
    cycle: int | None  # the last sample's cycle
    t: float | None  # its loop time, s
    age_s: float | None  # wall seconds since it arrived
    inputs: tuple[SignalRow, ...]
    loops: tuple[LoopRow, ...]
    window: int  # samples the statistics below cover
    lateness: Stats
    compute: Stats
    fallback_samples: int  # samples in the window with a loop in FALLBACK
    integrity_errors: int  # cumulative, as the runtime counts them
    timeouts: int
    integrity_errors_window: int  # increase over the window
    timeouts_window: int
    missed_samples: int  # cycles with no sample (gaps in k): telemetry dropped or lost
    restarts: int  # k went backwards: the runtime restarted
    malformed: int  # payloads that were not a sample or an event
    last_error: str | None
    events: tuple[EventRow, ...]  # newest last
    event_count: int


class MonitorModel:
    """Folds telemetry samples and events into a view. No I/O, no clock."""

    def __init__(self, bench: str, units: Mapping[str, str], window: int = 600, event_count: int = 10):
        """``units``: signal or loop name -> unit (bare names, as telemetry carries them);
        ``window``: samples for the statistics; ``event_count``: events kept for display."""
        if window < 1 or event_count < 1:
            raise ValueError(f"window and event_count must be >= 1, got {window}, {event_count}")
        self.bench, self._units = bench, dict(units)
        self._lateness: collections.deque[float] = collections.deque(maxlen=window)
        self._compute: collections.deque[float] = collections.deque(maxlen=window)
        self._counts: collections.deque[tuple[int, int]] = collections.deque(maxlen=window)
        self._fallback: collections.deque[bool] = collections.deque(maxlen=window)
        self._events: collections.deque[EventRow] = collections.deque(maxlen=event_count)
        self._last: dict[str, Any] | None = None
        self._arrived: float | None = None
        self._since: dict[str, tuple[str, int, bool]] = {}  # loop -> (mode, cycle, change seen)
        self.samples = self.missed = self.restarts = self.malformed = self.event_total = 0
        self.last_error: str | None = None

    def add_sample(self, payload: bytes | str | Mapping[str, Any], now: float) -> bool:
        """Fold one telemetry sample that arrived at wall time ``now`` (s); False (and
        counted) if it is not one."""
        try:
            sample = _sample(payload)
        except (ValueError, TypeError, KeyError) as exc:
            self._reject(f"telemetry: {exc}")
            return False
        k = sample["k"]
        if self._last is not None:
            gap = k - self._last["k"]
            if gap <= 0:
                self.restarts += 1
                for window in (self._lateness, self._compute, self._counts, self._fallback):
                    window.clear()
                self._since.clear()
            else:
                self.missed += gap - 1
        for loop, mode in sample["modes"].items():
            known = self._since.get(loop)
            if known is None or known[0] != mode:
                self._since[loop] = (mode, k, known is not None)
        self._lateness.append(float(sample["lateness_s"]))
        self._compute.append(float(sample["compute_s"]))
        self._counts.append((sample["integrity_errors"], sample["timeouts"]))
        self._fallback.append(FALLBACK in sample["modes"].values())
        self._last, self._arrived = sample, now
        self.samples += 1
        return True

    def add_event(self, payload: bytes | str | Mapping[str, Any]) -> bool:
        """Fold one supervisor event (``Event.as_dict()``); False (and counted) if not one."""
        try:
            event = json.loads(payload) if isinstance(payload, (bytes, str)) else payload
            row = EventRow(int(event["cycle"]), str(event["kind"]), event.get("loop"), str(event["detail"]))
        except (ValueError, TypeError, KeyError) as exc:
            self._reject(f"event: {exc!r}")
            return False
        self._events.append(row)
        self.event_total += 1
        return True

    def _reject(self, why: str) -> None:
        self.malformed += 1
        self.last_error = why

    def view(self, now: float) -> MonitorView:
        last = self._last
        first_counts = self._counts[0] if self._counts else (0, 0)
        integrity, timeouts = (last["integrity_errors"], last["timeouts"]) if last else (0, 0)
        return MonitorView(
            bench=self.bench,
            samples=self.samples,
            cycle=last["k"] if last else None,
            t=last["t"] if last else None,
            age_s=now - self._arrived if self._arrived is not None else None,
            inputs=self._input_rows(last),
            loops=self._loop_rows(last),
            window=len(self._lateness),
            lateness=_stats(self._lateness),
            compute=_stats(self._compute),
            fallback_samples=sum(self._fallback),
            integrity_errors=integrity,
            timeouts=timeouts,
            integrity_errors_window=integrity - first_counts[0],
            timeouts_window=timeouts - first_counts[1],
            missed_samples=self.missed,
            restarts=self.restarts,
            malformed=self.malformed,
            last_error=self.last_error,
            events=tuple(self._events),
            event_count=self.event_total,
        )

    def _input_rows(self, last) -> tuple[SignalRow, ...]:
        if last is None:
            return ()
        return tuple(SignalRow(name, self._units.get(name, ""), value, bool(last["valid"].get(name, False)))
                     for name, value in last["y"].items())

    def _loop_rows(self, last) -> tuple[LoopRow, ...]:
        if last is None:
            return ()
        return tuple(
            LoopRow(name, self._units.get(name, ""), last["u"].get(name), mode, self._since[name][1],
                    self._since[name][2], tuple(last["faults"].get(name, ())))
            for name, mode in last["modes"].items()
        )


def _sample(payload) -> dict[str, Any]:
    """A telemetry sample, checked enough that folding it cannot fail."""
    sample = json.loads(payload) if isinstance(payload, (bytes, str)) else dict(payload)
    if not isinstance(sample, dict):
        raise ValueError(f"expected a JSON object, got {type(sample).__name__}")
    missing = [key for key in _SAMPLE_KEYS if key not in sample]
    if missing:
        raise KeyError(f"sample lacks {', '.join(missing)}")
    for key in ("k", "integrity_errors", "timeouts"):
        if not isinstance(sample[key], int) or isinstance(sample[key], bool):
            raise ValueError(f"{key} must be an integer, got {sample[key]!r}")
    for key in ("t", "lateness_s", "compute_s"):
        float(sample[key])
    for key in ("y", "valid", "u", "modes", "faults"):
        if not isinstance(sample[key], dict):
            raise ValueError(f"{key} must be an object")
    return sample


def _stats(values: Sequence[float]) -> Stats:
    if not values:
        return Stats(None, None, None)
    a = np.asarray(values)
    return Stats(float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max()))


# --- rendering -------------------------------------------------------------------------------


def render(view: MonitorView):
    """The view as ``rich`` renderables (a Group of tables)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    if view.cycle is None:
        head = f"fieldloop monitor   bench {view.bench}   waiting for telemetry"
    else:
        age = f"{view.age_s:.1f} s ago" if view.age_s is not None else ""
        head = (f"fieldloop monitor   bench {view.bench}   cycle {view.cycle}   t {view.t:g} s   "
                f"samples {view.samples}   last {age}")
    parts: list = [Text(head, style="bold")]

    signals = Table(title="Inputs", title_justify="left", expand=False)
    for column, justify in (("signal", "left"), ("value", "right"), ("unit", "left"), ("valid", "left")):
        signals.add_column(column, justify=justify)
    for row in view.inputs:
        signals.add_row(row.name, _value(row.value), row.unit,
                        "yes" if row.valid else Text("NO", style="bold red"))
    parts.append(signals)

    loops = Table(title="Loops", title_justify="left")
    for column, justify in (("loop", "left"), ("output", "right"), ("unit", "left"), ("mode", "left"),
                            ("since", "right"), ("faults", "left")):
        loops.add_column(column, justify=justify)
    for row in view.loops:
        style = {"AUTO": "green", "MANUAL": "yellow", FALLBACK: "bold red"}.get(row.mode, "")
        since = str(row.since) if row.since_seen else f"<={row.since}"
        loops.add_row(row.name, _value(row.output), row.unit, Text(row.mode, style=style), since,
                      Text("+".join(row.faults), style="red") if row.faults else "-")
    parts.append(loops)

    cycle = Table(title=f"Cycle (last {view.window} samples)", title_justify="left")
    for column in ("", "p50", "p99", "max"):
        cycle.add_column(column, justify="right" if column else "left")
    for name, stats in (("lateness us", view.lateness), ("compute us", view.compute)):
        cycle.add_row(name, *(_micro(v) for v in (stats.p50, stats.p99, stats.max)))
    parts.append(cycle)

    counters = Table(title="Integrity", title_justify="left")
    for column in ("counter", "total", "in window"):
        counters.add_column(column, justify="left" if column == "counter" else "right")
    counters.add_row("integrity errors", str(view.integrity_errors), str(view.integrity_errors_window))
    counters.add_row("input timeouts", str(view.timeouts), str(view.timeouts_window))
    counters.add_row("samples with FALLBACK", "", str(view.fallback_samples))
    counters.add_row("telemetry samples missed", str(view.missed_samples), "")
    counters.add_row("runtime restarts", str(view.restarts), "")
    counters.add_row("malformed payloads", str(view.malformed), "")
    parts.append(counters)
    if view.last_error:
        parts.append(Text(f"last malformed payload: {view.last_error}", style="red"))

    events = Table(title=f"Events ({view.event_count} received, last {len(view.events)})", title_justify="left")
    for column in ("cycle", "kind", "loop", "detail"):
        events.add_column(column, justify="right" if column == "cycle" else "left")
    for row in view.events:
        events.add_row(str(row.cycle), row.kind, row.loop or "-", row.detail)
    parts.append(events)
    return Group(*parts)


def _value(v: float | None) -> str:
    return "-" if v is None else f"{v:.6g}"


def _micro(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e6:.0f}"


# --- command line ---------------------------------------------------------------------------


def signal_units(db) -> dict[str, str]:
    """Bare signal and loop names (as in telemetry) -> DBC unit."""
    from runtime.io_map import runtime_io

    io = runtime_io(db)
    return {name.split(".", 1)[1]: resolve_signal(db, name).unit for name in io.inputs + io.outputs}


class _Feed:
    """Zenoh callbacks (Zenoh's threads) -> a queue the display thread folds from."""

    def __init__(self, capacity: int = 100_000):
        self.queue: queue.Queue[tuple[str, bytes, float]] = queue.Queue(maxsize=capacity)
        self.overflow = 0

    def callback(self, kind: str):
        def put(sample) -> None:
            try:
                self.queue.put_nowait((kind, sample.payload.to_bytes(), time.monotonic()))
            except queue.Full:  # the display cannot keep up: drop, never block Zenoh (a
                self.overflow += 1  # dropped sample shows in the view as a missed one)
        return put


def _drain(feed: _Feed, model: MonitorModel, wait_s: float) -> None:
    try:
        item = feed.queue.get(timeout=wait_s)
    except queue.Empty:
        return
    while True:
        kind, payload, arrived = item
        if kind == "telemetry":
            model.add_sample(payload, arrived)
        else:
            model.add_event(payload)
        try:
            item = feed.queue.get_nowait()
        except queue.Empty:
            return


@click.command()
@click.option("--bench", default="default", show_default=True, help="Bench name (Zenoh key chunk).")
@click.option("--connect", "endpoints", multiple=True, default=[DEFAULT_ENDPOINT], show_default=True,
              help="Zenoh endpoint of the runtime (repeatable).")
@click.option("--dbc", "dbc_path", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="CAN database for the units [default: the packaged boiler_header.dbc].")
@click.option("--window", type=click.IntRange(min=1), default=600, show_default=True,
              help="Samples (cycles) the lateness statistics and window counters cover.")
@click.option("--events", "event_rows", type=click.IntRange(min=1), default=10, show_default=True,
              help="Events shown.")
@click.option("--once", is_flag=True, help="Print one frame after --samples samples and exit.")
@click.option("--samples", "min_samples", type=click.IntRange(min=1), default=10, show_default=True,
              help="With --once: telemetry samples to wait for.")
@click.option("--seconds", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this many seconds [default: run until Ctrl-C; with --once: wait at most 10 s].")
@click.option("--refresh", "refresh_hz", type=click.FloatRange(min=0.1, max=60), default=4.0, show_default=True,
              help="Screen refreshes per second.")
@zenoh_options("operator")
def monitor(bench, endpoints, dbc_path, window, event_rows, once, min_samples, seconds, refresh_hz, zenoh_config,
            certs_dir) -> None:
    """Live view of a bench over Zenoh: signals with units, loop modes and faults, cycle lateness,
    integrity counters, events. Read-only: it only subscribes."""
    import zenoh
    from rich.console import Console

    from runtime.telemetry import telemetry_key
    from runtime.zenoh_link import ZenohConfigError, zenoh_failure

    try:
        telemetry, events = telemetry_key(bench), keys.events_key(bench)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--bench") from exc
    settings = zenoh_settings(zenoh_config, certs_dir)
    endpoints = settings.endpoints(endpoints)
    model = MonitorModel(bench, signal_units(load_database(dbc_path)), window, event_rows)
    feed = _Feed()
    console = Console()
    limit = seconds if seconds is not None else (10.0 if once else None)
    try:
        session = settings.open("operator", connect=endpoints)
    except (zenoh.ZError, ZenohConfigError) as exc:  # a malformed endpoint or configuration
        raise click.ClickException(zenoh_failure(exc, endpoints)) from exc
    subscribers = []
    try:
        try:
            subscribers = [session.declare_subscriber(telemetry, feed.callback("telemetry")),
                           session.declare_subscriber(events, feed.callback("event"))]
        except zenoh.ZError as exc:
            raise click.ClickException(zenoh_failure(exc, endpoints)) from exc
        start = time.monotonic()

        def running() -> bool:
            return limit is None or time.monotonic() - start < limit

        if once:
            while model.samples < min_samples and running():
                _drain(feed, model, 0.05)
            console.print(render(model.view(time.monotonic())))
            if model.samples < min_samples:
                raise click.ClickException(f"{model.samples} of {min_samples} telemetry samples within "
                                           f"{limit:g} s on {telemetry} via {', '.join(endpoints)}")
            return
        from rich.live import Live

        with Live(render(model.view(time.monotonic())), console=console, refresh_per_second=refresh_hz,
                  screen=False) as live:
            try:
                while running():
                    _drain(feed, model, 1.0 / refresh_hz)
                    live.update(render(model.view(time.monotonic())))
            except KeyboardInterrupt:
                pass
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        session.close()
