"""The bench's frames, from the DBC through cantools (dbc/hil_bench.dbc).

The DBC is the single source of truth for ids, layouts and scaling; nothing
here repeats a layout. Physical values are clipped to each signal's range
before encoding (the DBC's database comment says so), so an out-of-range value
saturates on the wire instead of wrapping.

These frames sit on the control path, so a message whose signals are all
little-endian (all of ours) is packed as one 64-bit integer laid out from
cantools' own signal definitions (start bit, length, sign, scale, offset),
with cantools' rounding: about 1 us a frame instead of 3. Anything else (a
big-endian or multiplexed signal) goes through cantools' ``encode``/``decode``.
tests/test_codec.py checks the two bit for bit on every message of the DBC.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import can
import cantools

from harness.errors import FrameError

DBC_PATH = Path(__file__).resolve().parents[1] / "dbc" / "hil_bench.dbc"


class _Frame:
    """One DBC message: its id and a clipping encoder/decoder."""

    __slots__ = ("message", "frame_id", "length", "_bounds", "_layout")

    def __init__(self, message: cantools.database.Message) -> None:
        self.message = message
        self.frame_id = message.frame_id
        self.length = message.length
        self._bounds = tuple((s.name, s.minimum, s.maximum) for s in message.signals)
        packable = not message.is_multiplexed() and all(
            s.byte_order == "little_endian" and not s.is_float for s in message.signals)
        self._layout = tuple(
            (s.name, s.start, (1 << s.length) - 1, s.length if s.is_signed else 0, s.scale, s.offset,
             s.minimum, s.maximum)
            for s in message.signals
        ) if packable else None

    def bounds(self, signal: str) -> tuple[float, float]:
        """The signal's physical (minimum, maximum): what the frame carries without clipping."""
        for name, low, high in self._bounds:
            if name == signal:
                return low, high
        raise KeyError(f"{self.message.name} has no signal {signal!r}")

    def encode(self, values: Mapping[str, float]) -> can.Message:
        if self._layout is None:
            clipped = {}
            for name, low, high in self._bounds:
                value = values[name]
                clipped[name] = low if value < low else high if value > high else value
            data = self.message.encode(clipped, scaling=True, strict=False)
        else:
            word = 0
            for name, start, mask, _signed, scale, offset, low, high in self._layout:
                value = values[name]
                value = low if value < low else high if value > high else value
                word |= (round((value - offset) / scale) & mask) << start
            data = word.to_bytes(self.length, "little")
        return can.Message(arbitration_id=self.frame_id, data=data, is_extended_id=False)

    def decode(self, msg: can.Message) -> dict[str, float]:
        if msg.is_remote_frame or len(msg.data) != self.length:
            raise FrameError(f"{self.message.name} (0x{self.frame_id:03X}) needs {self.length} data bytes, "
                             f"got {'a remote frame' if msg.is_remote_frame else len(msg.data)}")
        if self._layout is None:
            return self.message.decode(msg.data, decode_choices=False, scaling=True)
        word = int.from_bytes(msg.data, "little")
        decoded = {}
        for name, start, mask, signed_length, scale, offset, _low, _high in self._layout:
            raw = (word >> start) & mask
            if signed_length and raw >> (signed_length - 1):
                raw -= 1 << signed_length
            decoded[name] = raw * scale + offset
        return decoded


class BenchCodec:
    """Encoders and decoders for every message of the bench DBC."""

    def __init__(self, dbc_path: Path = DBC_PATH) -> None:
        self.database = cantools.database.load_file(str(dbc_path), strict=True)
        message = self.database.get_message_by_name
        self.bench_control = _Frame(message("BenchControl"))
        self.plant_status = _Frame(message("PlantStatus"))
        self.speed_reference = _Frame(message("SpeedReference"))
        self.feedback = _Frame(message("Feedback"))
        self.command = _Frame(message("Command"))
        self.telemetry = _Frame(message("ControllerTelemetry"))
        self.phase_reference = _Frame(message("PhaseCurrentReference"))
        self.phase_currents = _Frame(message("PhaseCurrents"))
        self.phase_command = _Frame(message("PhaseVoltageCommand"))
        self.phase_telemetry = _Frame(message("PhaseControllerTelemetry"))

    def choice(self, message: str, signal: str, name: str) -> int:
        """Raw value of an enum choice, e.g. ``choice("BenchControl", "BenchCommand", "START")``."""
        choices = self.database.get_message_by_name(message).get_signal_by_name(signal).choices or {}
        for value, choice in choices.items():
            if str(choice) == name:
                return int(value)
        raise KeyError(f"{message}.{signal} has no choice {name!r}; allowed: {', '.join(map(str, choices.values()))}")

    def cycle_time_s(self, message: str) -> float:
        """The message's GenMsgCycleTime, in seconds."""
        cycle_ms = self.database.get_message_by_name(message).cycle_time
        if not cycle_ms:
            raise KeyError(f"{message} has no cycle time in the DBC")
        return cycle_ms / 1000.0

    def describe(self, msg: can.Message) -> str:
        """One-line human description of a frame, for error messages."""
        try:
            decoded = self.database.decode_message(msg.arbitration_id, msg.data)
            name = self.database.get_message_by_frame_id(msg.arbitration_id).name
        except (KeyError, cantools.database.DecodeError):
            return f"0x{msg.arbitration_id:03X} [{msg.data.hex()}]"
        fields = ", ".join(f"{k}={v}" for k, v in decoded.items())
        return f"{name}({fields})"
