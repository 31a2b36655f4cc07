"""A process-bench TOML file (examples/benches/*.toml) read and checked before anything starts.

Every key, its type and unit are in :data:`BENCH_SCHEMA` (JSON Schema; fieldloop.schema_check
turns a violation into a :class:`BenchFileError` naming the key); paths in the file are
relative to it, then to the working directory and the shipped examples.
"""

from __future__ import annotations

from pathlib import Path

from protocol.bounded_toml import load_toml
from fieldloop.process_bench import BenchSpec
from fieldloop.schema_check import SchemaChecker
from fieldloop.shipped import find_file
from protocol.errors import ConfigurationError

MAX_BENCH_BYTES = 64 * 1024  # a bench file is a few lines; refuse anything larger unread


def _num(description: str, unit: str, **bounds: float) -> dict:
    return {"type": "number", "description": description, "x-unit": unit, **bounds}


def _table(properties: dict, required: tuple[str, ...] = ()) -> dict:
    return {"type": "object", "additionalProperties": False, "properties": properties, "required": list(required)}


_PATH = {"type": "string", "minLength": 1, "maxLength": 4096}
BENCH_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "fieldloop process bench",
    "type": "object", "additionalProperties": False, "required": ["runtime"],
    "properties": {
        "bench": _table({"name": {"type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$"},
                         "minutes": _num("plant time to run", "min", exclusiveMinimum=0, maximum=1e6),
                         "rate_hz": _num("runtime cycles per wall second", "Hz", exclusiveMinimum=0, maximum=10000),
                         "sync": {"type": "boolean"}}),
        "bus": _table({"interface": {"enum": ["remote", "zenoh", "socketcan", "virtual"]},
                       "channel": {"type": "string", "maxLength": 256}}),
        "zenoh": _table({"port": {"type": "integer", "minimum": 1, "maximum": 65535}}),
        "runtime": _table({"coefficients": _PATH, "supervisor": _PATH, "state_dir": _PATH,
                           "Ts": _num("the controller period", "s", exclusiveMinimum=0)}, ("coefficients",)),
        "plant": _table({
            "model": {"enum": ["boiler_header"]},
            "watchdog_s": _num("plant seconds without actuator frames before the safe values", "s",
                               exclusiveMinimum=0),
            "safe_values": {"type": "object", "additionalProperties": _num("safe value", "the actuator's unit")},
            "load_steps": {"type": "array", "maxItems": 1000, "items": _table(
                {"at_min": _num("when", "min", minimum=0), "kpph": _num("header load step", "kpph")},
                ("at_min", "kpph"))},
        }),
    },
}


class BenchFileError(ConfigurationError):
    """A bench file that cannot start a bench; ``field`` names the culprit."""


_CHECKER = SchemaChecker(BENCH_SCHEMA, BenchFileError)


def load_bench_file(path: str | Path) -> BenchSpec:
    """The bench ``path`` as a :class:`BenchSpec`, or BenchFileError naming the key."""
    path = Path(path)
    doc = load_toml(path, MAX_BENCH_BYTES, BenchFileError)
    return bench_spec(doc, path.parent)


def bench_spec(doc: dict, base: Path) -> BenchSpec:
    """A parsed bench document as a BenchSpec (paths relative to ``base``)."""
    _CHECKER.check(doc)
    bench, bus, runtime, plant = (doc.get(k, {}) for k in ("bench", "bus", "runtime", "plant"))
    return BenchSpec(
        coeffs=find_file(runtime["coefficients"], base),
        supervisor=find_file(runtime["supervisor"], base) if "supervisor" in runtime else None,
        state_dir=base / runtime["state_dir"] if "state_dir" in runtime else None,
        Ts=float(runtime.get("Ts", 6.0)),
        bench=str(bench.get("name", "bench")), minutes=float(bench.get("minutes", 10.0)),
        rate_hz=float(bench.get("rate_hz", 20.0)), sync=bool(bench.get("sync", False)),
        interface=str(bus.get("interface", "remote")), channel=bus.get("channel"),
        zenoh_port=doc.get("zenoh", {}).get("port"),
        watchdog_s=float(plant.get("watchdog_s", 30.0)),
        safe=tuple(f"{k}={v}" for k, v in plant.get("safe_values", {"FiringRate": 0.3}).items()),
        load_steps=tuple((float(s["at_min"]), float(s["kpph"])) for s in plant.get("load_steps", [])),
    )
