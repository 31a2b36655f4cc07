"""Operator commands: one set of types whatever the transport (CAN command frame or Zenoh).

Transports only translate: :func:`from_can` turns a decoded ``RuntimeCommand`` frame into a
:class:`Command`, :func:`from_json` a Zenoh payload. The supervisor applies every command at
the next cycle boundary, in arrival order, and answers each with a :class:`Result`.
Loops are named by their actuator signal (``"BoilerActuators.FiringRate"``), by the
signal alone (``"FiringRate"``) or by their 1-based number; inputs likewise by sensor signal.

On CAN an operator sends :class:`CanCommandSender` frames: the ``RuntimeCommand`` frame and,
with a command key, the ``RuntimeCommandAuth`` frame that authenticates it (SecOC style,
:mod:`protocol.secoc`); :class:`runtime.can_io.CanIO` checks both.
"""

from __future__ import annotations

import enum
import json
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Union

from protocol.errors import ConfigurationError
from runtime.modes import LoopMode

if TYPE_CHECKING:
    from cantools.database.can import Database

    from protocol.secoc import SecOcKey

COMMAND_AUTH_MESSAGE = "RuntimeCommandAuth"


class Opcode(enum.IntEnum):
    """The DBC's CommandOpcode value table."""

    NONE = 0
    SET_MODE = 1
    SET_MANUAL_OUTPUT = 2
    SET_SETPOINT = 3
    SELECT_CONTROLLER = 4
    ROLLBACK = 5
    ACKNOWLEDGE = 6


class Refusal(enum.IntEnum):
    """Reason codes carried by CommandAck.Reason (0: accepted)."""

    NONE = 0
    MALFORMED = 1  # the command itself is not understood
    UNKNOWN_TARGET = 2  # no such loop, input or controller
    GUARD = 3  # the state machine's guard failed (faults, no controller)
    NOT_ALLOWED = 4  # the request makes no sense in the loop's mode
    OUT_OF_RANGE = 5  # value outside the signal's range or limits
    SPLITS_GROUP = 6  # the selection would split a MIMO controller's group
    NOTHING_TO_ROLL_BACK = 7
    REJECTED_FILE = 8  # a deployment the coefficient loader refused


@dataclass(frozen=True)
class SetMode:
    loop: str | int
    mode: LoopMode


@dataclass(frozen=True)
class SetManualOutput:
    loop: str | int
    value: float


@dataclass(frozen=True)
class SetSetpoint:
    input: str | int
    value: float


@dataclass(frozen=True)
class SelectController:
    name: str | int  # a loaded controller's name, or its 1-based slot number


@dataclass(frozen=True)
class Rollback:
    """Reinstate the controller set in force before the last deployment."""


@dataclass(frozen=True)
class Acknowledge:
    loop: str | int


Command = Union[SetMode, SetManualOutput, SetSetpoint, SelectController, Rollback, Acknowledge]


@dataclass(frozen=True)
class Result:
    accepted: bool
    cycle: int  # the cycle at whose boundary it was applied (or refused)
    reason: str = ""
    refusal: Refusal = Refusal.NONE
    detail: tuple = ()  # e.g. the loops a group request moved

    def as_dict(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "cycle": self.cycle, "reason": self.reason,
                "refusal": self.refusal.name, "detail": list(self.detail)}


class CommandError(ConfigurationError):
    """A command payload that cannot be understood; ``field`` names the culprit."""


def from_can(values: dict[str, float]) -> Command:
    """A decoded RuntimeCommand frame (signals by name) as a command."""
    try:
        op = Opcode(int(values["Opcode"]))
    except ValueError:
        raise CommandError("RuntimeCommand.Opcode", f"unknown opcode {values['Opcode']}") from None
    target = int(values["Target"])
    if op is Opcode.SET_MODE:
        return SetMode(target, LoopMode(int(values["Mode"])))
    if op is Opcode.SET_MANUAL_OUTPUT:
        return SetManualOutput(target, float(values["Value"]))
    if op is Opcode.SET_SETPOINT:
        return SetSetpoint(target, float(values["Value"]))
    if op is Opcode.SELECT_CONTROLLER:
        return SelectController(target)
    if op is Opcode.ROLLBACK:
        return Rollback()
    if op is Opcode.ACKNOWLEDGE:
        return Acknowledge(target)
    raise CommandError("RuntimeCommand.Opcode", "NONE is not a command")


def to_can(command: Command) -> dict[str, float]:
    """The RuntimeCommand signal values for ``command`` (without seq and E2E fields)."""
    values = {"Opcode": 0, "Target": 0, "Mode": 0, "Value": 0.0}
    if isinstance(command, SetMode):
        values.update(Opcode=Opcode.SET_MODE, Target=_number(command.loop), Mode=int(command.mode))
    elif isinstance(command, SetManualOutput):
        values.update(Opcode=Opcode.SET_MANUAL_OUTPUT, Target=_number(command.loop), Value=command.value)
    elif isinstance(command, SetSetpoint):
        values.update(Opcode=Opcode.SET_SETPOINT, Target=_number(command.input), Value=command.value)
    elif isinstance(command, SelectController):
        values.update(Opcode=Opcode.SELECT_CONTROLLER, Target=_number(command.name))
    elif isinstance(command, Rollback):
        values.update(Opcode=Opcode.ROLLBACK)
    elif isinstance(command, Acknowledge):
        values.update(Opcode=Opcode.ACKNOWLEDGE, Target=_number(command.loop))
    return {k: int(v) if k != "Value" else float(v) for k, v in values.items()}


class CanCommandSender:
    """Operator side of CAN commands: per command the RuntimeCommand frame (its own E2E alive
    counter) and, with a key, the RuntimeCommandAuth frame that must follow it."""

    def __init__(self, db: Database, key: SecOcKey | str | os.PathLike[str] | None = None) -> None:
        """``key``: the runtime's command key (or its file); None: unauthenticated frames only."""
        # Imported here: cryptography is start-up time the JSON path does not need.
        from protocol.codec import MessageCodec
        from protocol.secoc import FreshnessCounter, SecOcKey, auth_frame
        from runtime.io_map import COMMAND_MESSAGE

        self._codec = MessageCodec(db, COMMAND_MESSAGE)
        self._counter = 0
        self._key = key if key is None or isinstance(key, SecOcKey) else SecOcKey.load(key)
        self._auth_id: int | None = None
        if self._key is not None:
            names = {m.name: m.frame_id for m in db.messages}
            if COMMAND_AUTH_MESSAGE not in names or self._codec.data_id is None:
                raise ConfigurationError("key", f"the DBC has no {COMMAND_AUTH_MESSAGE} message (or "
                                         f"{COMMAND_MESSAGE} no E2E_DataID): commands cannot be authenticated")
            self._auth_id = names[COMMAND_AUTH_MESSAGE]
        self._freshness = FreshnessCounter()
        self._auth_frame = auth_frame

    def frames(self, command: Command, seq: int, now_ms: int | None = None) -> list[tuple[int, bytes]]:
        """``(frame ID, data)`` to send in this order for ``command`` with CommandSeq ``seq``;
        ``now_ms``: the sender's clock, ms since the epoch (default: the system clock)."""
        data = self._codec.encode(dict(to_can(command), CommandSeq=seq & 0xFF), self._counter)
        self._counter = (self._counter + 1) & 0xF
        frames = [(self._codec.frame_id, data)]
        if self._key is not None and self._auth_id is not None and self._codec.data_id is not None:
            fresh = self._freshness.next(time.time_ns() // 1_000_000 if now_ms is None else now_ms)
            mac = self._key.authenticate(self._codec.data_id, data, fresh)
            frames.append((self._auth_id, self._auth_frame(fresh, mac)))
        return frames


def _number(target: str | int) -> int:
    if not isinstance(target, int) or not 1 <= target <= 15:
        raise CommandError("RuntimeCommand.Target", f"CAN commands address 1..15 by number, got {target!r}")
    return target


_JSON_OPS = {
    "set_mode": (SetMode, ("loop", "mode")),
    "set_manual_output": (SetManualOutput, ("loop", "value")),
    "set_setpoint": (SetSetpoint, ("input", "value")),
    "select_controller": (SelectController, ("name",)),
    "rollback": (Rollback, ()),
    "acknowledge": (Acknowledge, ("loop",)),
}


def from_json(payload: bytes | str) -> Command:
    """``{"op": "set_mode", "loop": "FiringRate", "mode": "MANUAL"}`` and the like."""
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise CommandError("$", f"not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise CommandError("$", "must be an object")
    op = obj.get("op")
    if op not in _JSON_OPS:
        raise CommandError("$.op", f"unknown op {op!r}; known: {', '.join(_JSON_OPS)}")
    cls, fields = _JSON_OPS[op]
    extra = set(obj) - set(fields) - {"op"}
    if extra:
        raise CommandError(f"$.{sorted(extra)[0]}", f"unknown field for {op}")
    args = {}
    for name in fields:
        if name not in obj:
            raise CommandError(f"$.{name}", f"missing (needed by {op})")
        args[name] = _json_field(name, obj[name])
    return cls(**args)


def to_json(command: Command) -> bytes:
    for op, (cls, fields) in _JSON_OPS.items():
        if isinstance(command, cls):
            body = {"op": op}
            for name in fields:
                value = getattr(command, name)
                body[name] = value.name if isinstance(value, LoopMode) else value
            return json.dumps(body).encode()
    raise CommandError("$", f"not a command: {command!r}")


def _json_field(name: str, value: Any) -> Any:
    if name == "mode":
        if not isinstance(value, str) or value.upper() not in LoopMode.__members__:
            raise CommandError("$.mode", f"must be one of {', '.join(LoopMode.__members__)}")
        return LoopMode[value.upper()]
    if name == "value":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CommandError("$.value", "must be a number")
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise CommandError(f"$.{name}", "must be a name or a 1-based number")
    return value
