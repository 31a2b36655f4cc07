"""One CAN message's codec compiled from its DBC layout: a tuple of physical values <-> bytes.

cantools reads the DBC (and stays the reference the tests compare against bit for bit); its
per-frame codec builds dicts, looks signals up by name and packs through bitstruct, which
costs more than the frame itself. Here everything that depends only on the DBC is worked out
once per message: for every application signal its shift, mask, sign bit, scale, offset,
byte order and accepted range, and the E2E data ID's CRC prefix. From that a straight-line
``encode`` and ``decode`` are generated, in the way :mod:`dataclasses` and
:func:`collections.namedtuple` generate their methods: no interpreted loop over signals
remains on the cycle path. The generated source holds numbers only (shifts, masks, the
``repr`` of each scale and offset, which round-trips exactly), never a name or string from
the DBC, so a hostile DBC cannot inject code.

Values travel as a sequence in :attr:`CompiledCodec.signal_names` order (a tuple, a list or a
numpy slice), never as a dict. Raw values are computed with cantools' own arithmetic
(``round((value - offset) / scale)``, exact integer division for integer scaling; ``raw *
scale + offset`` back), so both give the same bits and the same floats.

Bit numbering. An Intel (little-endian) signal's raw value sits at bit ``start`` of the
payload read as one little-endian integer. A Motorola (big-endian) signal's ``start`` is the
DBC's sawtooth number of its most significant bit; in the payload read as one big-endian
integer its least significant bit is at ``8 * length - (msb + bits)``, with ``msb = 8 *
(start // 8) + 7 - start % 8`` its position counted from the first bit on the wire.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from cantools.database.can import Database, Message, Signal

from protocol.crc import H2F_TABLE, XOR_OUT, crc8_loop
from protocol.database import E2E_COUNTER_SIGNAL, E2E_SIGNALS, e2e_data_id, get_message
from protocol.e2e import COUNTER_MASK, data_id_crc
from protocol.errors import DatabaseError, DecodeError, EncodeError

# E2E bits in the little-endian payload integer: CRC byte 0, counter in the low nibble of byte 1.
_E2E_BITS = 0xFFF
_STRUCT_FORMAT = {1: "B", 2: "H", 4: "I", 8: "Q"}  # lengths struct unpacks as one integer
_BYTES = tuple(bytes((value,)) for value in range(256))  # a CRC value as the frame's first byte


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where one application signal sits and what it may carry.

    ``shift``: bit of its least significant raw bit in the payload read as one integer,
    little-endian for an Intel signal, big-endian for a Motorola one (``little_endian``).
    ``mask``: ``2**bits - 1``; ``sign_bit``: ``2**(bits - 1)`` when signed, else 0.
    Physical = raw * ``scale`` + ``offset``, in ``unit``. ``low``/``high``: the accepted
    physical range, ``minimum``/``maximum`` widened by a millionth of a step (what cantools'
    strict mode allows, so a decoded value always re-encodes). ``integral``: scale and
    offset are integers, so a fractional value would be rounded away and is refused.
    """

    name: str
    shift: int
    mask: int
    sign_bit: int
    little_endian: bool
    scale: int | float
    offset: int | float
    minimum: float
    maximum: float
    low: float
    high: float
    unit: str
    integral: bool


def _raw_limits(signal: Signal) -> tuple[int, int]:
    if signal.is_signed:
        return -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    return 0, (1 << signal.length) - 1


def _bit_position(message: Message, signal: Signal) -> tuple[int, int]:
    """(shift in its byte order's payload integer, the signal's bits in the little-endian one)."""
    bits = 8 * message.length
    if signal.byte_order == "little_endian":
        shift = signal.start
    else:
        msb = 8 * (signal.start // 8) + 7 - signal.start % 8
        shift = bits - msb - signal.length
    if shift < 0 or shift + signal.length > bits:
        raise DatabaseError(f"signal {signal.name!r} does not fit the {message.length}-byte frame",
                            message.name)
    mask = ((1 << signal.length) - 1) << shift
    if signal.byte_order == "little_endian":
        return shift, mask
    return shift, int.from_bytes(mask.to_bytes(message.length, "big"), "little")


def _layout(message: Message, signal: Signal) -> SignalLayout:
    if signal.is_float:
        raise DatabaseError(f"signal {signal.name!r}: float signals are not supported", message.name)
    if not (math.isfinite(signal.scale) and math.isfinite(signal.offset)) or signal.scale == 0:
        raise DatabaseError(f"signal {signal.name!r}: scale must be finite and nonzero, offset finite",
                            message.name)
    raw_low, raw_high = _raw_limits(signal)
    ends = sorted((raw_low * signal.scale + signal.offset, raw_high * signal.scale + signal.offset))
    minimum = ends[0] if signal.minimum is None else float(signal.minimum)
    maximum = ends[1] if signal.maximum is None else float(signal.maximum)
    for end in (minimum, maximum):
        # The packing masks the raw value, so the DBC range must lie inside the bit range.
        if not raw_low <= round((end - signal.offset) / signal.scale) <= raw_high:
            raise DatabaseError(
                f"signal {signal.name!r}: range [{minimum}, {maximum}] does not fit "
                f"{signal.length} bits at scale {signal.scale}, offset {signal.offset}",
                message.name,
            )
    tolerance = abs(signal.scale) * 1e-6
    shift, _ = _bit_position(message, signal)
    # cantools' conversion choice (BaseConversion.factory): integer scale and offset make
    # an integer conversion, whose raw values and decoded values are ints.
    integral = float(signal.scale).is_integer() and float(signal.offset).is_integer()
    return SignalLayout(
        name=signal.name,
        shift=shift,
        mask=(1 << signal.length) - 1,
        sign_bit=1 << (signal.length - 1) if signal.is_signed else 0,
        little_endian=signal.byte_order == "little_endian",
        scale=int(signal.scale) if integral else signal.scale,
        offset=int(signal.offset) if integral else signal.offset,
        minimum=minimum,
        maximum=maximum,
        low=minimum - tolerance,
        high=maximum + tolerance,
        unit=signal.unit or "",
        integral=integral,
    )


def _check_disjoint(message: Message, protected: bool) -> None:
    """Application signals may share no bit with each other or with the E2E bytes."""
    used = _E2E_BITS if protected else 0
    for signal in message.signals:
        if signal.name in E2E_SIGNALS:
            continue
        _, bits = _bit_position(message, signal)
        if used & bits:
            raise DatabaseError(f"signal {signal.name!r} overlaps another signal", message.name)
        used |= bits


class CompiledCodec:
    """Encoder/decoder of one message, compiled once from a cantools database.

    ``encode(values, counter)`` takes the physical values in :attr:`signal_names` order and
    returns the frame (E2E counter and CRC written when the message is protected; unused
    bits 0); ``decode(payload)`` returns the physical values in that order, integers for
    integer-scaled signals. Neither checks integrity: :class:`protocol.e2e.E2EChecker` does.
    """

    __slots__ = ("name", "frame_id", "length", "data_id", "signal_names", "layouts", "encode", "decode")

    def __init__(self, db: Database, message_name: str) -> None:
        message = get_message(db, message_name)
        if message.is_container or message.is_multiplexed():
            raise DatabaseError("container and multiplexed messages are not supported", message.name)
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.data_id: int | None = e2e_data_id(message)
        _check_disjoint(message, self.data_id is not None)
        self.layouts: tuple[SignalLayout, ...] = tuple(
            _layout(message, s) for s in message.signals if s.name not in E2E_SIGNALS)
        self.signal_names: tuple[str, ...] = tuple(s.name for s in self.layouts)
        prefix = data_id_crc(self.data_id) if self.data_id is not None else None
        self.encode: Callable[..., bytes] = _generate(
            _encode_source(self.layouts, self.length, prefix is not None), "encode",
            _encode_namespace(self, prefix))
        self.decode: Callable[[bytes], tuple[float, ...]] = _generate(
            _decode_source(self.layouts, self.length), "decode", _decode_namespace(self))

    @property
    def protected(self) -> bool:
        return self.data_id is not None

    def refuse(self, values: Sequence[float], counter: int | None) -> None:
        """Raise the EncodeError that names why ``encode`` refused ``values`` (slow path)."""
        if self.data_id is not None and counter is None:
            raise EncodeError(self.name, E2E_COUNTER_SIGNAL, "counter required (E2E protected)")
        try:
            count = len(values)
        except TypeError:
            raise EncodeError(self.name, None, f"values must be a sequence, got {type(values).__name__}") from None
        if count != len(self.layouts):
            raise EncodeError(self.name, None, f"expected {len(self.layouts)} values "
                                               f"{list(self.signal_names)}, got {count}")
        for layout, value in zip(self.layouts, values):
            _refuse_value(self.name, layout, value)
        raise EncodeError(self.name, None, f"values {list(values)!r} refused")  # unreachable


def _refuse_value(message: str, layout: SignalLayout, value: object) -> None:
    try:
        in_range = layout.low <= value <= layout.high  # type: ignore[operator]  # False for NaN
        fractional = layout.integral and value % 1 != 0  # type: ignore[operator]
    except TypeError:
        raise EncodeError(message, layout.name, f"{value!r} is not a number") from None
    if not in_range:
        unit = f" {layout.unit}" if layout.unit else ""
        raise EncodeError(message, layout.name,
                          f"{value!r}{unit} outside [{layout.minimum}, {layout.maximum}]")
    if fractional:
        raise EncodeError(message, layout.name, f"{value!r} is not an integer")


def _generate(source: str, name: str, namespace: dict) -> Callable:
    # The source is built from integers and float reprs only (module docstring).
    exec(compile(source, "<fieldloop compiled codec>", "exec"), namespace)
    return namespace[name]


def _int_raw(value: float, offset: int, scale: int) -> int:
    """cantools' raw value of an integer-scaled signal: exact when the division is."""
    shifted = value - offset
    quotient, remainder = divmod(shifted, scale)
    return round(quotient if remainder == 0 else shifted / scale)


def _raw_expression(layout: SignalLayout, v: str) -> str:
    # "- 0" dropped: x - 0 is x for every int and float (-0.0 included).
    shifted = v if layout.offset == 0 else f"{v} - {layout.offset!r}"
    # x.__round__() is what round(x) calls, without the builtin's special-method lookup, which
    # costs twice the rounding itself; the operand has the method whenever round() accepts it.
    if layout.integral:
        if layout.scale == 1:
            return f"({shifted}).__round__()"
        return f"_int_raw({v}, {layout.offset!r}, {layout.scale!r})"
    return f"(({shifted}) / {layout.scale!r}).__round__()"


def _scaled_expression(layout: SignalLayout, raw: str) -> str:
    product = raw if layout.integral and layout.scale == 1 else f"{raw} * {layout.scale!r}"
    # "+ 0" dropped only where it is exact: for an int, or a product that cannot be -0.0.
    if layout.offset == 0 and (layout.integral or layout.scale > 0):
        return product
    return f"{product} + {layout.offset!r}"


def _unpack(length: int, order: str) -> str:
    if length in _STRUCT_FORMAT:
        return f"_unpack_{order}(payload)[0]"
    return f"_from_bytes(payload, {order!r})"


def _encode_source(layouts: Sequence[SignalLayout], length: int, protected: bool) -> str:
    names = [f"v{i}" for i in range(len(layouts))]
    checks = []
    for v, layout in zip(names, layouts):
        checks.append(f"{layout.low!r} <= {v} <= {layout.high!r}")
        if layout.integral:
            checks.append(f"{v} % 1 == 0")
    # A protected frame is built as its bytes 1.. (the CRC covers them, then goes in front),
    # so little-endian shifts are counted from bit 8; no signal sits below bit 12 there.
    drop = 8 if protected else 0
    little = [f"({_raw_expression(s, v)} & {s.mask}) << {s.shift - drop}"
              for v, s in zip(names, layouts) if s.little_endian]
    big = [f"({_raw_expression(s, v)} & {s.mask}) << {s.shift}"
           for v, s in zip(names, layouts) if not s.little_endian]
    lines = ["def encode(values, counter=None):"]
    if protected:
        lines.append("    if counter is None: refuse(values, counter)")
    if layouts:
        unpack = f"({', '.join(names)},)"
        lines += ["    try:",
                  f"        {unpack} = values",
                  f"        ok = {' and '.join(checks)}",
                  "    except (TypeError, ValueError):",
                  "        ok = False",
                  "    if not ok: refuse(values, counter)"]
    else:
        lines.append("    if len(values): refuse(values, counter)")
    terms = list(little)
    if big:
        terms.append(f"_from_bytes(({' | '.join(big)}).to_bytes({length}, 'big'), 'little')"
                     + (f" >> {drop}" if drop else ""))
    if protected:
        terms.append(f"(counter & {COUNTER_MASK})")
    lines.append(f"    n = {' | '.join(terms) or '0'}")
    if protected:
        # One table lookup gives the CRC byte as bytes: no tuple and no bytes() call per frame.
        lines += [f"    body = n.to_bytes({length - 1}, 'little')",
                  f"    return _byte[_crc(body, register, _table) ^ {XOR_OUT}] + body"]
    else:
        lines.append(f"    return n.to_bytes({length}, 'little')")
    return "\n".join(lines) + "\n"


def _encode_namespace(codec: CompiledCodec, prefix: int | None) -> dict:
    return {"refuse": codec.refuse, "_int_raw": _int_raw, "_from_bytes": int.from_bytes,
            "_crc": crc8_loop, "_table": H2F_TABLE, "_byte": _BYTES,
            "register": None if prefix is None else prefix ^ XOR_OUT}


def _decode_source(layouts: Sequence[SignalLayout], length: int) -> str:
    lines = ["def decode(payload):",
             f"    if len(payload) != {length}: raise DecodeError(name, {length}, len(payload))"]
    if any(s.little_endian for s in layouts):
        lines.append(f"    n = {_unpack(length, 'little')}")
    if any(not s.little_endian for s in layouts):
        lines.append(f"    b = {_unpack(length, 'big')}")
    values = []
    for s in layouts:
        raw = f"(({'n' if s.little_endian else 'b'} >> {s.shift}) & {s.mask})"
        if s.sign_bit:
            raw = f"(({raw} ^ {s.sign_bit}) - {s.sign_bit})"
        values.append(_scaled_expression(s, raw))
    lines.append(f"    return ({', '.join(values)}{',' if values else ''})")
    return "\n".join(lines) + "\n"


def _decode_namespace(codec: CompiledCodec) -> dict:
    namespace: dict = {"DecodeError": DecodeError, "name": codec.name, "_from_bytes": int.from_bytes}
    fmt = _STRUCT_FORMAT.get(codec.length)
    if fmt is not None:
        namespace["_unpack_little"] = struct.Struct("<" + fmt).unpack
        namespace["_unpack_big"] = struct.Struct(">" + fmt).unpack
    return namespace
