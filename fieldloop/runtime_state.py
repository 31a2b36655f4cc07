"""What a restarted ``fieldloop run`` takes over: the runtime's state directory.

``STATE_DIR/runtime_state.json`` records the supervisor's persistent state
(:class:`runtime.supervisor.SupervisorState`); ``STATE_DIR/controllers/<sha256>.json`` holds
every coefficient file it names, byte for byte as deployed::

    {"format": "fieldloop.runtime_state/1",
     "cycle": 812,                                      the cycle of the last change
     "controllers": [{"name": "pid", "sha256": "...", "source": "...",
                      "drives": ["BoilerActuators.FeedwaterFlow", ...]}, ...],
                                                        every loaded controller, in slot order;
                                                        "drives": [] is a staged one (standby)
     "modes": {"BoilerActuators.FeedwaterFlow": "AUTO", ...},        every loop
     "manual": {"BoilerActuators.FiringRate": 0.45},   the operator's value of each MANUAL loop
     "setpoints": {"BoilerSensors.DrumLevel": 0.9, ...},
     "history": [{"name": "pid", "previous": {"sha256": "...", "source": "..."}}, ...],
                                                        what rollback undoes, oldest first
                                                        ("previous": null: it unloads the name)
     "digest": "..."}                                   sha256 of the rest (sorted-key JSON)

A rolled-back deployment is simply not there. Loops and inputs are named by qualified signal
(two messages may share a bare signal name).

Writing: the supervisor hands each changed state to :meth:`StateWriter.offer` on the cycle
thread (a reference swap, never disk); the writer's own thread writes the coefficient files it
names first, then the state, each to a temporary file, fsync, ``os.replace``, fsync of the
directory, so a crash leaves the old state or the new one, never a mix. Reading: bounded in
size before parsing, then checked (format, digest, every named file present, its hash, the
loader, the signature with trusted keys); anything wrong is a :class:`StateFileError` naming the
file, never a silent fresh start (``--reset-state`` discards the state on purpose).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from protocol.coefficients import (
    MAX_FILE_BYTES, CoefficientError, CoefficientSet, SignatureVerifier, parse_coefficient_bytes,
)
from protocol.errors import ConfigurationError
from protocol.strict_json import StrictJsonError, parse_strict_json, read_bounded
from runtime.supervisor import ControllerRecord, HistoryRecord, SupervisorState, with_source

FORMAT = "fieldloop.runtime_state/1"
STATE_FILE = "runtime_state.json"
DISCARDED_FILE = "runtime_state.discarded.json"  # the last state --reset-state set aside
FILES_DIR = "controllers"
LEGACY_FILE = "active.json"  # older fieldloop: the last deployed file, nothing else
MAX_STATE_BYTES = 1024 * 1024  # a state names at most 16 controllers and 32 history entries
_FIELDS = ("format", "cycle", "controllers", "modes", "manual", "setpoints", "history", "digest")
_SHA256 = re.compile(r"[0-9a-f]{64}")
_RETRY_S = 1.0  # after a failed write (disk full, read-only): try again, with the newest state


class StateFileError(ConfigurationError):
    """The state directory cannot be taken over; ``field`` is the file, ``reason`` says why."""


@dataclass(frozen=True)
class RestoredState:
    """A state read back, with the coefficient set of every file it names (by sha256)."""

    path: Path
    state: SupervisorState
    files: Mapping[str, CoefficientSet]

    def controllers(self) -> dict[str, CoefficientSet]:
        """The loaded controllers by name, in slot order (a Supervisor is built from these)."""
        return {c.name: with_source(self.files[c.sha256], c.source) for c in self.state.controllers}

    def describe(self) -> str:
        """One line for the event log."""
        roles = [f"{c.name} {c.sha256[:12]} " + (f"on {', '.join(_bare(loop) for loop in c.drives)}"
                                                 if c.drives else "staged") for c in self.state.controllers]
        modes = ", ".join(f"{_bare(loop)} {mode}" for loop, mode in self.state.modes)
        return (f"state of cycle {self.state.cycle} restored from {self.path}: {'; '.join(roles)}; modes {modes}; "
                f"{len(self.state.history)} deployments to roll back")


def _bare(signal: str) -> str:
    return signal.split(".", 1)[-1]


# --- the document ------------------------------------------------------------------------------


def encode(state: SupervisorState) -> bytes:
    """The state file's bytes for ``state``."""
    body = {
        "format": FORMAT,
        "cycle": state.cycle,
        "controllers": [{"name": c.name, "sha256": c.sha256, "source": c.source, "drives": list(c.drives)}
                        for c in state.controllers],
        "modes": dict(state.modes),
        "manual": dict(state.manual),
        "setpoints": dict(state.setpoints),
        "history": [{"name": h.name, "previous": None if h.previous is None else
                     {"sha256": h.previous.sha256, "source": h.previous.source}} for h in state.history],
    }
    body["digest"] = _digest(body)
    return (json.dumps(body, indent=1, allow_nan=False) + "\n").encode()


def decode(data: bytes, path: Path) -> SupervisorState:
    """The state in ``data`` (read from ``path``, named in every error)."""
    try:
        doc = parse_strict_json(data)
    except StrictJsonError as exc:
        raise _damaged(path, str(exc)) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise _damaged(path, f"not a runtime state (format {FORMAT!r} expected)")
    if sorted(doc) != sorted(_FIELDS):
        raise _damaged(path, f"fields {sorted(doc)}, expected {sorted(_FIELDS)}")
    try:
        intact = doc["digest"] == _digest({k: v for k, v in doc.items() if k != "digest"})
    except ValueError:  # a NaN somewhere: never written by this module
        intact = False
    if not intact:
        raise _damaged(path, "its digest does not match its content (edited or damaged)")
    try:
        state = SupervisorState(
            cycle=_typed(doc["cycle"], int, "cycle"),
            controllers=tuple(_controller(c, f"controllers[{i}]")
                              for i, c in enumerate(_typed(doc["controllers"], list, "controllers"))),
            modes=_pairs(doc["modes"], str, "modes"),
            manual=_pairs(doc["manual"], float, "manual"),
            setpoints=_pairs(doc["setpoints"], float, "setpoints"),
            history=tuple(_history(h, f"history[{i}]") for i, h in enumerate(_typed(doc["history"], list, "history"))),
        )
    except ValueError as exc:
        raise _damaged(path, str(exc)) from None
    names = [c.name for c in state.controllers]
    if len(set(names)) != len(names):
        raise _damaged(path, f"a controller name appears twice in {names}")
    return state


def _digest(body: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def _damaged(path: Path, reason: str) -> StateFileError:
    return StateFileError(str(path), f"{reason}; the runtime will not guess what it was running: "
                                     "repair or remove it, or start with --reset-state to discard it")


def _typed(value: Any, kind: type, where: str) -> Any:
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ValueError(f"{where}: expected {kind.__name__}, got {type(value).__name__}")
    return value


def _pairs(value: Any, kind: type, where: str) -> tuple[tuple[str, Any], ...]:
    return tuple((name, _typed(v, kind, f"{where}.{name}")) for name, v in _typed(value, dict, where).items())


def _record(value: Any, where: str, drives: tuple[str, ...] = ()) -> ControllerRecord:
    sha = value.get("sha256")
    if not (isinstance(sha, str) and _SHA256.fullmatch(sha)):
        raise ValueError(f"{where}.sha256: expected 64 hex digits")
    return ControllerRecord(_typed(value.get("name", ""), str, f"{where}.name"), sha,
                            _typed(value.get("source"), str, f"{where}.source"), drives)


def _controller(value: Any, where: str) -> ControllerRecord:
    _typed(value, dict, where)
    drives = tuple(_typed(d, str, f"{where}.drives") for d in _typed(value.get("drives"), list, f"{where}.drives"))
    record = _record(value, where, drives)
    if not record.name:
        raise ValueError(f"{where}.name: empty")
    return record


def _history(value: Any, where: str) -> HistoryRecord:
    _typed(value, dict, where)
    previous = value.get("previous")
    name = _typed(value.get("name"), str, f"{where}.name")
    if previous is None:
        return HistoryRecord(name, None)
    record = _record(_typed(previous, dict, f"{where}.previous"), f"{where}.previous")
    return HistoryRecord(name, ControllerRecord(name, record.sha256, record.source))


def _records(state: SupervisorState) -> list[ControllerRecord]:
    """Every controller record the state names: the loaded ones, then those rollback brings back."""
    return [*state.controllers, *(h.previous for h in state.history if h.previous is not None)]


# --- the directory ---------------------------------------------------------------------------


class StateStore:
    """One runtime's state directory."""

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.path = self.directory / STATE_FILE
        self.files = self.directory / FILES_DIR

    def load(self, db, trusted: SignatureVerifier | None = None) -> RestoredState | None:
        """The persisted state, checked (None: the directory holds none); StateFileError if it
        cannot be taken over exactly."""
        if not self.path.exists():
            legacy = self.directory / LEGACY_FILE
            if legacy.exists():
                raise StateFileError(str(legacy), "written by an older fieldloop: it records only the last deployed "
                                                  "file, not which loops it drove, what was staged or rolled back, or "
                                                  "the loop modes; start with --reset-state to discard it")
            return None
        try:
            data = read_bounded(self.path, MAX_STATE_BYTES)
        except StrictJsonError as exc:
            raise _damaged(self.path, str(exc)) from None
        state = decode(data, self.path)
        files = {r.sha256: self._coefficients(r, db, trusted) for r in _records(state)}
        return RestoredState(self.path, state, files)

    def _coefficients(self, record: ControllerRecord, db, trusted: SignatureVerifier | None) -> CoefficientSet:
        path = self.files / f"{record.sha256}.json"
        try:
            coeffs = parse_coefficient_bytes(read_bounded(path, MAX_FILE_BYTES), db=db, source=record.source,
                                             trusted=trusted)
        except StrictJsonError as exc:  # missing, unreadable or too large
            raise _damaged(path, f"{record.name}'s coefficient file, named by {self.path}: {exc}") from None
        except CoefficientError as exc:
            raise _damaged(path, f"{record.name}'s coefficient file, named by {self.path}, is refused: {exc}") from None
        if coeffs.sha256 != record.sha256:
            raise _damaged(path, f"holds {coeffs.sha256[:12]}..., not the {record.sha256[:12]}... its name says")
        return coeffs

    def reset(self) -> str:
        """Set the state aside (``--reset-state``); says what was discarded, for the event log."""
        discarded = []
        for name, aside in ((STATE_FILE, DISCARDED_FILE), (LEGACY_FILE, LEGACY_FILE + ".discarded")):
            path = self.directory / name
            if path.exists():
                os.replace(path, self.directory / aside)
                discarded.append(f"{path} (kept as {aside})")
        if not discarded:
            return f"--reset-state: no state in {self.directory} to discard"
        return f"--reset-state: discarded {', '.join(discarded)}"

    def put_file(self, sha256: str, data: bytes) -> None:
        """Keep a coefficient file (the one a fresh start runs) under its hash."""
        self.files.mkdir(parents=True, exist_ok=True)
        path = self.files / f"{sha256}.json"
        if not path.exists():
            atomic_write(path, data)

    def write(self, state: SupervisorState) -> None:
        """The files ``state`` names (those not yet here), then the state; then forget files
        no longer named. OSError or ValueError (a file whose bytes nobody kept)."""
        self.files.mkdir(parents=True, exist_ok=True)
        named = set()
        for record in _records(state):
            path = self.files / f"{record.sha256}.json"
            named.add(path.name)
            if not path.exists():
                if record.document is None:
                    raise ValueError(f"{record.name}: no bytes of {path.name} to persist")
                atomic_write(path, record.document)
        atomic_write(self.path, encode(state))
        for path in self.files.iterdir():
            if path.name not in named:  # unreachable now: a later state can only name new deployments
                path.unlink(missing_ok=True)


def atomic_write(path: Path, data: bytes) -> None:
    """``data`` at ``path`` or the old content, whatever happens: tmp, fsync, replace, fsync dir."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)  # the rename itself, durable
    finally:
        os.close(fd)


class StateWriter:
    """Writes the states the supervisor hands over, on its own thread; the newest wins (states
    offered while a write runs are coalesced into one)."""

    def __init__(self, store: StateStore):
        self._store = store
        self._cond = threading.Condition()
        self._latest: SupervisorState | None = None
        self._offered = self._written = 0
        self._closed = False
        self._last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="state-writer", daemon=True)
        self._thread.start()

    def offer(self, state: SupervisorState) -> None:
        """The supervisor's state sink (cycle thread): a reference swap under a lock that the
        writer only holds for a swap, never for disk."""
        with self._cond:
            self._latest = state
            self._offered += 1
            self._cond.notify_all()

    def wait_durable(self, timeout_s: float = 5.0) -> bool:
        """True once every state offered so far is on disk (False: not within ``timeout_s``)."""
        with self._cond:
            target = self._offered
            return self._cond.wait_for(lambda: self._written >= target or self._closed, timeout_s) \
                and self._written >= target

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is pending, then stop."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._latest is not None or self._closed)
                if self._latest is None:
                    return
                state, seq, self._latest = self._latest, self._offered, None
            if self._write(state):
                with self._cond:
                    self._written = max(self._written, seq)
                    self._cond.notify_all()
                continue
            with self._cond:
                if self._latest is None:
                    self._latest = state  # nothing newer: this one again
                if not self._closed:
                    self._cond.wait(_RETRY_S)
                elif self._latest is state:
                    return  # closing on a disk that refuses: the error has been said

    def _write(self, state: SupervisorState) -> bool:
        try:
            self._store.write(state)
        except (OSError, ValueError) as exc:
            message = f"cannot persist the runtime's state in {self._store.directory}: {exc}"
            if message != self._last_error:  # once per distinct failure, not once per retry
                print(message, file=sys.stderr, flush=True)
                self._last_error = message
            return False
        self._last_error = None
        return True
