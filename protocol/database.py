"""Loading the CAN database (DBC) and naming its signals.

The packaged ``boiler_header.dbc`` is loaded once and cached. The cached
cantools ``Database`` is shared by every caller: treat it as read-only.
"""

from __future__ import annotations

import functools
import importlib.resources
import os
from dataclasses import dataclass

import cantools
from cantools.database.can import Database, Message, Signal

from protocol.errors import DatabaseError, UnknownSignalError

DEFAULT_DBC = "boiler_header.dbc"
E2E_CRC_SIGNAL = "E2E_CRC"
E2E_COUNTER_SIGNAL = "E2E_Counter"
E2E_SIGNALS = frozenset((E2E_CRC_SIGNAL, E2E_COUNTER_SIGNAL))
E2E_DATA_ID_ATTRIBUTE = "E2E_DataID"


@dataclass(frozen=True, slots=True)
class SignalRef:
    """One signal of one message, with its physical range in ``unit``.

    ``scale`` and ``offset`` map raw to physical: physical = raw * scale + offset,
    so ``scale`` is also the quantization step in ``unit``.
    """

    message: str
    signal: str
    frame_id: int
    minimum: float
    maximum: float
    unit: str
    scale: float
    offset: float = 0.0

    @property
    def qualified_name(self) -> str:
        """``"Message.Signal"``, the form ``resolve_signal`` accepts."""
        return f"{self.message}.{self.signal}"


def _can_database(db: object, source: str) -> Database:
    if not isinstance(db, Database):
        raise DatabaseError(f"{source} is not a CAN database")
    return db


@functools.cache
def _default_database() -> Database:
    text = (
        importlib.resources.files(__package__).joinpath(DEFAULT_DBC).read_text("utf-8")
    )
    # strict=True makes cantools reject overlapping signals and signals that
    # do not fit their message.
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    return _can_database(db, DEFAULT_DBC)


def load_database(path: str | os.PathLike[str] | None = None) -> Database:
    """The packaged boiler/header database (cached), or the DBC at ``path`` (not cached)."""
    if path is None:
        return _default_database()
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except OSError as exc:
        raise DatabaseError(f"cannot read {os.fspath(path)}: {exc.strerror or exc}") from None
    except Exception as exc:  # cantools' parse and consistency errors, whose text can quote the whole file
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else type(exc).__name__
        raise DatabaseError(f"{os.fspath(path)} is not a DBC cantools accepts: {first}") from None
    return _can_database(db, os.fspath(path))


def get_message(db: Database, message_name: str) -> Message:
    """Message ``message_name`` of ``db``; UnknownSignalError if absent."""
    try:
        return db.get_message_by_name(message_name)
    except KeyError:
        raise UnknownSignalError(
            message_name, None, f"unknown message {message_name!r}"
        ) from None


def _get_signal(message: Message, signal_name: str) -> Signal:
    try:
        return message.get_signal_by_name(signal_name)
    except KeyError:
        raise UnknownSignalError(
            message.name,
            signal_name,
            f"unknown signal {signal_name!r} in message {message.name!r}",
        ) from None


def resolve_signal(db: Database, qualified_name: str) -> SignalRef:
    """The signal named ``"Message.Signal"`` in ``db``.

    Raises UnknownSignalError naming what is missing (message or signal), and
    DatabaseError if the signal has no declared minimum/maximum.
    """
    message_name, dot, signal_name = qualified_name.partition(".")
    if not dot or not message_name or not signal_name or "." in signal_name:
        raise UnknownSignalError(
            qualified_name, None, f"expected 'Message.Signal', got {qualified_name!r}"
        )
    message = get_message(db, message_name)
    signal = _get_signal(message, signal_name)
    if signal.minimum is None or signal.maximum is None:
        raise DatabaseError(f"signal {signal.name!r} declares no range", message.name)
    return SignalRef(
        message=message.name,
        signal=signal.name,
        frame_id=message.frame_id,
        minimum=float(signal.minimum),
        maximum=float(signal.maximum),
        unit=signal.unit or "",
        scale=float(signal.scale),
        offset=float(signal.offset),
    )


def e2e_data_id(message: Message) -> int | None:
    """The message's E2E data ID, or None if it is not E2E protected.

    Protected means: E2E_CRC and E2E_Counter signals and an explicit
    E2E_DataID attribute. Having only some of these is a DatabaseError, since
    silently treating a half-configured message as unprotected would drop its
    integrity check.
    """
    names = {signal.name for signal in message.signals}
    has_signals = E2E_SIGNALS.issubset(names)
    attribute = (
        message.dbc.attributes.get(E2E_DATA_ID_ATTRIBUTE) if message.dbc else None
    )
    if attribute is None and not (names & E2E_SIGNALS):
        return None
    if attribute is None or not has_signals:
        raise DatabaseError(
            "E2E protection needs signals E2E_CRC and E2E_Counter and an "
            "E2E_DataID attribute; only part of them is present",
            message.name,
        )
    _check_e2e_layout(message)
    return int(attribute.value)


def _check_e2e_layout(message: Message) -> None:
    # protocol.e2e works on bytes: CRC in byte 0, counter in the low nibble of
    # byte 1. The DBC must say the same, or the two would disagree silently.
    expected = {E2E_CRC_SIGNAL: (0, 8), E2E_COUNTER_SIGNAL: (8, 4)}
    for name, (start, length) in expected.items():
        signal = message.get_signal_by_name(name)
        if (
            signal.start != start
            or signal.length != length
            or signal.byte_order != "little_endian"
            or signal.is_signed
            or signal.scale != 1
            or signal.offset != 0
        ):
            raise DatabaseError(
                f"signal {name!r} must be unsigned Intel {start}|{length} with scale 1, "
                "offset 0 (the E2E layout)",
                message.name,
            )


FEEDBACK_ATTRIBUTE = "FeedbackOf"


def feedback_signals(db: Database) -> dict[str, str]:
    """``{"Actuator.Signal": "Feedback.Signal"}`` from the signals' FeedbackOf attribute.

    A feedback signal reports the position an actuator actually took, in the actuator
    signal's units; the runtime compares the two to detect a stuck actuator.
    """
    links: dict[str, str] = {}
    for message in db.messages:
        for signal in message.signals:
            attribute = signal.dbc.attributes.get(FEEDBACK_ATTRIBUTE) if signal.dbc else None
            target = attribute.value if attribute is not None else ""
            if not target:
                continue
            actuator = resolve_signal(db, target)  # names what is missing if the link is broken
            links[actuator.qualified_name] = f"{message.name}.{signal.name}"
    return links
