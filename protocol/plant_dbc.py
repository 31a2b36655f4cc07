"""The wire contract of a described plant: a DBC generated from a :class:`PlantDescription`.

Frames (classic CAN, 8 bytes, E2E protected like ``boiler_header.dbc``: ``E2E_CRC`` bits 0..7,
``E2E_Counter`` bits 8..11, an ``E2E_DataID`` attribute per message)::

    PlantSensors<k>           0x100 + k-1   Plant -> Runtime   plant outputs, model order
    PlantActuatorFeedback<k>  0x180 + k-1   Plant -> Runtime   "<input>Fb": the position taken
    PlantActuators<k>         0x200 + k-1   Runtime -> Plant   plant inputs, model order

``SIGNALS_PER_FRAME`` signals of ``SIGNAL_BITS`` bits each per frame, from bit 12 (Intel,
unsigned), as many frames as the signals need. The runtime's own messages (``Sync``,
``RuntimeStatus``, ``RuntimeCommand``, ``CommandAck``, ``RuntimeCommandAuth``,
``Heartbeat_Plant``, ``Heartbeat_Runtime``) are copied from the packaged ``boiler_header.dbc``,
frame IDs, data IDs, comments and value tables unchanged, so both DBCs speak one runtime
protocol, in one wire format (:data:`protocol.e2e.WIRE_FORMAT`, the last number of VERSION).

**Scaling.** A signal declared ``min..max`` (span ``S``) maps its range onto raw codes
``HEADROOM_COUNTS .. 2**SIGNAL_BITS - 1 - HEADROOM_COUNTS``: ``scale = S / (2**16 - 1 - 2 *
4096)``, ``offset = min - 4096 * scale``; resolution ``S / 57343``. The DBC range of a sensor or
feedback signal is the whole raw range, i.e. the declared range plus ``4096 * scale``
(``4096/57343``, 7.1 % of the span) on each side. Why headroom: the runtime's fault detector treats the ends of a DBC range as
implausible (a pegged raw code), while a transmitter or positioner legitimately reads at its
declared limit and a little past it (NAMUR NE 43 allows -1.25 %..+3.1 % over-range and puts its
failure levels within 6.25 %); with the headroom a reading at a limit, or just past it, is an
ordinary value, and the declared limits themselves encode to whole raw codes.

Actuator *commands* share their feedback's grid (same scale and offset, so a command and the
position reported for it are the same raw code) but declare exactly the actuator's range: the
runtime takes a command signal's DBC range as the limits of a loop no controller drives (and
its minimum as that loop's resting command), and the codec refuses to send what lies outside,
so the DBC must not offer values the actuator cannot take.

**Data IDs.** Every ``E2E_DataID`` shares the high byte of the runtime messages' data IDs, so
any two differ in the low byte only (the boiler DBC's rule: a different CRC for every payload,
masquerade detection); the plant's frames take the free low bytes in frame order.
"""

from __future__ import annotations

import copy
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

import cantools
from cantools.database.can import Bus, Database, Message, Node, Signal
from cantools.database.can.formats.dbc import DbcAttribute, DbcSpecifics
from cantools.database.conversion import LinearConversion

from protocol.bus_contract import SYNC_MESSAGE, BusContract
from protocol.coefficients import RUNTIME_NODE
from protocol.database import (
    E2E_COUNTER_SIGNAL,
    E2E_CRC_SIGNAL,
    E2E_DATA_ID_ATTRIBUTE,
    FEEDBACK_ATTRIBUTE,
    e2e_data_id,
    load_database,
)
from protocol.e2e import WIRE_FORMAT
from protocol.errors import DatabaseError
from protocol.plant_file import PlantDescription, PlantSignal, check_plant_description

SIGNAL_BITS = 16
HEADROOM_COUNTS = 4096
FIRST_SIGNAL_BIT = 12  # after the CRC byte and the counter nibble
FRAME_BYTES = 8
SIGNALS_PER_FRAME = (FRAME_BYTES * 8 - FIRST_SIGNAL_BIT) // SIGNAL_BITS
SENSOR_FRAME_BASE = 0x100
FEEDBACK_FRAME_BASE = 0x180
ACTUATOR_FRAME_BASE = 0x200
SENSOR_MESSAGE = "PlantSensors"
FEEDBACK_MESSAGE = "PlantActuatorFeedback"
ACTUATOR_MESSAGE = "PlantActuators"
FEEDBACK_SUFFIX = "Fb"
PLANT_NODE = "Plant"
HEARTBEAT_MESSAGE = "Heartbeat_Plant"
# In frame-ID order; the plant's frames go between Sync and RuntimeStatus.
RUNTIME_MESSAGES_BEFORE = ("Sync",)
RUNTIME_MESSAGES_AFTER = ("RuntimeStatus", "RuntimeCommand", "CommandAck", "RuntimeCommandAuth", "Heartbeat_Plant",
                          "Heartbeat_Runtime")
RUNTIME_MESSAGES = RUNTIME_MESSAGES_BEFORE + RUNTIME_MESSAGES_AFTER

_RAW_MAX = (1 << SIGNAL_BITS) - 1
_COUNTS_IN_RANGE = _RAW_MAX - 2 * HEADROOM_COUNTS


def signal_conversion(signal: PlantSignal) -> tuple[float, float, float, float]:
    """``(scale, offset, wire_minimum, wire_maximum)`` of ``signal`` (module docstring):
    physical = raw * scale + offset, raw 0..2**16-1, the wire range the whole raw range (the
    DBC range of sensor and feedback signals)."""
    lo, hi = float(signal.minimum), float(signal.maximum)
    scale = (hi - lo) / _COUNTS_IN_RANGE
    offset = lo - HEADROOM_COUNTS * scale
    return scale, offset, offset, offset + _RAW_MAX * scale


def plant_database(desc: PlantDescription) -> tuple[Database, BusContract]:
    """The generated DBC of ``desc`` (as cantools reads its text back) and where each plant
    signal travels on it."""
    db = cantools.database.load_string(plant_dbc_text(desc), database_format="dbc", strict=True)
    if not isinstance(db, Database):  # load_string's declared type covers other formats
        raise DatabaseError("generated DBC did not load as a CAN database")
    return db, plant_contract(desc)


def plant_contract(desc: PlantDescription) -> BusContract:
    """Where each signal of ``desc`` travels on its generated DBC."""
    return BusContract(
        sensors=tuple(_qualified(SENSOR_MESSAGE, k, s.name) for k, s in enumerate(desc.outputs)),
        actuators=tuple(_qualified(ACTUATOR_MESSAGE, k, s.name) for k, s in enumerate(desc.inputs)),
        feedback=tuple(_qualified(FEEDBACK_MESSAGE, k, s.name + FEEDBACK_SUFFIX) for k, s in enumerate(desc.inputs)),
        heartbeat=HEARTBEAT_MESSAGE,
        sync=SYNC_MESSAGE,
    )


def plant_dbc_text(desc: PlantDescription) -> str:
    """The DBC text of ``desc`` (cantools' writer)."""
    return _build(desc).as_dbc_string()


def _qualified(base: str, index: int, signal: str) -> str:
    return f"{base}{index // SIGNALS_PER_FRAME + 1}.{signal}"


@dataclass(frozen=True)
class _FrameKind:
    """One kind of plant frame: its messages are ``<base><k>`` at ``first_id + k - 1``."""

    base: str
    first_id: int
    sender: str
    receiver: str
    comment: str  # "{which}": the signals' 1-based numbers


_SENSORS = _FrameKind(SENSOR_MESSAGE, SENSOR_FRAME_BASE, PLANT_NODE, RUNTIME_NODE,
                      "Plant measurements (plant outputs {which} in model order), sent once per plant cycle.")
_FEEDBACK = _FrameKind(FEEDBACK_MESSAGE, FEEDBACK_FRAME_BASE, PLANT_NODE, RUNTIME_NODE,
                       "Actuator positions as taken at the plant (plant inputs {which}), sent with every sensor "
                       "frame; compared with the commands to detect a stuck actuator.")
_ACTUATORS = _FrameKind(ACTUATOR_MESSAGE, ACTUATOR_FRAME_BASE, RUNTIME_NODE, PLANT_NODE,
                        "Controller outputs to the plant (plant inputs {which} in model order), sent once per "
                        "runtime cycle.")


def _build(desc: PlantDescription) -> Database:
    check_plant_description(desc)
    boiler = load_database()
    runtime = {name: copy.deepcopy(boiler.get_message_by_name(name)) for name in RUNTIME_MESSAGES}
    high = _high_byte(runtime.values())
    data_ids = _free_data_ids(runtime.values(), high)
    specifics = copy.deepcopy(boiler.dbc)
    data_id_definition = specifics.attribute_definitions[E2E_DATA_ID_ATTRIBUTE]
    feedback_definition = specifics.attribute_definitions[FEEDBACK_ATTRIBUTE]

    def frames(kind: _FrameKind, signals: tuple[PlantSignal, ...], make) -> list[Message]:
        out = []
        for first in range(0, len(signals), SIGNALS_PER_FRAME):
            group = signals[first:first + SIGNALS_PER_FRAME]
            application = [make(s, first + slot, slot, kind.receiver) for slot, s in enumerate(group)]
            comment = kind.comment.format(which=_numbers(first + 1, first + len(group))) + " E2E protected."
            used = FIRST_SIGNAL_BIT + SIGNAL_BITS * len(group)
            if used < FRAME_BYTES * 8:
                comment += f" Bits {used}..{FRAME_BYTES * 8 - 1} unused, sent as 0."
            attributes = OrderedDict([(E2E_DATA_ID_ATTRIBUTE, DbcAttribute(next(data_ids), data_id_definition))])
            frame = first // SIGNALS_PER_FRAME
            out.append(Message(kind.first_id + frame, f"{kind.base}{frame + 1}", FRAME_BYTES,
                               _e2e_signals(kind.receiver) + application, comment=comment,
                               senders=[kind.sender], dbc_specifics=DbcSpecifics(attributes=attributes)))
        return out

    def sensor(s: PlantSignal, index: int, slot: int, receiver: str) -> Signal:
        return _signal(s, s.name, slot, receiver, wire_range=True, text=s.description or s.name)

    def feedback(s: PlantSignal, index: int, slot: int, receiver: str) -> Signal:
        link = DbcAttribute(_qualified(ACTUATOR_MESSAGE, index, s.name), feedback_definition)
        return _signal(s, s.name + FEEDBACK_SUFFIX, slot, receiver, wire_range=True,
                       text=f"Measured position of {s.name}",
                       specifics=DbcSpecifics(attributes=OrderedDict([(FEEDBACK_ATTRIBUTE, link)])))

    def actuator(s: PlantSignal, index: int, slot: int, receiver: str) -> Signal:
        return _signal(s, s.name, slot, receiver, wire_range=False, text=s.description or s.name)

    # Data IDs are drawn in this (frame-ID) order.
    plant_messages = (frames(_SENSORS, desc.outputs, sensor) + frames(_FEEDBACK, desc.inputs, feedback)
                      + frames(_ACTUATORS, desc.inputs, actuator))
    messages = ([runtime[n] for n in RUNTIME_MESSAGES_BEFORE] + plant_messages
                + [runtime[n] for n in RUNTIME_MESSAGES_AFTER])
    plant_comment = f"Simulated plant {desc.name}." + (f" {desc.description}" if desc.description else "")
    # A new Plant node (cantools' Node.comment setter does not reach the comment it reads).
    nodes = [Node(PLANT_NODE, comment=plant_comment) if node.name == PLANT_NODE else copy.deepcopy(node)
             for node in boiler.nodes]
    return Database(
        messages=messages, nodes=nodes, buses=[Bus("", comment=_database_comment(desc, high))],
        version=f"fieldloop plant {desc.name} {WIRE_FORMAT}", dbc_specifics=specifics, strict=True,
    )


def _e2e_signals(receiver: str) -> list[Signal]:
    return [
        Signal(E2E_CRC_SIGNAL, 0, 8, minimum=0, maximum=255, receivers=[receiver],
               comment="E2E CRC-8H2F (polynomial 0x2F) over data ID and bytes 1..7."),
        Signal(E2E_COUNTER_SIGNAL, 8, 4, minimum=0, maximum=15, receivers=[receiver],
               comment="E2E alive counter, +1 per frame, wraps 15 to 0."),
    ]


def _signal(signal: PlantSignal, name: str, slot: int, receiver: str, *, wire_range: bool, text: str,
            specifics: DbcSpecifics | None = None) -> Signal:
    """One 16-bit application signal in ``slot`` (0-based) of its frame; ``wire_range``: the
    DBC range is the whole raw range (sensors, feedback), else the declared range (commands)."""
    scale, offset, wire_min, wire_max = signal_conversion(signal)
    minimum, maximum = (wire_min, wire_max) if wire_range else (float(signal.minimum), float(signal.maximum))
    facts = (f"declared range {signal.minimum!r}..{signal.maximum!r} {signal.unit}".rstrip()
             + f", operating point {signal.nominal!r}")
    if signal.delay:
        facts += f", delayed {_count(signal.delay, 'sample')} in the model"
    return Signal(
        name, FIRST_SIGNAL_BIT + SIGNAL_BITS * slot, SIGNAL_BITS,
        conversion=LinearConversion(scale=scale, offset=offset, is_float=False),
        minimum=minimum, maximum=maximum, unit=signal.unit, receivers=[receiver],
        comment=f"{text.rstrip('.')}; {facts}.", dbc_specifics=specifics,
    )


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _numbers(first: int, last: int) -> str:
    return f"{first}" if first == last else f"{first}..{last}"


def _high_byte(messages) -> int:
    highs = {e2e_data_id(m) >> 8 for m in messages if e2e_data_id(m) is not None}
    if len(highs) != 1:  # the packaged DBC breaks its own rule: nothing to extend safely
        raise DatabaseError(f"runtime messages' E2E data IDs do not share one high byte: {sorted(highs)}")
    return highs.pop()


def _free_data_ids(runtime_messages, high: int) -> Iterator[int]:
    """Data IDs for the plant's frames: the runtime's high byte, the low bytes it leaves free."""
    used = {e2e_data_id(m) & 0xFF for m in runtime_messages if e2e_data_id(m) is not None}
    # Low byte 0 is left out: a zero data ID is the attribute's default, i.e. "not configured".
    return ((high << 8) | low for low in range(1, 256) if low not in used)


def _database_comment(desc: PlantDescription, data_ids_high: int) -> str:
    return (
        f"Plant {desc.name}, generated from its fieldloop.plant/2 description: plant sensors, actuator "
        "feedback, controller actuators, runtime status, operator commands and CANopen-style heartbeats. "
        f"Classic CAN, Intel (little-endian) signals. Wire format {WIRE_FORMAT} (the last number of VERSION). "
        "E2E (AUTOSAR profile 1 style with profile 2's CRC): E2E_CRC is CRC-8H2F (polynomial 0x2F, init and "
        "xor 0xFF) over the two E2E_DataID bytes (low, high) then bytes 1..7; E2E_Counter is a 4-bit alive "
        f"counter. All E2E_DataID values share the high byte 0x{data_ids_high:02X} so any two differ in the "
        "low byte only, which guarantees a different CRC (masquerade detection) for every payload. "
        "RuntimeCommandAuth authenticates the RuntimeCommand frame it follows (AUTOSAR SecOC style, "
        "AES-128-CMAC truncated to 32 bits; see boiler_header.dbc). Each "
        f"{SIGNAL_BITS}-bit signal maps its declared range to raw {HEADROOM_COUNTS}..{_RAW_MAX - HEADROOM_COUNTS} "
        f"(headroom of {HEADROOM_COUNTS} codes on each side)."
    )
