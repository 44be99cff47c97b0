"""CAN frames from any DBC, through cantools, with a fast path for the control loop.

``Codec(path)`` loads a DBC with ``cantools.database.load_file(strict=True)``;
``codec.frame("Feedback")`` gives the message's :class:`Frame`, whose
``encode`` and ``decode`` give exactly the bytes and values of cantools'
``Message.encode(values, scaling=True, strict=False)`` and
``Message.decode(data, decode_choices=False, scaling=True)``.

Encoding clips every physical value to what the frame carries before it is
encoded, so an out-of-range value saturates on the wire instead of wrapping:
the signal's DBC ``[minimum|maximum]`` where the DBC gives one, always within
what its raw bits can hold (given scale, offset and sign). A signal without a
range (``[0|0]``, cantools' ``None``) is clipped to its raw bits alone; a
float32 signal to float32's finite range; a float64 signal without a range is
not clipped.

The fast path: a message that is not multiplexed, whatever its mix of
little-endian and big-endian, signed and unsigned, scaled, offset, integer and
IEEE float (32 and 64 bit) signals of 1 to 64 bits, in up to 64 bytes (CAN
FD), is packed as one Python int. Each signal's shift and mask into that int
are computed once, from cantools' own signal definitions, so that encode and
decode are a short loop of integer operations with cantools' arithmetic
(``round((value - offset) / scale)`` one way, ``raw * scale + offset`` the
other). A message with both byte orders keeps the little-endian view of the
payload in the low ``8 * length`` bits of that int and the big-endian view
above it. Multiplexed messages go through cantools' ``encode``/``decode``,
still clipped and with the same errors.

cantools 45's rounding, which the fast path repeats: an integer signal's raw
value is Python's ``round`` (half to even) of ``(value - offset) / scale``, or
of the value itself for scale 1 and offset 0. (For an integer scale and offset
cantools first tries an exact ``divmod``: the same raw values up to 53 bits;
longer signals go through cantools' own conversion.) A float signal is not
rounded but packed, a float32 to the nearest float32.

Errors are :class:`~harness.errors.DbcError` (the DBC, or a message, signal,
choice or cycle time it does not have) and :class:`~harness.errors.FrameError`
(a frame or values that do not fit the message); each names the message and,
where there is one, the signal.
"""

from __future__ import annotations

import difflib
import math
import os
import struct
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from numbers import Integral, Real
from pathlib import Path

import can
import cantools
from cantools.database.can.signal import Signal
from cantools.database.conversion import BaseConversion, IdentityConversion

from harness.errors import CrcError, DbcError, FrameError
from harness.wire.e2e import CRC_SIGNAL, Protection

__all__ = ["Codec", "FastMessage", "Frame", "hand_over"]

FLOAT32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]  # 3.4028234663852886e38
FLOAT64_MAX = sys.float_info.max

#: Added to an extended frame's id in the codec's id lookup, as in a DBC's ``BO_`` ids.
_EXTENDED_KEY = 0x8000_0000

#: An integer signal longer than this goes through cantools' own exact conversion: a float
#: division cannot carry its raw values exactly.
_FLOAT_EXACT_BITS = 53

_FLOAT_FORMATS = {32: "f", 64: "d"}


_new_message = object.__new__  # an instance whose slots the caller fills


class FastMessage(can.Message):
    """A can.Message whose ``__deepcopy__`` is cheap (copies data with ``bytearray(...)``, the other
    slots by assignment), and which its sender may hand over to the bus.

    python-can's ``VirtualBus.send`` deep-copies every frame it delivers, and ``copy.deepcopy``
    of a can.Message's bytearray goes through ``copyreg`` (benchmarks/codec_cost.py measures
    both). A FastMessage is accepted by the virtual bus and leaves what a receiver sees
    identical. ``Frame.encode`` builds them by assigning the slots, without the keyword handling
    of ``can.Message.__init__``.

    :func:`hand_over` is for a sender that never touches the frame again once it is sent (the
    bench's reference nodes): the bus's first copy of it is then the frame itself, and
    ``VirtualBus.send`` sets that receiver's timestamp, channel and ``is_rx`` on it; any further
    copy (a second receiver's) is a real one. Receivers then share what they are given, read-only,
    as every receiver in the bench does. A frame not handed over is always copied, so a sender may
    change and resend it as it may a can.Message.
    """

    __slots__ = ("handed_over",)

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.handed_over = False

    def __deepcopy__(self, memo: dict[int, object] | None = None) -> FastMessage:
        if self.handed_over:
            self.handed_over = False
            return self
        copy = _new_message(type(self))
        copy.timestamp = self.timestamp
        copy.arbitration_id = self.arbitration_id
        copy.is_extended_id = self.is_extended_id
        copy.is_remote_frame = self.is_remote_frame
        copy.is_error_frame = self.is_error_frame
        copy.channel = self.channel
        copy.dlc = self.dlc
        copy.data = bytearray(self.data)
        copy.is_fd = self.is_fd
        copy.is_rx = self.is_rx
        copy.bitrate_switch = self.bitrate_switch
        copy.error_state_indicator = self.error_state_indicator
        copy.handed_over = False
        return copy


def hand_over(msg: can.Message) -> can.Message:
    """``msg``, handed over to the bus it is sent on next if it is a :class:`FastMessage` (its sender
    will not touch it again), unchanged otherwise. A bus that does not copy it (any but ``virtual``)
    leaves it marked: hand a frame over only for its last send."""
    if msg.__class__ is FastMessage:
        msg.handed_over = True
    return msg


def _outgoing(arbitration_id: int, is_extended_id: bool, data: bytearray, is_fd: bool) -> FastMessage:
    """A data frame as ``can.Message(arbitration_id=..., is_extended_id=..., data=..., is_fd=...)``
    would make it (timestamp 0, no channel, ``is_rx`` True), at a fraction of the cost."""
    msg = _new_message(FastMessage)
    msg.timestamp = 0.0
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = is_extended_id
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.dlc = len(data)
    msg.data = data
    msg.is_fd = is_fd
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.handed_over = False
    return msg


@dataclass(frozen=True)
class _SignalLayout:
    """Where one signal sits in its message's payload word and how it converts (fast path).

    ``to_raw`` is None for an integer signal of at most 53 bits, which the frame converts inline
    as cantools does, ``round((value - offset) / scale)``, clipped to ``[raw_low, raw_high]``;
    otherwise (a float, a wider integer) it clips a finite value to ``[low, high]`` and gives its
    raw bits, raising ValueError for NaN or an infinity. ``from_raw`` is None for an integer
    signal (``raw * scale + offset`` after sign extension), else it gives a float's value.
    """

    name: str
    shift: int  # of the signal's least significant bit in the payload word
    mask: int  # (1 << length) - 1
    sign_bit: int  # 1 << (length - 1) for a signed integer, 0 otherwise
    wrap: int  # 1 << length
    scale: int | float  # cantools' conversion's own scale and offset (int or float as cantools has them)
    offset: int | float
    identity: bool  # scale 1, offset 0 (cantools' IdentityConversion: no arithmetic)
    low: int | float  # physical clip range
    high: int | float
    raw_low: int  # the clip range in raw units (inline integers only)
    raw_high: int
    to_raw: Callable[[int | float], int] | None
    from_raw: Callable[[int], float] | None


def _id_text(frame_id: int, is_extended_id: bool) -> str:
    return f"0x{frame_id:08X}" if is_extended_id else f"0x{frame_id:03X}"


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def _few(names: list[str], wanted: str, what: str) -> str:
    """``did you mean X? its 12 messages: A, B, ...``: close matches first, at most eight names."""
    close = difflib.get_close_matches(wanted, names, n=3) if isinstance(wanted, str) else []
    shown = close + [name for name in names if name not in close]
    listed = ", ".join(shown[:8]) + (", ..." if len(shown) > 8 else "")
    hint = f"did you mean {' or '.join(close)}? " if close else ""
    return f"{hint}its {len(names)} {what}: {listed}" if names else f"it has no {what}"


def _numeric_conversion(signal: Signal) -> BaseConversion:
    """The signal's conversion without its value table: cantools' numeric arithmetic for it."""
    conversion = signal.conversion
    return BaseConversion.factory(scale=conversion.scale, offset=conversion.offset, choices=None,
                                  is_float=conversion.is_float)


def _float_converters(conversion: BaseConversion, length: int, low: float, high: float
                      ) -> tuple[Callable[[int | float], int], Callable[[int], float]]:
    """(physical -> clipped IEEE bit pattern, bit pattern -> physical) for a float32/float64 signal."""
    layout = struct.Struct("<" + _FLOAT_FORMATS[length])
    pack, unpack, size = layout.pack, layout.unpack, layout.size
    scale, offset = conversion.scale, conversion.offset
    identity = isinstance(conversion, IdentityConversion)  # cantools packs the value itself

    def to_raw(value: int | float) -> int:
        if value - value:  # NaN or an infinity
            raise ValueError(value)
        if value < low:
            value = low
        elif value > high:
            value = high
        return int.from_bytes(pack(value if identity else (value - offset) / scale), "little")

    def from_raw(raw: int) -> float:
        value = unpack(raw.to_bytes(size, "little"))[0]
        return value if identity else value * scale + offset

    return to_raw, from_raw


def _wide_to_raw(conversion: BaseConversion, low: int | float, high: int | float, mask: int
                 ) -> Callable[[int | float], int]:
    """physical -> clipped raw bits for an integer signal too wide for a float division."""
    convert = conversion.numeric_scaled_to_raw

    def to_raw(value: int | float) -> int:
        if value - value:  # NaN or an infinity
            raise ValueError(value)
        if value < low:
            value = low
        elif value > high:
            value = high
        return convert(value) & mask

    return to_raw


def _protection(message: cantools.database.Message) -> Protection | None:
    """The E2E protection of a message with a ``Crc`` signal: one whole Intel byte, unsigned, raw."""
    signal = next((s for s in message.signals if s.name == CRC_SIGNAL), None)
    if signal is None:
        return None
    if (signal.length != 8 or signal.start % 8 or signal.byte_order != "little_endian" or signal.is_signed
            or signal.scale != 1 or signal.offset != 0 or signal.multiplexer_ids):
        raise DbcError(f"{message.name}.{CRC_SIGNAL}: an E2E CRC must be one whole byte (8 bits from a "
                       f"multiple of 8, Intel, unsigned, scale 1, offset 0, not multiplexed)")
    return Protection.for_frame(message.frame_id, message.length, signal.start // 8)


def _clip_range(signal: Signal, conversion: BaseConversion, message: str) -> tuple[int | float, int | float]:
    """The physical (low, high) the signal carries: its DBC range within what its raw bits hold.

    Each end is moved inward by the few floating-point steps it takes for cantools' own
    conversion of it to land inside the raw range (a range end such as 0.1 * (2**64 - 1)
    rounds one raw step outside).
    """
    name = f"{message}.{signal.name}"
    scale, offset = conversion.scale, conversion.offset
    if scale == 0:
        raise DbcError(f"{name} has a scale of 0: it cannot be encoded")
    if conversion.is_float:
        if signal.length not in _FLOAT_FORMATS:
            raise DbcError(f"{name} is a float of {signal.length} bits; only 32 and 64 exist")
        raw_max = FLOAT32_MAX if signal.length == 32 else FLOAT64_MAX
        raw_low, raw_high = -raw_max, raw_max
    elif signal.is_signed:
        raw_low, raw_high = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
    else:
        raw_low, raw_high = 0, (1 << signal.length) - 1
    low, high = sorted((raw_low * scale + offset, raw_high * scale + offset))
    low, high = max(low, -FLOAT64_MAX), min(high, FLOAT64_MAX)  # a finite value never exceeds these
    if signal.minimum is not None and signal.minimum >= low:
        low = signal.minimum
    if signal.maximum is not None and signal.maximum <= high:
        high = signal.maximum
    if low > high:
        raise DbcError(f"{name}: its range [{signal.minimum}, {signal.maximum}] lies outside what its "
                       f"{signal.length} bits carry")

    def carried(value: int | float) -> bool:
        raw = conversion.numeric_scaled_to_raw(value)
        return raw_low <= raw <= raw_high

    def inward(bound: int | float, toward: float) -> int | float:
        for _ in range(64):
            if carried(bound):
                return bound
            bound = math.nextafter(bound, toward)
        raise DbcError(f"{name}: cannot find the end of its range that its {signal.length} bits carry")

    return inward(low, math.inf), inward(high, -math.inf)


def _layout(signal: Signal, conversion: BaseConversion, low: int | float, high: int | float,
            message_length: int, big_endian_at: int) -> _SignalLayout:
    """The signal's place in the payload word (little-endian view at bit 0, big-endian view at
    ``big_endian_at``) and its converters."""
    length = signal.length
    mask = (1 << length) - 1
    if signal.byte_order == "little_endian":
        shift = signal.start
    else:
        # A DBC start bit counts the most significant bit in "sawtooth" order (bit 7 of byte 0 is
        # 7, bit 0 of byte 1 is 8); in the payload read big-endian it sits at this network position.
        network_start = 8 * (signal.start // 8) + 7 - signal.start % 8
        shift = big_endian_at + 8 * message_length - (network_start + length)
    scale, offset = conversion.scale, conversion.offset
    to_raw = from_raw = None
    raw_low = raw_high = 0
    if conversion.is_float:
        to_raw, from_raw = _float_converters(conversion, length, low, high)
    elif length > _FLOAT_EXACT_BITS:
        to_raw = _wide_to_raw(conversion, low, high, mask)
    else:
        # The inline conversion is monotonic, so clipping its result to the range ends' raw values
        # gives the raw value of the clipped physical value.
        raw_low, raw_high = sorted((round((low - offset) / scale), round((high - offset) / scale)))
    signed = signal.is_signed and not conversion.is_float
    return _SignalLayout(
        name=signal.name, shift=shift, mask=mask, sign_bit=(1 << (length - 1)) if signed else 0,
        wrap=1 << length, scale=scale, offset=offset, identity=isinstance(conversion, IdentityConversion),
        low=low, high=high, raw_low=raw_low, raw_high=raw_high, to_raw=to_raw, from_raw=from_raw)


def _compiled(name: str, source: str, namespace: dict[str, object]) -> Callable:
    """The function ``name`` defined by ``source``: a message's fast path with its constants in the code.

    Generated once a message, as ``dataclasses`` generates ``__init__``: the loop over a message's
    signals, unrolled, with the same arithmetic (measured: a Command decode in 0.6x the time of the
    loop). Names and numbers enter the source only through ``repr``, which gives back the same
    string or the same float.
    """
    exec(compile(source, f"<codec {name}>", "exec"), namespace)
    return namespace[name]


def _word_encoder(layouts: tuple[_SignalLayout, ...], optional: str | None = None) -> Callable[[Mapping[str, float]], int]:
    """``encode_word(values)``: the payload word, each integer signal ``round((value - offset) / scale)``
    clipped to its raw range (or ``round(value)`` for an identity conversion), the others through their
    ``to_raw``. A missing name, a non-number, NaN or an infinity raises as the arithmetic does. An
    offset of 0 and a shift of 0 are left out of the source: the same integers (``round`` makes -0.0
    and 0.0 both 0). The ``optional`` signal (the E2E CRC) is 0 when not given."""
    lines, namespace = ["def encode_word(values):", "    word = 0"], {}
    for n, f in enumerate(layouts):
        shifted = f" << {f.shift}" if f.shift else ""
        if f.to_raw is not None:
            namespace[f"to_raw_{n}"] = f.to_raw
            lines.append(f"    word |= to_raw_{n}(values[{f.name!r}]){shifted}")
            continue
        value = f"values.get({f.name!r}, 0)" if f.name == optional else f"values[{f.name!r}]"
        if f.offset:
            value = f"({value} - {f.offset!r})"
        to_raw = f"round({value})" if f.identity else f"round({value} / {f.scale!r})"
        lines += [f"    raw = {to_raw}", f"    if raw < {f.raw_low}:", f"        raw = {f.raw_low}",
                  f"    elif raw > {f.raw_high}:", f"        raw = {f.raw_high}",
                  f"    word |= (raw & {f.mask}){shifted}"]
    lines.append("    return word")
    return _compiled("encode_word", "\n".join(lines), namespace)


def _word_decoder(layouts: tuple[_SignalLayout, ...]) -> Callable[[int], dict[str, int | float]]:
    """``decode_word(word)``: integer signals only, each sign-extended and ``raw * scale + offset``."""
    lines, values = ["def decode_word(word):"], []
    for n, f in enumerate(layouts):
        lines.append(f"    raw_{n} = (word >> {f.shift}) & {f.mask}")
        if f.sign_bit:
            lines += [f"    if raw_{n} & {f.sign_bit}:", f"        raw_{n} -= {f.wrap}"]
        values.append(f"{f.name!r}: " + (f"raw_{n}" if f.identity else f"raw_{n} * {f.scale!r} + {f.offset!r}"))
    lines.append("    return {" + ", ".join(values) + "}")
    return _compiled("decode_word", "\n".join(lines), {})


class Frame:
    """One DBC message: its id, a clipping encoder and a decoder, both bit-identical to cantools.

    Values are Python numbers (or numpy's, which go through numpy's arithmetic: a numpy float32
    is divided by the scale in float32). Build frames with :meth:`Codec.frame`.
    """

    __slots__ = ("name", "frame_id", "is_extended_id", "length", "message", "signal_names", "cycle_time_s",
                 "is_fd", "fast_path", "protection", "_id", "_signals", "_bounds", "_layouts", "_byteorder", "_mixed_bits",
                 "_encode_word", "_decode_word")

    def __init__(self, message: cantools.database.Message, protect: bool = True) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.is_extended_id: bool = bool(message.is_extended_frame)
        self.length: int = message.length
        self.signal_names: tuple[str, ...] = tuple(signal.name for signal in message.signals)
        #: GenMsgCycleTime / 1000; None where the DBC gives none (or 0: sent on event).
        self.cycle_time_s: float | None = message.cycle_time / 1000.0 if message.cycle_time else None
        self.is_fd: bool = bool(message.is_fd) or message.length > 8
        #: True when the message is packed as one integer here, False when cantools encodes it.
        self.fast_path: bool = not message.is_multiplexed() and not message.is_container
        self._id = _id_text(self.frame_id, self.is_extended_id)
        self._signals = {signal.name: signal for signal in message.signals}
        conversions = {signal.name: _numeric_conversion(signal) for signal in message.signals}
        self._bounds = {signal.name: _clip_range(signal, conversions[signal.name], message.name)
                        for signal in message.signals}

        byte_orders = {signal.byte_order for signal in message.signals}
        self._byteorder = "big" if byte_orders == {"big_endian"} else "little"
        self._mixed_bits = 8 * self.length if len(byte_orders) == 2 else 0  # where the big-endian view starts
        self._layouts = tuple(
            _layout(signal, conversions[signal.name], *self._bounds[signal.name], message_length=self.length,
                    big_endian_at=self._mixed_bits)
            for signal in message.signals) if self.fast_path else ()
        #: the E2E protection (:mod:`harness.wire.e2e`) of a message with a ``Crc`` signal, else None
        self.protection: Protection | None = _protection(message) if protect else None
        self._encode_word = _word_encoder(self._layouts, CRC_SIGNAL) if self.fast_path else None
        # One byte order and integers only: the decode of the control path (else _decode_general).
        plain = self.fast_path and not self._mixed_bits and all(f.from_raw is None for f in self._layouts)
        self._decode_word = _word_decoder(self._layouts) if plain else None

    def __repr__(self) -> str:
        return f"Frame({self.name}, {self._id}, {self.length} bytes, {'fast' if self.fast_path else 'cantools'})"

    def bounds(self, signal: str) -> tuple[float, float]:
        """The signal's physical (minimum, maximum) that the frame carries: encode clips to it."""
        try:
            return self._bounds[signal]
        except (KeyError, TypeError) as err:
            raise DbcError(self._no_signal(signal)) from err

    def choice(self, signal: str, name: str) -> int:
        """Raw value of an enum choice, e.g. ``choice("BenchCommand", "START")``."""
        try:
            choices = self._signals[signal].choices or {}
        except (KeyError, TypeError) as err:
            raise DbcError(self._no_signal(signal)) from err
        for value, choice in choices.items():
            if str(choice) == name:
                return int(value)
        allowed = ", ".join(map(str, choices.values())) or "none (the signal has no value table)"
        raise DbcError(f"{self.name}.{signal} has no choice {name!r}; allowed: {allowed}")

    def encode(self, values: Mapping[str, float]) -> FastMessage:
        """A data frame of the message with the signals' physical ``values``, each clipped to
        :meth:`bounds`. Extra keys in ``values`` are ignored. A protected message's ``Crc`` is computed
        unless ``values`` gives one (which is then sent as given: a fault injection's bad CRC)."""
        if not self.fast_path:
            data = self._encode_by_cantools(values)
            if self.protection is not None and CRC_SIGNAL not in values:
                self.protection.seal(data)
            return _outgoing(self.frame_id, self.is_extended_id, data, self.is_fd)
        try:
            word = self._encode_word(values)
        except (KeyError, TypeError, ValueError, OverflowError):
            # A missing signal, not a number, NaN, an infinity, or a finite value too large for the
            # float division: the careful path says which, or encodes the huge value clipped.
            word = self._checked_word(values)
        if self._mixed_bits:
            little_view = (word & ((1 << self._mixed_bits) - 1)).to_bytes(self.length, "little")
            word = (word >> self._mixed_bits) | int.from_bytes(little_view, "big")
            data = bytearray(word.to_bytes(self.length, "big"))
        else:
            data = bytearray(word.to_bytes(self.length, self._byteorder))
        if self.protection is not None and CRC_SIGNAL not in values:
            self.protection.seal(data)
        return _outgoing(self.frame_id, self.is_extended_id, data, self.is_fd)

    def accept(self, msg: can.Message) -> dict[str, float]:
        """:meth:`decode` of a frame received, and its E2E check: CrcError if a protected frame's CRC
        is not its payload's."""
        values = self.decode(msg)
        protection = self.protection
        if protection is not None and not protection.intact(msg.data):
            raise CrcError(f"{self.name} ({self._id}): CRC {msg.data[protection.crc_byte]:#04x} is not the "
                           f"payload's {protection.crc(msg.data):#04x}")
        return values

    def decode(self, msg: can.Message) -> dict[str, float]:
        """The message's physical values in ``msg`` (numbers, not choice names)."""
        data = msg.data
        if (msg.arbitration_id != self.frame_id or len(data) != self.length or msg.is_remote_frame
                or (msg.is_extended_id is not self.is_extended_id and msg.is_extended_id != self.is_extended_id)):
            raise self._refusal(msg)
        if self._decode_word is None:
            return self._decode_general(data)
        return self._decode_word(int.from_bytes(data, self._byteorder))

    def _decode_general(self, data: bytearray) -> dict[str, float]:
        """decode() of a message with both byte orders or float signals, or through cantools."""
        if not self.fast_path:
            return self._decode_by_cantools(data)
        if self._mixed_bits:
            word = int.from_bytes(data, "little") | (int.from_bytes(data, "big") << self._mixed_bits)
        else:
            word = int.from_bytes(data, self._byteorder)
        decoded = {}
        for field in self._layouts:
            raw = (word >> field.shift) & field.mask
            if field.from_raw is not None:
                decoded[field.name] = field.from_raw(raw)
                continue
            if raw & field.sign_bit:
                raw -= field.wrap
            decoded[field.name] = raw if field.identity else raw * field.scale + field.offset
        return decoded

    def _checked_values(self, values: Mapping[str, float], *, all_signals: bool) -> dict[str, int | float]:
        """The values of the message's signals in ``values``, checked and clipped to :meth:`bounds`:
        FrameError for a missing signal (if ``all_signals``), a value that is not a finite number."""
        if not isinstance(values, Mapping):
            raise FrameError(f"{self.name}: the values must map signal names to numbers, "
                             f"not be a {type(values).__name__}")
        clipped = {}
        for name, (low, high) in self._bounds.items():
            if name not in values:
                if all_signals and not (name == CRC_SIGNAL and self.protection is not None):
                    raise FrameError(f"{self.name}: no value for signal {name!r}; "
                                     f"it needs {', '.join(self.signal_names)}")
                continue
            value = values[name]
            if value.__class__ is not float and value.__class__ is not int:
                value = self._number(name, value)
            if value - value:  # NaN or an infinity
                raise FrameError(f"{self.name}.{name}: {value!r} is not a finite number")
            clipped[name] = low if value < low else high if value > high else value
        return clipped

    def _number(self, signal: str, value: object) -> int | float:
        """``value`` as a Python int or float (bool, numpy scalars, fractions), or a FrameError."""
        if isinstance(value, Integral):
            return int(value)
        if isinstance(value, Real):
            return float(value)
        hint = " (Frame.choice gives an enum's raw value)" if isinstance(value, str) else ""
        raise FrameError(f"{self.name}.{signal}: {value!r} is not a number{hint}")

    def _checked_word(self, values: Mapping[str, float]) -> int:
        """The payload word of the fast path, one checked value at a time."""
        clipped = self._checked_values(values, all_signals=True)
        word = 0
        for field in self._layouts:
            value = clipped.get(field.name, 0)  # only a protected message's Crc may be missing
            if field.to_raw is not None:
                raw = field.to_raw(value)
            else:
                raw = round(value) if field.identity else round((value - field.offset) / field.scale)
            word |= (raw & field.mask) << field.shift
        return word

    def _refusal(self, msg: can.Message) -> FrameError:
        if msg.arbitration_id != self.frame_id or msg.is_extended_id != self.is_extended_id:
            kind = "an extended" if msg.is_extended_id else "a standard"
            return FrameError(f"{self.name} ({self._id}) cannot decode {kind} frame with id "
                              f"{_id_text(msg.arbitration_id, msg.is_extended_id)}")
        got = "a remote frame" if msg.is_remote_frame else len(msg.data)
        return FrameError(f"{self.name} ({self._id}) needs {self.length} data bytes, got {got}")

    def _no_signal(self, signal: str) -> str:
        return f"{self.name} has no signal {signal!r}; {_few(list(self.signal_names), signal, 'signals')}"

    def _encode_by_cantools(self, values: Mapping[str, float]) -> bytearray:
        clipped = self._checked_values(values, all_signals=False)
        try:
            return bytearray(self.message.encode(clipped, scaling=True, strict=False))
        except KeyError as err:
            raise FrameError(f"{self.name}: no value for signal {err.args[0]!r}, which its multiplexer's "
                             f"value selects") from err
        except (cantools.database.EncodeError, OverflowError, ValueError, TypeError) as err:
            raise FrameError(f"{self.name} ({self._id}): cannot encode: {_one_line(err)}") from err

    def _decode_by_cantools(self, data: bytearray) -> dict[str, float]:
        try:
            return self.message.decode(bytes(data), decode_choices=False, scaling=True)
        except (cantools.database.DecodeError, ValueError) as err:
            raise FrameError(f"{self.name} ({self._id}) cannot decode [{data.hex()}]: {_one_line(err)}") from err


class Codec:
    """Frames for every message of one DBC, looked up by name or by a received frame's id."""

    def __init__(self, dbc_path: str | os.PathLike, protect: bool = True) -> None:
        self.path = Path(dbc_path)
        #: whether a message with a ``Crc`` signal gets the bench's E2E protection (not an ECU's own DBC's)
        self.protect = protect
        try:
            database = cantools.database.load_file(self.path, strict=True)
        except (OSError, ValueError, cantools.database.Error) as err:
            raise DbcError(f"{self.path}: cannot load the DBC: {_one_line(err)}") from err
        if not isinstance(database, cantools.database.can.Database):
            raise DbcError(f"{self.path}: not a CAN database (cantools read it as {type(database).__name__})")
        self.database = database
        self._names = [message.name for message in database.messages]
        self._names_by_key = {self._key(message.frame_id, message.is_extended_frame): message.name
                              for message in database.messages}
        self._frames: dict[str, Frame] = {}
        self._frames_by_key: dict[int, Frame] = {}

    def __repr__(self) -> str:
        return f"Codec({str(self.path)!r}, {len(self._names)} messages)"

    @staticmethod
    def _key(frame_id: int, is_extended_id: bool) -> int:
        return frame_id | _EXTENDED_KEY if is_extended_id else frame_id

    def frame(self, message: str) -> Frame:
        """The message's frame, by name (built on first use, then cached)."""
        frame = self._frames.get(message)
        if frame is None:
            try:
                definition = self.database.get_message_by_name(message)
            except KeyError as err:
                raise DbcError(f"{self.path.name} has no message {message!r}; "
                               f"{_few(self._names, message, 'messages')}") from err
            frame = Frame(definition, self.protect)
            self._frames[message] = frame
            self._frames_by_key[self._key(frame.frame_id, frame.is_extended_id)] = frame
        return frame

    def frame_for(self, msg: can.Message) -> Frame | None:
        """The frame of a received message, by arbitration id and id kind; None if the DBC has none."""
        key = (msg.arbitration_id | _EXTENDED_KEY) if msg.is_extended_id else msg.arbitration_id
        frame = self._frames_by_key.get(key)
        if frame is None:
            name = self._names_by_key.get(key)
            return None if name is None else self.frame(name)
        return frame

    def choice(self, message: str, signal: str, name: str) -> int:
        """Raw value of an enum choice, e.g. ``choice("BenchControl", "BenchCommand", "START")``."""
        return self.frame(message).choice(signal, name)

    def cycle_time_s(self, message: str) -> float:
        """The message's GenMsgCycleTime, in seconds; DbcError if the DBC gives none."""
        cycle_time_s = self.frame(message).cycle_time_s
        if cycle_time_s is None:
            raise DbcError(f"{message} has no cycle time in the DBC ({self.path.name}: no GenMsgCycleTime, or 0)")
        return cycle_time_s

    def bounds(self, message: str, signal: str) -> tuple[float, float]:
        """The signal's physical (minimum, maximum) that its frame carries."""
        return self.frame(message).bounds(signal)

    def describe(self, msg: can.Message) -> str:
        """One line for a frame, e.g. ``Command(TorqueRef=0.5, ControllerState=RUNNING, CounterEcho=7)``,
        or ``0x123 [0011]`` for a frame the DBC does not know or cannot decode. Never raises."""
        try:
            frame = self.frame_for(msg)
            if frame is not None:
                frame.decode(msg)  # refuses a frame of the wrong shape
                values = frame.message.decode(bytes(msg.data), decode_choices=True, scaling=True)
                return f"{frame.name}({', '.join(f'{name}={value}' for name, value in values.items())})"
        except Exception:  # describe() words another error: whatever msg is, it must not raise
            pass
        try:
            return f"{_id_text(msg.arbitration_id, msg.is_extended_id)} [{bytes(msg.data).hex()}]"
        except Exception:  # not even a frame
            return repr(msg)
