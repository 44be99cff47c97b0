"""Tests for dbc/hil_bench.dbc, the single source of truth for the bus.

The expected table below is the bus contract the plant, the bench and the
controllers are written against: a change to the DBC that breaks it must
fail here.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest
from cantools.database.namedsignalvalue import NamedSignalValue

DBC_PATH = Path(__file__).resolve().parents[1] / "dbc" / "hil_bench.dbc"

# name: (frame id, sender, GenMsgCycleTime ms, GenMsgSendType,
#        {signal: (start bit, length, signed, scale, unit)})
EXPECTED = {
    "BenchControl": (0x010, "Bench", 0, "Event", {
        "BenchCommand": (0, 4, False, 1, ""),
        "ControlPeriod": (8, 16, False, 1, "us"),
        "Crc": (48, 8, False, 1, ""),
        "Sequence": (56, 8, False, 1, ""),
    }),
    "PlantStatus": (0x020, "Plant", 10, "CyclicAndEvent", {
        "PlantMode": (0, 4, False, 1, ""),
        "PlantFault": (4, 4, False, 1, ""),
        "TorqueLimited": (8, 1, False, 1, ""),
        "VoltageLimited": (9, 1, False, 1, ""),
        "TorqueLimit": (16, 16, False, 0.0001, "N.m"),
        "Crc": (48, 8, False, 1, ""),
        "Counter": (56, 8, False, 1, ""),
    }),
    "SpeedReference": (0x0F0, "Bench", 10, "CyclicAndEvent", {
        "SpeedRef": (0, 24, True, 0.001, "rad/s"),
        "Crc": (48, 8, False, 1, ""),
        "Sequence": (56, 8, False, 1, ""),
    }),
    "Feedback": (0x100, "Plant", 1, "Cyclic", {
        "Speed": (0, 24, True, 0.001, "rad/s"),
        "Iq": (24, 12, True, 0.01, "A"),
        "Id": (36, 12, True, 0.01, "A"),
        "Crc": (48, 8, False, 1, ""),
        "Counter": (56, 8, False, 1, ""),
    }),
    "Command": (0x101, "Controller", 1, "Event", {
        "TorqueRef": (0, 32, True, 0.00001, "N.m"),
        "ControllerState": (32, 4, False, 1, ""),
        "Crc": (48, 8, False, 1, ""),
        "CounterEcho": (56, 8, False, 1, ""),
    }),
    "ControllerTelemetry": (0x180, "Controller", 1, "Event", {
        "Integrator": (0, 24, True, 0.0001, "N.m"),
        "UnsaturatedOutput": (24, 24, True, 0.0001, "N.m"),
        "Saturated": (48, 1, False, 1, ""),
        "Strategy": (52, 4, False, 1, ""),
        "CounterEcho": (56, 8, False, 1, ""),
    }),
    # Phase-current control (Ghoshal & John, Section IV): three phases in a frame.
    "PhaseCurrentReference": (0x0F1, "Bench", 1, "Cyclic", {
        "IaRef": (0, 16, True, 0.001, "A"),
        "IbRef": (16, 16, True, 0.001, "A"),
        "IcRef": (32, 16, True, 0.001, "A"),
        "Crc": (48, 8, False, 1, ""),
        "Sequence": (56, 8, False, 1, ""),
    }),
    "PhaseCurrents": (0x110, "Plant", 1, "Cyclic", {
        "Ia": (0, 16, True, 0.001, "A"),
        "Ib": (16, 16, True, 0.001, "A"),
        "Ic": (32, 16, True, 0.001, "A"),
        "Crc": (48, 8, False, 1, ""),
        "Counter": (56, 8, False, 1, ""),
    }),
    "PhaseVoltageCommand": (0x111, "Controller", 1, "Event", {
        "Va": (0, 15, True, 0.02, "V"),
        "Vb": (15, 15, True, 0.02, "V"),
        "Vc": (30, 15, True, 0.02, "V"),
        "ControllerState": (45, 3, False, 1, ""),
        "Crc": (48, 8, False, 1, ""),
        "CounterEcho": (56, 8, False, 1, ""),
    }),
    "PhaseControllerTelemetry": (0x181, "Controller", 1, "Event", {
        "OutputA": (0, 16, True, 0.001, "V"),
        "OutputB": (16, 16, True, 0.001, "V"),
        "OutputC": (32, 16, True, 0.001, "V"),
        "SaturatedA": (48, 1, False, 1, ""),
        "SaturatedB": (49, 1, False, 1, ""),
        "SaturatedC": (50, 1, False, 1, ""),
        "Law": (51, 3, False, 1, ""),
        "FixedPoint": (54, 1, False, 1, ""),
        "CounterEcho": (56, 8, False, 1, ""),
    }),
    # The full-FOC mode (Espina et al. Fig. 1): the controller runs the speed PI and both current PIs.
    "FocReference": (0x0F2, "Bench", 10, "CyclicAndEvent", {
        "SpeedRef": (0, 24, True, 0.001, "rad/s"),
        "IqRef": (24, 11, True, 0.01, "A"),
        "IdRef": (35, 11, True, 0.01, "A"),
        "LoopMode": (46, 2, False, 1, ""),
        "Crc": (48, 8, False, 1, ""),
        "Sequence": (56, 8, False, 1, ""),
    }),
    "FocFeedback": (0x102, "Plant", 1, "Cyclic", {
        "Speed": (0, 24, True, 0.001, "rad/s"),
        "Iq": (24, 12, True, 0.01, "A"),
        "Id": (36, 12, True, 0.01, "A"),
        "Crc": (48, 8, False, 1, ""),
        "Counter": (56, 8, False, 1, ""),
    }),
    "VoltageCommand": (0x103, "Controller", 1, "Event", {
        "Vd": (0, 16, True, 0.01, "V"),
        "Vq": (16, 16, True, 0.01, "V"),
        "ControllerState": (32, 4, False, 1, ""),
        "Crc": (48, 8, False, 1, ""),
        "CounterEcho": (56, 8, False, 1, ""),
    }),
    "FocTelemetry": (0x182, "Controller", 1, "Event", {
        "SpeedIntegrator": (0, 16, True, 0.001, "N.m"),
        "IqRef": (16, 12, True, 0.01, "A"),
        "IdIntegrator": (28, 10, True, 0.2, "V"),
        "IqIntegrator": (38, 10, True, 0.2, "V"),
        "TorqueSaturated": (48, 1, False, 1, ""),
        "VoltageSaturated": (49, 1, False, 1, ""),
        "Strategy": (52, 4, False, 1, ""),
        "CounterEcho": (56, 8, False, 1, ""),
    }),
}

ENUMS = {
    ("BenchControl", "BenchCommand"): {0: "NONE", 1: "RESET", 2: "START", 3: "STOP"},
    ("PlantStatus", "PlantMode"): {0: "IDLE", 1: "RUNNING", 2: "STOPPED", 3: "FAULT"},
    ("PlantStatus", "PlantFault"): {0: "NONE", 1: "CONTROLLER_TIMEOUT", 2: "OVERSPEED",
                                    3: "OVERCURRENT", 4: "BAD_COMMAND", 5: "BAD_FRAMES",
                                    6: "CONTROLLER_FAULT"},
    ("Command", "ControllerState"): {0: "IDLE", 1: "RUNNING", 2: "FAULT"},
    ("ControllerTelemetry", "Strategy"): {0: "none", 1: "clamp", 2: "dead_zone",
                                          3: "conditioned", 4: "tracking",
                                          5: "tracking_gain", 15: "external"},
    ("PhaseVoltageCommand", "ControllerState"): {0: "IDLE", 1: "RUNNING", 2: "FAULT"},
    ("PhaseControllerTelemetry", "Law"): {0: "pi", 1: "pi_conditional", 2: "pi_tracking", 3: "pr",
                                          4: "pr_method1", 5: "pr_method2", 7: "external"},
    ("FocReference", "LoopMode"): {0: "SPEED", 1: "CURRENT"},
    ("VoltageCommand", "ControllerState"): {0: "IDLE", 1: "RUNNING", 2: "FAULT"},
    ("FocTelemetry", "Strategy"): {0: "none", 1: "clamp", 2: "dead_zone", 3: "conditioned", 4: "tracking",
                                   5: "tracking_gain", 15: "external"},
}

COUNTERS = {"Sequence", "Counter", "CounterEcho", "Crc"}
FLAGS = {"TorqueLimited", "VoltageLimited", "Saturated", "SaturatedA", "SaturatedB", "SaturatedC", "FixedPoint",
         "TorqueSaturated", "VoltageSaturated"}

MESSAGES = list(EXPECTED)


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH, strict=True)


def fmt(x: float) -> str:
    """Decimal text of a number as a comment writes it: 1e-05 -> '0.00001'."""
    return f"{x:.10f}".rstrip("0").rstrip(".")


def representable(sig):
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed \
        else (0, (1 << sig.length) - 1)
    return lo * sig.scale + sig.offset, hi * sig.scale + sig.offset


def frames(message):
    """Value sets covering min, max and a mid value of every signal and every enum choice."""
    per_signal = {}
    for sig in message.signals:
        mid = sig.minimum + 0.37 * (sig.maximum - sig.minimum)
        if sig.scale == 1:
            mid = round(mid)
        values = [sig.minimum, sig.maximum, mid]
        if sig.choices:
            values += [str(name) for name in sig.choices.values()]
        per_signal[sig.name] = values
    count = max(len(v) for v in per_signal.values())
    return [{name: v[k % len(v)] for name, v in per_signal.items()} for k in range(count)]


def assert_decoded(message, sent, decoded):
    assert set(decoded) == set(sent)
    for sig in message.signals:
        want, got = sent[sig.name], decoded[sig.name]
        if isinstance(want, str):
            assert isinstance(got, NamedSignalValue) and got.name == want, sig.name
            continue
        got = got.value if isinstance(got, NamedSignalValue) else got
        assert abs(got - want) <= sig.scale / 2 + 1e-9, (sig.name, want, got)


def test_exactly_the_listed_messages(db):
    assert sorted((m.name, m.frame_id) for m in db.messages) == \
        sorted((name, spec[0]) for name, spec in EXPECTED.items())
    assert [n.name for n in db.nodes] == ["Bench", "Plant", "Controller"]


def test_arbitration_order(db):
    ids = {m.name: m.frame_id for m in db.messages}
    loop = min(ids["SpeedReference"], ids["Feedback"], ids["Command"], ids["ControllerTelemetry"])
    assert ids["BenchControl"] < ids["PlantStatus"] < loop
    assert ids["Feedback"] < ids["Command"] < ids["ControllerTelemetry"]


def test_database_comment(db):
    comment = db.buses[0].comment
    assert "single source of truth" in comment
    assert "clips" in comment and "before encoding" in comment


@pytest.mark.parametrize("name", MESSAGES)
def test_frame_and_layout(db, name):
    frame_id, sender, _, _, signals = EXPECTED[name]
    msg = db.get_message_by_name(name)
    assert (msg.frame_id, msg.senders, msg.length) == (frame_id, [sender], 8)
    assert not msg.is_extended_frame and not msg.is_fd and msg.frame_id < 0x800
    layout = {s.name: (s.start, s.length, s.is_signed, s.scale, s.unit or "")
              for s in msg.signals}
    assert layout == signals
    for sig in msg.signals:
        assert sig.byte_order == "little_endian", sig.name
        assert sig.offset == 0 and not sig.is_float and not sig.is_multiplexer, sig.name
        assert sig.name[0].isupper() and "_" not in sig.name, sig.name
        assert (sig.minimum, sig.maximum) == pytest.approx(representable(sig), abs=sig.scale * 1e-6), sig.name


@pytest.mark.parametrize("name", MESSAGES)
def test_timing_attributes(db, name):
    _, sender, cycle, send_type, _ = EXPECTED[name]
    msg = db.get_message_by_name(name)
    assert msg.dbc.attributes["GenMsgCycleTime"].value == cycle
    assert msg.cycle_time == (cycle or None)  # cantools maps 0 to None
    assert msg.send_type == send_type


@pytest.mark.parametrize("name", MESSAGES)
def test_comments_and_units(db, name):
    msg = db.get_message_by_name(name)
    assert msg.comment and f"Sent by {msg.senders[0]}" in msg.comment
    for sig in msg.signals:
        unit = sig.unit or ""
        dimensionless = sig.name in COUNTERS | FLAGS or sig.choices is not None
        assert unit or dimensionless, f"{sig.name} needs a unit"
        assert sig.comment, f"{sig.name} needs a comment"
        if unit:
            assert f"Resolution {fmt(sig.scale)} {unit}" in sig.comment, sig.name
            assert fmt(sig.minimum) in sig.comment and fmt(sig.maximum) in sig.comment, sig.name


@pytest.mark.parametrize("name", MESSAGES)
def test_round_trip_cantools(db, name):
    msg = db.get_message_by_name(name)
    for values in frames(msg):
        data = msg.encode(values)
        assert len(data) == 8
        assert_decoded(msg, values, msg.decode(data))


@pytest.mark.parametrize("name", MESSAGES)
def test_round_trip_python_can(db, name):
    msg = db.get_message_by_name(name)
    for values in frames(msg):
        frame = can.Message(arbitration_id=msg.frame_id, is_extended_id=False,
                            is_fd=False, data=msg.encode(values))
        assert frame.dlc == 8
        assert_decoded(msg, values, db.decode_message(frame.arbitration_id, frame.data))


@pytest.mark.parametrize(("name", "signal"), list(ENUMS))
def test_enums_decode_to_names(db, name, signal):
    msg = db.get_message_by_name(name)
    sig = msg.get_signal_by_name(signal)
    assert {int(k): str(v) for k, v in sig.choices.items()} == ENUMS[(name, signal)]
    for raw, label in ENUMS[(name, signal)].items():
        values = {s.name: 0 for s in msg.signals} | {signal: raw}
        got = msg.decode(msg.encode(values))[signal]
        assert isinstance(got, NamedSignalValue)
        assert (got.name, got.value) == (label, raw)


def test_enums_are_exactly_the_listed_ones(db):
    found = {(m.name, s.name) for m in db.messages for s in m.signals if s.choices}
    assert found == set(ENUMS)


def test_generate_c_source(tmp_path):
    subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", str(DBC_PATH),
                    "-o", str(tmp_path)], check=True, capture_output=True, text=True)
    source, header = tmp_path / "hil_bench.c", tmp_path / "hil_bench.h"
    assert source.is_file() and header.is_file()
    text = header.read_text()
    assert "#define HIL_BENCH_FEEDBACK_FRAME_ID (0x100u)" in text
    assert "hil_bench_command_pack" in text
    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler 'cc' on PATH: generated C was not compiled")
    subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(source),
                    "-I", str(tmp_path), "-o", str(tmp_path / "hil_bench.o")],
                   check=True, capture_output=True, text=True)
