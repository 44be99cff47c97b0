"""The bench's codec against cantools: the fast little-endian packing must be
bit-identical to ``cantools.Message.encode``/``decode`` on every DBC message."""

from __future__ import annotations

import random

import can
import pytest

from harness.codec import BenchCodec
from harness.errors import FrameError

FRAME_NAMES = ("bench_control", "plant_status", "speed_reference", "feedback", "command", "telemetry")


@pytest.fixture(scope="module")
def codec():
    return BenchCodec()


def _values(frame, rng: random.Random, spread: float = 1.0) -> dict[str, float]:
    values = {}
    for signal in frame.message.signals:
        low, high = signal.minimum, signal.maximum
        if isinstance(signal.scale, int) and isinstance(signal.offset, int):
            values[signal.name] = rng.randint(low, high)
        else:
            middle, half = (low + high) / 2, (high - low) / 2 * spread
            values[signal.name] = rng.uniform(middle - half, middle + half)
    return values


@pytest.mark.parametrize("name", FRAME_NAMES)
def test_every_message_is_packed_fast_and_bit_identical_to_cantools(codec, name):
    frame = getattr(codec, name)
    assert frame._layout is not None  # all our signals are little-endian: the fast path
    rng = random.Random(name)
    cases = [_values(frame, rng) for _ in range(300)]
    cases += [{s.name: s.minimum for s in frame.message.signals}, {s.name: s.maximum for s in frame.message.signals}]
    cases += [_values(frame, rng, spread=1.5) for _ in range(50)]  # beyond the range: clipped, never wrapped
    for values in cases:
        clipped = {s.name: min(max(values[s.name], s.minimum), s.maximum) for s in frame.message.signals}
        msg = frame.encode(values)
        assert isinstance(msg, can.Message) and msg.arbitration_id == frame.message.frame_id
        assert bytes(msg.data) == frame.message.encode(clipped, scaling=True, strict=False)
        assert frame.decode(msg) == frame.message.decode(msg.data, decode_choices=False, scaling=True)


def test_cycle_times_and_choices_come_from_the_dbc(codec):
    assert codec.cycle_time_s("PlantStatus") == 0.01 and codec.cycle_time_s("SpeedReference") == 0.01
    assert codec.choice("BenchControl", "BenchCommand", "START") == 2
    with pytest.raises(KeyError, match="has no choice 'GO'; allowed: NONE, RESET, START, STOP"):
        codec.choice("BenchControl", "BenchCommand", "GO")
    with pytest.raises(KeyError, match="BenchControl has no cycle time"):
        codec.cycle_time_s("BenchControl")


@pytest.mark.parametrize(("data", "remote", "what"), [(b"\x01\x02", False, "got 2"), (b"", True, "got a remote frame")])
def test_a_frame_of_the_wrong_shape_is_refused(codec, data, remote, what):
    msg = can.Message(arbitration_id=0x101, data=data, is_remote_frame=remote, dlc=0 if remote else len(data),
                      is_extended_id=False)
    with pytest.raises(FrameError, match=rf"Command \(0x101\) needs 8 data bytes, {what}"):
        codec.command.decode(msg)
