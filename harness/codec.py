"""The bench's frames, from the DBC through cantools (dbc/hil_bench.dbc).

The DBC is the single source of truth for ids, layouts and scaling; nothing
here repeats a layout. Physical values are clipped to each signal's range
before encoding (the DBC's database comment says so), so an out-of-range value
saturates on the wire instead of wrapping. Encoding skips cantools' strict
range check (about 2 us instead of 5 us a frame): the clip already guarantees it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import can
import cantools

DBC_PATH = Path(__file__).resolve().parents[1] / "dbc" / "hil_bench.dbc"


class _Frame:
    """One DBC message: its id and a clipping encoder/decoder."""

    __slots__ = ("message", "frame_id", "_bounds")

    def __init__(self, message: cantools.database.Message) -> None:
        self.message = message
        self.frame_id = message.frame_id
        self._bounds = tuple((s.name, s.minimum, s.maximum) for s in message.signals)

    def encode(self, values: Mapping[str, float]) -> can.Message:
        clipped = {}
        for name, low, high in self._bounds:
            value = values[name]
            clipped[name] = low if value < low else high if value > high else value
        data = self.message.encode(clipped, scaling=True, strict=False)
        return can.Message(arbitration_id=self.frame_id, data=data, is_extended_id=False)

    def decode(self, msg: can.Message) -> dict[str, float]:
        return self.message.decode(msg.data, decode_choices=False, scaling=True)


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
