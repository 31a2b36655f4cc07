"""What one process of a fleet runs: a :class:`NodeSpec`, written by the orchestrator
(fieldloop.fleet) as JSON and read back by the child (fieldloop.fleet_node).

The file crosses a process boundary, so the child treats it as input: bounded in size before it
is parsed, every field checked for its type and range, a refusal naming the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from protocol.errors import ConfigurationError
from protocol.strict_json import read_strict_json

MAX_SPEC_BYTES = 256 * 1024  # a 1000-boiler plant process's spec is about 20 KiB
MAX_BOILERS = 1000
MAX_CYCLES = 10**8  # exchanges a node may plan (minutes * 60 / Ts): a year at 0.3 s
ROLES = ("router", "plant", "runtime")


@dataclass(frozen=True)
class LoopSpec:
    """A loop the plant reports figures for: its name, the sensor it regulates, its setpoint
    (the sensor's DBC unit)."""

    name: str
    signal: str  # Message.Signal
    setpoint: float


@dataclass(frozen=True)
class NodeSpec:
    """One fleet process. ``boilers``: (boiler, owning runtime) pairs it serves (a runtime
    process's own index in every pair); ``router``: the Zenoh router every node is a client of.
    Times: ``Ts`` and ``minutes`` in plant time; ``rate_hz``: at most this many exchanges per
    wall second per boiler (None: as fast as the lock-step goes); ``answer_timeout_s``: wall
    time a plant waits for a live runtime's answer, and a runtime for its plant's frames."""

    role: str
    index: int
    fleet: str
    router: str
    report: str  # where the child writes its JSON report
    ready: str  # the rendezvous: the child writes this file once set up ...
    epoch: str  # ... and starts when the orchestrator writes the shared epoch here
    boilers: tuple[tuple[int, int], ...] = ()
    minutes: float = 60.0
    Ts: float = 6.0
    coefficients: str = ""  # runtime: the coefficient file every boiler's loops run
    loops: tuple[LoopSpec, ...] = ()  # plant: the loops to report figures for
    load_step: tuple[float, float] = (10.0, 30.0)  # plant: (minute, kpph) header load step
    watchdog_s: float = 30.0  # plant: plant seconds without actuator frames before the safe values
    safe_values: tuple[tuple[str, float], ...] = (("FiringRate", 0.3),)
    rate_hz: float | None = None
    answer_timeout_s: float = 30.0

    def bench(self, boiler: int) -> str:
        """The Zenoh bench chunk of one boiler: its keys are ``fieldloop/<fleet>-b<n>/...``."""
        return f"{self.fleet}-b{boiler}"

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self)))


def read_spec(path: str | Path) -> NodeSpec:
    """The spec at ``path``, or ConfigurationError naming the field."""
    try:
        doc = read_strict_json(path, MAX_SPEC_BYTES)  # size- and depth-bounded, no duplicate keys
    except (OSError, ValueError) as exc:  # StrictJsonError
        raise ConfigurationError(str(path), f"not a fleet node spec: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigurationError("$", "a fleet node spec is a JSON object")
    unknown = sorted(set(doc) - set(NodeSpec.__dataclass_fields__))
    if unknown:
        raise ConfigurationError(unknown[0], "unknown field")
    role = _text(doc.get("role"), "role")
    if role not in ROLES:
        raise ConfigurationError("role", f"{role!r} is not one of {', '.join(ROLES)}")
    get = doc.get
    spec = NodeSpec(
        role=role, index=_count(get("index"), "index"), fleet=_text(get("fleet"), "fleet"),
        router=_text(get("router"), "router"), report=_text(get("report"), "report"),
        ready=_text(get("ready"), "ready"), epoch=_text(get("epoch"), "epoch"),
        boilers=tuple((_count(b, f"boilers[{i}][0]"), _count(r, f"boilers[{i}][1]"))
                      for i, (b, r) in enumerate(_pairs(get("boilers", []), "boilers", MAX_BOILERS))),
        minutes=_positive(get("minutes", 60.0), "minutes"), Ts=_positive(get("Ts", 6.0), "Ts"),
        coefficients=_text(get("coefficients", ""), "coefficients"),
        loops=tuple(_loop(loop, f"loops[{i}]") for i, loop in enumerate(_items(get("loops", []), "loops", 64))),
        load_step=tuple(_finite(v, f"load_step[{i}]")  # type: ignore[arg-type]
                        for i, v in enumerate(_pairs([get("load_step", [10.0, 30.0])], "load_step", 1)[0])),
        watchdog_s=_positive(get("watchdog_s", 30.0), "watchdog_s"),
        safe_values=tuple((_text(n, f"safe_values[{i}][0]"), _finite(v, f"safe_values[{i}][1]"))
                          for i, (n, v) in enumerate(_pairs(get("safe_values", []), "safe_values", 64))),
        rate_hz=None if get("rate_hz") is None else _positive(get("rate_hz"), "rate_hz"),
        answer_timeout_s=_positive(get("answer_timeout_s", 30.0), "answer_timeout_s"))
    if not spec.minutes * 60.0 / spec.Ts <= MAX_CYCLES:
        raise ConfigurationError("Ts", f"{spec.minutes:g} min at Ts = {spec.Ts:g} s is more than {MAX_CYCLES} exchanges")
    return spec


def _text(value, field: str) -> str:
    if not isinstance(value, str) or len(value) > 4096:
        raise ConfigurationError(field, "must be a string of at most 4096 characters")
    return value


def _count(value, field: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 10**6:
        raise ConfigurationError(field, "must be an integer 0..1000000")
    return value


def _finite(value, field: str) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigurationError(field, "must be a finite number")
    return float(value)


def _positive(value, field: str) -> float:
    number = _finite(value, field)
    if not 0 < number < 1e9:
        raise ConfigurationError(field, "must be a positive number below 1e9")
    return number


def _items(value, field: str, most: int) -> list:
    if not isinstance(value, list) or len(value) > most:
        raise ConfigurationError(field, f"must be a list of at most {most} items")
    return value


def _pairs(value, field: str, most: int) -> list:
    items = _items(value, field, most)
    for i, item in enumerate(items):
        if not (isinstance(item, list) and len(item) == 2):
            raise ConfigurationError(f"{field}[{i}]" if most > 1 else field, "must be a pair [a, b]")
    return items


def _loop(value, field: str) -> LoopSpec:
    if not isinstance(value, dict):
        raise ConfigurationError(field, "must be an object with name, signal, setpoint")
    return LoopSpec(_text(value.get("name"), f"{field}.name"), _text(value.get("signal"), f"{field}.signal"),
                    _finite(value.get("setpoint"), f"{field}.setpoint"))
