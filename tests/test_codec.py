"""The wire codec against cantools, on every message of the bench's DBC and of two fixture DBCs.

Encoding must give exactly the bytes of ``cantools Message.encode(values, scaling=True,
strict=False)`` on the values clipped to the range the frame carries, and decoding exactly the
values of ``Message.decode(data, decode_choices=False, scaling=True)``. The clip range is checked
on its own against a closed form (the DBC range within what the raw bits hold). The fixtures
(tests/fixtures/dbc/) are our own: an ODrive-CANSimple-like and a VESC-like DBC, which between
them have big-endian and mixed byte orders, odd start bits, floats of 32 and 64 bits, a 64-bit
integer, CAN FD and a multiplexed message.
"""

from __future__ import annotations

import copy
import math
import random
import struct
import sys
import uuid
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from harness.errors import CrcError, DbcError, FrameError, HilError
from harness.wire.codec import Codec, FastMessage, hand_over

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures" / "dbc"
DBC_PATHS = {
    "hil_bench": ROOT / "dbc" / "hil_bench.dbc",
    "odrive": FIXTURES / "odrive_cansimple_like.dbc",
    "vesc": FIXTURES / "vesc_can_like.dbc",
}
MESSAGES = [(dbc, message.name) for dbc, path in DBC_PATHS.items()
            for message in cantools.database.load_file(path, strict=True).messages]
FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT64_MAX = sys.float_info.max


@pytest.fixture(scope="module")
def codecs() -> dict[str, Codec]:
    return {dbc: Codec(path) for dbc, path in DBC_PATHS.items()}


@pytest.fixture(scope="module")
def codec(codecs) -> Codec:
    return codecs["hil_bench"]


def carried_range(signal) -> tuple[float, float]:
    """Closed form of what the frame should carry: the signal's raw range in physical units,
    within the DBC's [minimum|maximum] where it gives one."""
    if signal.is_float:
        raw_low, raw_high = (-FLOAT32_MAX, FLOAT32_MAX) if signal.length == 32 else (-FLOAT64_MAX, FLOAT64_MAX)
    elif signal.is_signed:
        raw_low, raw_high = -(2 ** (signal.length - 1)), 2 ** (signal.length - 1) - 1
    else:
        raw_low, raw_high = 0, 2 ** signal.length - 1
    low, high = sorted((raw_low * signal.scale + signal.offset, raw_high * signal.scale + signal.offset))
    low, high = max(low, -FLOAT64_MAX), min(high, FLOAT64_MAX)
    if signal.minimum is not None:
        low = max(low, signal.minimum)
    if signal.maximum is not None:
        high = min(high, signal.maximum)
    return low, high


def candidate_values(signal, low: float, high: float, rng: random.Random) -> list[float]:
    """Values worth encoding: the range ends, zero, just outside, far outside, between quanta
    (ties of cantools' round-half-to-even included) and random ones within and around the range."""
    quantum = abs(signal.scale)
    middle = low / 2 + high / 2
    values = [low, high, 0, 0.0, middle]
    if not signal.is_float:
        values += [low - quantum, high + quantum, low - 0.5 * quantum, high + 0.5 * quantum, low - 1e6 * quantum,
                   high + 1e6 * quantum, -1e300, 1e300]
        for _ in range(6):  # between quanta: a quarter, a half (a tie) and three quarters of one
            k = rng.randint(0, min(2 ** signal.length - 1, 2 ** 52))
            base = low + k * quantum
            values += [base + fraction * quantum for fraction in (0.25, 0.5, 0.75)]
        if isinstance(signal.scale, int) and isinstance(low, int) and isinstance(high, int):
            values += [rng.randint(low, high) for _ in range(10)]
    else:
        values += [-0.0, 1e-45, -1e-310, FLOAT32_MAX, -FLOAT32_MAX, 1e39, -1e39, 1e300, -1e300, 1.0000001, 1 / 3]
        if signal.minimum is not None:
            values += [signal.minimum - 1e-3, signal.maximum + 1e-3]
    span = min(high / 2 - low / 2, 1e300)  # a float64's whole range would overflow uniform()
    values += [rng.uniform(middle - span, middle + span) for _ in range(20)]
    values += [rng.uniform(middle - 1.5 * span, middle + 1.5 * span) for _ in range(10)]
    return values


def multiplexer_ids(message) -> dict[str, list[int]]:
    """multiplexer signal -> the ids that select a branch."""
    ids: dict[str, set[int]] = {}
    for signal in message.signals:
        if signal.multiplexer_signal is not None:
            ids.setdefault(signal.multiplexer_signal, set()).update(signal.multiplexer_ids)
    return {name: sorted(values) for name, values in ids.items()}


def value_cases(frame, rng: random.Random, count: int = 300) -> list[dict[str, float]]:
    message = frame.message
    candidates = {s.name: candidate_values(s, *frame.bounds(s.name), rng) for s in message.signals}
    selectors = multiplexer_ids(message)
    for name, ids in selectors.items():
        candidates[name] = ids
    cases = [{name: rng.choice(values) for name, values in candidates.items()} for _ in range(count)]
    for end in (0, 1):  # every signal at one end of its range together
        cases.append({s.name: frame.bounds(s.name)[end] for s in message.signals})
        for name, ids in selectors.items():
            cases[-1][name] = ids[end - 1]
    return cases


def same_values(got: dict, expected: dict) -> bool:
    """The same int/float type for every value, ints ==, floats bit for bit (the sign of a zero, NaN)."""
    if got.keys() != expected.keys():
        return False
    for name, value in expected.items():
        other = got[name]
        if type(other) is not type(value):
            return False
        if isinstance(value, float) and struct.pack("<d", other) != struct.pack("<d", value):
            return False
        if other != value and not isinstance(value, float):
            return False
    return True


def to_msg(frame, data: bytes, **overrides) -> can.Message:
    fields = dict(arbitration_id=frame.frame_id, is_extended_id=frame.is_extended_id, data=data, is_fd=frame.is_fd)
    return can.Message(**(fields | overrides))


@pytest.mark.parametrize(("dbc", "name"), MESSAGES)
def test_the_frame_carries_the_dbc_range_within_the_raw_bits(codecs, dbc, name):
    frame = codecs[dbc].frame(name)
    for signal in frame.message.signals:
        low, high = frame.bounds(signal.name)
        expected_low, expected_high = carried_range(signal)
        assert low == pytest.approx(expected_low, rel=1e-15, abs=0)
        assert high == pytest.approx(expected_high, rel=1e-15, abs=0)
        assert low >= expected_low and high <= expected_high  # moved inward if at all, never outward


@pytest.mark.parametrize(("dbc", "name"), MESSAGES)
def test_every_message_encodes_bit_identical_to_cantools_on_the_clipped_values(codecs, dbc, name):
    frame = codecs[dbc].frame(name)
    message = frame.message
    assert frame.fast_path is not message.is_multiplexed()  # everything but multiplexing is packed here
    bounds = {s.name: frame.bounds(s.name) for s in message.signals}
    for values in value_cases(frame, random.Random(f"{dbc}/{name}")):
        clipped = {n: min(max(v, bounds[n][0]), bounds[n][1]) for n, v in values.items()}
        msg = frame.encode(values)
        assert isinstance(msg, can.Message) and msg.arbitration_id == frame.message.frame_id
        assert msg.is_extended_id == message.is_extended_frame and msg.dlc == len(msg.data) == message.length
        assert bytes(msg.data) == message.encode(clipped, scaling=True, strict=False), values
        assert same_values(frame.decode(msg), message.decode(msg.data, decode_choices=False, scaling=True))


@pytest.mark.parametrize(("dbc", "name"), MESSAGES)
def test_every_message_decodes_random_payloads_as_cantools_does(codecs, dbc, name):
    frame = codecs[dbc].frame(name)
    rng = random.Random(f"payloads {dbc}/{name}")
    decoded = 0
    for _ in range(300):
        data = rng.randbytes(frame.length)
        try:
            expected = frame.message.decode(data, decode_choices=False, scaling=True)
        except cantools.database.DecodeError:  # a multiplexer value that selects no branch
            with pytest.raises(FrameError, match=rf"{name} \(0x[0-9A-F]+\) cannot decode \[{data.hex()}\]"):
                frame.decode(to_msg(frame, data))
            continue
        assert same_values(frame.decode(to_msg(frame, data)), expected), data.hex()
        decoded += 1
    assert decoded > 0 or frame.message.is_multiplexed()


def test_a_multiplexed_message_decodes_every_branch_as_cantools_does(codecs):
    frame = codecs["odrive"].frame("TxSdo")
    rng = random.Random("TxSdo branches")
    for endpoint in multiplexer_ids(frame.message)["Endpoint_ID"]:
        for _ in range(100):
            raw = {s.name: rng.getrandbits(s.length) if not s.is_signed else rng.getrandbits(s.length - 1)
                   for s in frame.message.signals}
            raw["Endpoint_ID"] = endpoint
            data = frame.message.encode(raw, scaling=False, strict=False)
            expected = frame.message.decode(data, decode_choices=False, scaling=True)
            assert set(expected) > {"Opcode", "Endpoint_ID"}
            assert same_values(frame.decode(to_msg(frame, data)), expected)


@pytest.mark.parametrize(("dbc", "message", "signal", "value", "expected_raw"), [
    ("odrive", "Set_Axis_State", "Axis_Requested_State", 5e9, 2**32 - 1),  # [0|0]: its 32 bits' maximum
    ("odrive", "Set_Axis_State", "Axis_Requested_State", -3, 0),
    ("vesc", "CAN_PACKET_SET_RPM", "Rpm", 1e10, 2**31 - 1),  # [0|0], signed, big-endian
    ("vesc", "CAN_PACKET_SET_RPM", "Rpm", -1e10, -(2**31)),
    ("vesc", "CAN_PACKET_SET_CURRENT", "Current", 250.0, 200_000),  # the DBC's range: 200 A
    ("hil_bench", "Feedback", "Iq", 40.0, 2047),  # 12 bits: the DBC range 20.47 A
])
def test_an_out_of_range_value_saturates_on_the_wire(codecs, dbc, message, signal, value, expected_raw):
    frame = codecs[dbc].frame(message)
    values = {name: 0 for name in frame.signal_names} | {signal: value}
    decoded_raw = frame.message.decode(frame.encode(values).data, decode_choices=False, scaling=False)
    assert decoded_raw[signal] == expected_raw


def test_a_float32_without_range_clips_to_float32_and_a_float64_is_not_clipped(codecs):
    frame = codecs["odrive"].frame("Set_Input_Torque")
    assert bytes(frame.encode({"Input_Torque": 1e39}).data) == struct.pack("<f", FLOAT32_MAX)
    assert bytes(frame.encode({"Input_Torque": -1e300}).data) == struct.pack("<f", -FLOAT32_MAX)
    trace = codecs["odrive"].frame("Fixture_Trace_FD")
    values = {name: 0 for name in trace.signal_names} | {"Position_F64": 1e300}
    assert trace.decode(trace.encode(values))["Position_F64"] == 1e300
    assert trace.bounds("Position_F64") == (-FLOAT64_MAX, FLOAT64_MAX)


def test_numbers_of_other_types_encode_as_python_floats_and_ints(codecs):
    frame = codecs["hil_bench"].frame("Feedback")
    python = {"Speed": 104.719, "Iq": -1.25, "Id": 0.5, "Counter": 17}
    expected = bytes(frame.encode(python).data)
    assert bytes(frame.encode({"Speed": np.float64(104.719), "Iq": -1.25, "Id": 0.5, "Counter": np.int64(17)}).data
                 ) == expected
    assert bytes(frame.encode(python | {"Counter": True}).data) == bytes(frame.encode(python | {"Counter": 1}).data)


def test_an_fd_frame_is_sent_as_fd(codecs):
    frame = codecs["odrive"].frame("Fixture_Trace_FD")
    msg = frame.encode({name: 1 for name in frame.signal_names})
    assert frame.is_fd and msg.is_fd and msg.dlc == 48 and not msg.is_extended_id
    assert not codecs["odrive"].frame("Heartbeat").encode(
        {name: 0 for name in codecs["odrive"].frame("Heartbeat").signal_names}).is_fd


def test_frames_are_found_by_id_and_id_kind(codecs):
    odrive, vesc = codecs["odrive"], codecs["vesc"]
    heartbeat = odrive.frame("Heartbeat")
    assert heartbeat.frame_id == 0x021 and (heartbeat.frame_id >> 5, heartbeat.frame_id & 0x1F) == (1, 0x01)
    assert odrive.frame_for(can.Message(arbitration_id=0x021, is_extended_id=False)) is heartbeat
    assert odrive.frame_for(can.Message(arbitration_id=0x021, is_extended_id=True)) is None
    assert odrive.frame_for(can.Message(arbitration_id=0x7FF, is_extended_id=False)) is None
    status = vesc.frame("CAN_PACKET_STATUS")
    assert status.is_extended_id and status.frame_id == 9 << 8 | 1
    assert vesc.frame_for(can.Message(arbitration_id=0x901, is_extended_id=True)) is status
    assert vesc.frame_for(can.Message(arbitration_id=0x901, is_extended_id=False)) is None
    assert odrive.frame("Heartbeat") is heartbeat  # built once


def test_cycle_times_and_choices_come_from_the_dbc(codec, codecs):
    assert codec.cycle_time_s("PlantStatus") == 0.01 and codec.cycle_time_s("SpeedReference") == 0.01
    assert codec.choice("BenchControl", "BenchCommand", "START") == 2
    with pytest.raises(DbcError, match="has no choice 'GO'; allowed: NONE, RESET, START, STOP"):
        codec.choice("BenchControl", "BenchCommand", "GO")
    with pytest.raises(DbcError, match="BenchControl has no cycle time"):
        codec.cycle_time_s("BenchControl")
    assert codec.frame("BenchControl").cycle_time_s is None and codec.frame("Feedback").cycle_time_s == 0.001
    odrive = codecs["odrive"]
    assert odrive.cycle_time_s("Heartbeat") == 0.1
    assert odrive.choice("Heartbeat", "Axis_State", "CLOSED_LOOP_CONTROL") == 8
    assert odrive.frame("Set_Axis_State").choice("Axis_Requested_State", "IDLE") == 1
    assert odrive.frame("Set_Axis_State").cycle_time_s is None
    with pytest.raises(DbcError, match="Set_Axis_State has no cycle time"):
        odrive.cycle_time_s("Set_Axis_State")
    with pytest.raises(DbcError, match=r"Get_Iq.Iq_Measured has no choice 'HIGH'; allowed: none"):
        odrive.choice("Get_Iq", "Iq_Measured", "HIGH")


@pytest.mark.parametrize(("data", "remote", "what"), [(b"\x01\x02", False, "got 2"), (b"", True, "got a remote frame")])
def test_a_frame_of_the_wrong_shape_is_refused(codec, data, remote, what):
    msg = can.Message(arbitration_id=0x101, data=data, is_remote_frame=remote, dlc=0 if remote else len(data),
                      is_extended_id=False)
    with pytest.raises(FrameError, match=rf"Command \(0x101\) needs 8 data bytes, {what}"):
        codec.frame("Command").decode(msg)


@pytest.mark.parametrize(("dbc", "name"),
                         [("hil_bench", "Command"), ("odrive", "TxSdo"), ("vesc", "CAN_PACKET_STATUS")])
def test_a_frame_of_another_message_is_refused(codecs, dbc, name):
    frame = codecs[dbc].frame(name)
    data = bytes(frame.length)
    with pytest.raises(FrameError, match=rf"{name} \(0x[0-9A-F]+\) cannot decode an? \w+ frame with id 0x"):
        frame.decode(to_msg(frame, data, arbitration_id=frame.frame_id + 1))
    kind = "a standard" if frame.is_extended_id else "an extended"
    with pytest.raises(FrameError, match=rf"{name} .* cannot decode {kind} frame"):
        frame.decode(to_msg(frame, data, is_extended_id=not frame.is_extended_id))
    with pytest.raises(FrameError, match=rf"{name} .* needs {frame.length} data bytes, got a remote frame"):
        frame.decode(to_msg(frame, b"", is_remote_frame=True, is_fd=False, dlc=frame.length))


def _zeros(frame) -> dict[str, float]:
    values = {name: 0 for name in frame.signal_names}
    for name, ids in multiplexer_ids(frame.message).items():
        values[name] = ids[0]
    return values


ENCODE_FRAMES = [("hil_bench", "Feedback", "Speed"), ("odrive", "Get_Iq", "Iq_Measured"),
                 ("odrive", "Fixture_Trace_FD", "Timestamp_us"), ("odrive", "TxSdo", "Vel_Limit"),
                 ("vesc", "Fixture_Odd_Bits", "Be_Odd_12")]


@pytest.mark.parametrize(("dbc", "name", "signal"), ENCODE_FRAMES)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_value_that_is_not_finite_is_refused(codecs, dbc, name, signal, value):
    frame = codecs[dbc].frame(name)
    with pytest.raises(FrameError, match=rf"{name}\.{signal}: {value!r} is not a finite number"):
        frame.encode(_zeros(frame) | {signal: value})


@pytest.mark.parametrize(("dbc", "name", "signal"), ENCODE_FRAMES)
@pytest.mark.parametrize("value", ["RUNNING", None, b"\x01", 1j])
def test_a_value_that_is_not_a_number_is_refused(codecs, dbc, name, signal, value):
    frame = codecs[dbc].frame(name)
    with pytest.raises(FrameError, match=rf"{name}\.{signal}: .* is not a number"):
        frame.encode(_zeros(frame) | {signal: value})


@pytest.mark.parametrize(("dbc", "name", "signal"), ENCODE_FRAMES)
def test_a_missing_signal_is_refused(codecs, dbc, name, signal):
    frame = codecs[dbc].frame(name)
    values = _zeros(frame)
    del values[signal]
    if name == "TxSdo":
        values["Endpoint_ID"] = 397  # the branch that needs Vel_Limit
    with pytest.raises(FrameError, match=rf"{name}: no value for signal '{signal}'"):
        frame.encode(values)
    with pytest.raises(FrameError, match=rf"{name}: the values must map signal names to numbers, not be a list"):
        frame.encode(list(values))


def test_a_multiplexer_value_that_selects_nothing_is_refused(codecs):
    frame = codecs["odrive"].frame("TxSdo")
    with pytest.raises(FrameError, match=r"TxSdo \(0x025\): cannot encode: .*multiplexer"):
        frame.encode(_zeros(frame) | {"Endpoint_ID": 5})


def test_a_huge_finite_value_saturates(codecs):
    frame = codecs["hil_bench"].frame("Command")
    msg = frame.encode({"TorqueRef": FLOAT64_MAX, "ControllerState": 10**400, "CounterEcho": -1e308, "Crc": 0x5A})
    assert bytes(msg.data) == frame.message.encode({"TorqueRef": 21474.83647, "ControllerState": 15, "CounterEcho": 0,
                                                   "Crc": 0x5A})


def test_unknown_messages_and_signals_are_named(codec, codecs):
    with pytest.raises(DbcError, match=r"hil_bench.dbc has no message 'Feedbak'; did you mean Feedback or FocFeedback\? "
                                       r"its 14 messages: Feedback, .*"):
        codec.frame("Feedbak")
    with pytest.raises(DbcError, match=r"Feedback has no signal 'Sped'; did you mean Speed\? its 5 signals: Speed, "):
        codec.bounds("Feedback", "Sped")
    with pytest.raises(DbcError, match=r"Feedback has no signal 'Torque'; its 5 signals: Speed, Iq, Id, Crc, Counter"):
        codec.frame("Feedback").choice("Torque", "HIGH")
    with pytest.raises(DbcError, match="has no message 'Nope'"):
        codecs["vesc"].cycle_time_s("Nope")
    with pytest.raises(DbcError, match="has no message 'Nope'"):
        codecs["odrive"].choice("Nope", "Axis_State", "IDLE")


@pytest.mark.parametrize(("text", "reason"), [
    (None, "No such file or directory"),
    ("this is not a DBC\n", "Invalid syntax"),
    ('VERSION ""\nBO_ 1 M: 8 A\n SG_ X : 0|8@1+ (1,0) [0|0] "" A\n SG_ Y : 4|8@1+ (1,0) [0|0] "" A\n', "overlapping"),
])
def test_a_dbc_that_cannot_be_loaded_is_named_with_the_reason(tmp_path, text, reason):
    path = tmp_path / "broken.dbc"
    if text is not None:
        path.write_text(text)
    with pytest.raises(DbcError, match=rf"broken\.dbc: cannot load the DBC: .*{reason}") as caught:
        Codec(path)
    assert "\n" not in str(caught.value) and isinstance(caught.value, HilError)
    assert isinstance(caught.value.__cause__, Exception)


def test_describe_names_the_message_or_gives_the_raw_frame(codec):
    command = codec.frame("Command")
    msg = command.encode({"TorqueRef": 0.5, "ControllerState": 1, "CounterEcho": 7})
    assert codec.describe(msg) == f"Command(TorqueRef=0.5, ControllerState=RUNNING, Crc={msg.data[6]}, CounterEcho=7)"
    assert codec.describe(can.Message(arbitration_id=0x123, data=b"\x00\x11", is_extended_id=False)) == "0x123 [0011]"
    assert codec.describe(can.Message(arbitration_id=0x101, data=b"\x00\x11", is_extended_id=False)) == "0x101 [0011]"
    assert codec.describe(can.Message(arbitration_id=0x101, data=b"", is_extended_id=True)) == "0x00000101 []"
    assert isinstance(codec.describe(None), str)


def test_a_fast_message_crosses_the_virtual_bus_as_a_can_message_does(codecs):
    frames = [codecs["hil_bench"].frame("Feedback"), codecs["odrive"].frame("Fixture_Trace_FD"),
              codecs["vesc"].frame("CAN_PACKET_STATUS")]
    channel = f"test_codec-{uuid.uuid4()}"
    with (can.Bus(interface="virtual", channel=channel) as sender,
          can.Bus(interface="virtual", channel=channel) as receiver):
        for frame in frames:
            sent = frame.encode({name: 1 for name in frame.signal_names})
            plain = can.Message(arbitration_id=sent.arbitration_id, is_extended_id=sent.is_extended_id,
                                data=bytes(sent.data), is_fd=sent.is_fd)
            assert isinstance(sent, FastMessage) and sent.equals(plain, timestamp_delta=None)
            sender.send(sent)
            sender.send(plain)
            got_fast, got_plain = receiver.recv(timeout=5.0), receiver.recv(timeout=5.0)
            assert isinstance(got_fast, FastMessage) and got_fast is not sent and got_fast.data is not sent.data
            assert got_fast.equals(got_plain, timestamp_delta=None)
            assert got_fast.equals(sent, timestamp_delta=None, check_channel=False) and got_fast.channel == channel
            assert frame.decode(got_fast) == frame.decode(sent)


def test_a_deep_copy_of_a_fast_message_is_independent(codec):
    original = codec.frame("Feedback").encode({"Speed": 1.0, "Iq": 2.0, "Id": 3.0, "Counter": 4})
    original.channel = "vcan0"
    kept = bytes(original.data)
    duplicate = copy.deepcopy(original)
    assert type(duplicate) is FastMessage and duplicate is not original and duplicate.data is not original.data
    assert duplicate.equals(original, timestamp_delta=None) and duplicate.timestamp == original.timestamp
    duplicate.data[0] ^= 0xFF
    duplicate.arbitration_id = 0x7FF
    assert bytes(original.data) == kept and original.arbitration_id == 0x100
    built = FastMessage(arbitration_id=0x10, data=[1, 2, 3], is_extended_id=False)
    assert copy.deepcopy(built).equals(built, timestamp_delta=None)


def test_a_handed_over_frame_is_the_first_receivers_and_a_copy_for_the_next(codec):
    """hand_over: python-can's VirtualBus.send takes one deep copy a receiver; the first is the frame
    itself (timestamp, channel and is_rx set on it by the bus), the second an independent copy. A frame
    not handed over is copied for every receiver, and so is a handed-over frame sent again."""
    channel = f"test_codec-{uuid.uuid4()}"
    frame = codec.frame("Feedback")
    with (can.Bus(interface="virtual", channel=channel) as sender,
          can.Bus(interface="virtual", channel=channel) as first,
          can.Bus(interface="virtual", channel=channel) as second):
        sent = hand_over(frame.encode({"Speed": 1.5, "Iq": 2.0, "Id": -3.0, "Counter": 9}))
        sender.send(sent)
        got = [first.recv(timeout=5.0), second.recv(timeout=5.0)]
        assert sum(msg is sent for msg in got) == 1
        other = next(msg for msg in got if msg is not sent)
        assert other.data is not sent.data and other.equals(sent, timestamp_delta=None)
        assert all(msg.is_rx and msg.channel == channel for msg in got)
        assert [frame.decode(msg) for msg in got] == [frame.decode(sent)] * 2
        sender.send(sent)  # sent again: no longer handed over, both receivers get copies
        assert all(msg is not sent for msg in (first.recv(timeout=5.0), second.recv(timeout=5.0)))
        plain = can.Message(arbitration_id=0x10, data=[1], is_extended_id=False)
        assert hand_over(plain) is plain and not hasattr(plain, "handed_over")


def _crc8_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 bit by bit, as the CRC catalogue defines it (width 8, poly 0x1D, init 0xFF, no
    reflection, xorout 0xFF): the reference harness.wire.e2e's table-driven CRC is checked against."""
    crc = 0xFF
    for byte in data:
        for bit in range(7, -1, -1):
            top = (crc >> 7) ^ ((byte >> bit) & 1)
            crc = ((crc << 1) & 0xFF) ^ (0x1D if top else 0)
    return crc ^ 0xFF


def test_the_e2e_crc_is_crc8_sae_j1850():
    from harness.wire import e2e

    assert e2e.crc8(b"123456789") == 0x4B == _crc8_bitwise(b"123456789")  # the catalogue's check value
    rng = np.random.default_rng(11)
    for _ in range(200):
        data = rng.integers(0, 256, size=int(rng.integers(0, 12)), dtype=np.uint8).tobytes()
        assert e2e.crc8(data) == _crc8_bitwise(data)


@pytest.mark.parametrize("name", ["BenchControl", "PlantStatus", "SpeedReference", "Feedback", "Command",
                                  "PhaseCurrentReference", "PhaseCurrents", "PhaseVoltageCommand"])
def test_every_applied_frame_carries_its_crc_and_a_bad_one_is_refused(codec, name):
    """Byte 6 holds the CRC of the id (low byte, high byte) and bytes 0-5 and 7; any one bit flipped, or
    the payload on another id, is refused by accept() (decode() still reads the layout, as cantools)."""
    frame = codec.frame(name)
    values = {signal: frame.bounds(signal)[1] / 3 for signal in frame.signal_names if signal != "Crc"}
    msg = frame.encode(values)
    data = bytes(msg.data)
    assert data[6] == _crc8_bitwise(bytes([frame.frame_id & 0xFF, frame.frame_id >> 8]) + data[:6] + data[7:])
    assert frame.accept(msg) == frame.decode(msg)
    for byte in range(8):
        for bit in range(8):
            corrupted = can.Message(arbitration_id=frame.frame_id, is_extended_id=False,
                                    data=data[:byte] + bytes([data[byte] ^ (1 << bit)]) + data[byte + 1:])
            with pytest.raises(CrcError, match=rf"{name} \(0x[0-9A-F]+\): CRC 0x[0-9a-f]+ is not the payload's"):
                frame.accept(corrupted)
    moved = codec.frame("Feedback" if name != "Feedback" else "Command")
    with pytest.raises(FrameError):  # another id: another frame, whatever the bytes say
        moved.accept(can.Message(arbitration_id=moved.frame_id, is_extended_id=False, data=data))


def test_a_crc_given_is_sent_as_given(codec):
    """What a fault injection needs: a frame with a wrong CRC, on purpose."""
    frame = codec.frame("Command")
    msg = frame.encode({"TorqueRef": 0.5, "ControllerState": 1, "CounterEcho": 7, "Crc": 0})
    assert msg.data[6] == 0 and msg.data[6] != frame.encode({"TorqueRef": 0.5, "ControllerState": 1,
                                                             "CounterEcho": 7}).data[6]
    with pytest.raises(CrcError):
        frame.accept(msg)
