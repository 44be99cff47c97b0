"""The stand-in drive ECUs of examples/ecu/ (issue 12): their control law against the bench's reference
``conditioned`` controller, their DBCs against ``struct``, and their protocol, state machine and faults
driven frame by frame on python-can's ``virtual`` bus with the ECU's main loop in a thread of this process.

The stand-ins are loaded from their files (they are not packages, and must not import the bench's).
"""

from __future__ import annotations

import csv
import importlib.util
import math
import signal
import struct
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import can
import cantools
import pytest

from harness.controllers.speed import PiGains, SpeedControllerSettings, SpeedLoopController

ROOT = Path(__file__).resolve().parents[1]
ECU_DIR = ROOT / "examples" / "ecu"
NAMES = ("odrive_style", "vesc_style")
KP, KI, TORQUE_LIMIT_NM, PERIOD_S = 0.2209, 25.28, 1.6, 1e-3   # scenarios/espina_table2_1khz.toml
KT_NM_PER_A = 1.5 * 4 * 0.046                                  # plant/presets/espina_table1.toml
WAIT_S = 2.0                                                   # the longest any wait may take (a failure)


def load_stand_in(name: str) -> ModuleType:
    module_name = f"ecu_stand_in_{name}"
    if module_name not in sys.modules:
        spec = importlib.util.spec_from_file_location(module_name, ECU_DIR / name / "stand_in.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    return sys.modules[module_name]


def load_dbc(name: str) -> cantools.database.Database:
    return cantools.database.load_file(ECU_DIR / name / f"{name}.dbc", strict=True)


def reference_controller(prefilter: bool = True, period_s: float = PERIOD_S) -> SpeedLoopController:
    """The bench's reference: what harness/kinds/speed_loop/node.py runs, one ``update`` per sample."""
    settings = SpeedControllerSettings(PiGains(KP, KI), TORQUE_LIMIT_NM, period_s, prefilter=prefilter)
    return SpeedLoopController.from_settings("conditioned", settings)


def float32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


# --- the law ---------------------------------------------------------------------------------------

def closed_loop_inputs(period_s: float, samples: int) -> list[tuple[float, float]]:
    """(speed_ref_rad_s, speed_rad_s) per sample: a step 0 -> 100 rad/s, then to -60 rad/s, with a load
    step, the speed from a rigid shaft (J of Table I) driven by the reference controller's torque one
    sample late. The output saturates at +e_sat, leaves it, saturates at -e_sat and settles."""
    controller = reference_controller(period_s=period_s)
    controller.reset(0.0)
    inertia_kg_m2, speed_rad_s, torque_nm = 0.8e-3, 0.0, 0.0
    inputs = []
    for k in range(samples):
        speed_ref_rad_s = 100.0 if k < samples // 2 else -60.0
        load_nm = 0.3 if samples // 4 <= k < samples // 2 else 0.0
        inputs.append((speed_ref_rad_s, speed_rad_s))
        speed_rad_s += period_s * (torque_nm - load_nm) / inertia_kg_m2
        torque_nm = controller.update(speed_ref_rad_s, speed_rad_s).output
    return inputs


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("period_s, prefilter, samples", [(1e-3, True, 400), (1e-3, False, 400), (1e-4, True, 3000)])
def test_law_is_the_bench_conditioned_controller_bit_for_bit(name, period_s, prefilter, samples):
    """Same inputs, same torque, bit for bit: the stand-in does the bench's arithmetic in the same order
    (pre-filter of eq (10), then the PI with conditioned integration, eq (12))."""
    module = load_stand_in(name)
    law = module.SpeedLaw(KP, KI, TORQUE_LIMIT_NM, period_s, prefilter=prefilter)
    reference = reference_controller(prefilter, period_s)
    inputs = closed_loop_inputs(period_s, samples)
    law.reset(inputs[0][0])
    reference.reset(inputs[0][0])
    outputs = [(law.update(*sample), reference.update(*sample)) for sample in inputs]
    mismatches = [(k, mine, out.output) for k, (mine, out) in enumerate(outputs) if mine != out.output]
    assert not mismatches, f"{len(mismatches)} of {samples} differ, first {mismatches[0]}"
    saturated = [out.saturated for _, out in outputs]
    torques = [mine for mine, _ in outputs]
    assert TORQUE_LIMIT_NM in torques and -TORQUE_LIMIT_NM in torques, "the sequence must reach both limits"
    assert saturated.count(False) > samples // 4, "and spend time unsaturated"


# --- the DBCs --------------------------------------------------------------------------------------

def test_odrive_dbc_ids_and_bytes():
    db = load_dbc("odrive_style")
    module = load_stand_in("odrive_style")
    commands = {"Heartbeat": 0x01, "Set_Axis_State": 0x07, "Get_Encoder_Estimates": 0x09, "Set_Input_Vel": 0x0D,
                "Set_Input_Torque": 0x0E, "Get_Iq": 0x14}
    protocol = module.OdriveStyleProtocol(db, node_id=1)
    for name, cmd_id in commands.items():
        message = db.get_message_by_name(name)
        assert (message.frame_id, message.is_extended_frame) == (cmd_id, False), name
        assert protocol.frame_id(cmd_id) == 1 << 5 | cmd_id
    assert protocol.frame_id(0x0E) == 0x02E and protocol.frame_id(0x01) == 0x021
    assert "0x02E" in (ECU_DIR / "odrive_style" / "README.md").read_text()
    assert db.get_message_by_name("Heartbeat").cycle_time == 10

    def encode(name, signals):
        return db.get_message_by_name(name).encode(signals)

    assert encode("Get_Encoder_Estimates", {"Pos_Estimate": 1.5, "Vel_Estimate": -12.25}) == struct.pack("<ff", 1.5, -12.25)
    assert encode("Set_Input_Torque", {"Input_Torque": 0.3}) == struct.pack("<f", 0.3)
    assert encode("Set_Input_Vel", {"Input_Vel": 15.9, "Input_Torque_FF": 0.0}) == struct.pack("<ff", 15.9, 0.0)
    assert encode("Get_Iq", {"Iq_Setpoint": 2.0, "Iq_Measured": -1.0}) == struct.pack("<ff", 2.0, -1.0)
    assert encode("Set_Axis_State", {"Axis_Requested_State": "CLOSED_LOOP_CONTROL"}) == struct.pack("<I", 8)
    heartbeat = encode("Heartbeat", {"Axis_Error": "WATCHDOG_TIMER_EXPIRED", "Axis_State": "IDLE",
                                     "Procedure_Result": 0, "Trajectory_Done_Flag": 1})
    assert heartbeat == struct.pack("<IBBBx", 0x400, 1, 0, 1)
    torque_frame, sent_value = protocol.command(1.6)
    assert torque_frame.arbitration_id == 0x02E and sent_value == float32(1.6)
    assert bytes(torque_frame.data) == struct.pack("<f", 1.6)


def test_vesc_dbc_ids_and_bytes():
    db = load_dbc("vesc_style")
    module = load_stand_in("vesc_style")
    packets = {"SET_CURRENT": 0x01, "SET_RPM": 0x03, "STATUS": 0x09, "SET_ENABLE": 0x50, "ECU_STATE": 0x51}
    protocol = module.VescStyleProtocol(db, controller_id=0x2A, pole_pairs=4, flux_linkage_wb=0.046)
    for name, packet_id in packets.items():
        message = db.get_message_by_name(name)
        assert (message.frame_id, message.is_extended_frame) == (packet_id << 8, True), name
        assert protocol.frame_id(packet_id) == packet_id << 8 | 0x2A
    assert protocol.frame_id(0x01) == 0x0000012A
    assert "0x0000012A" in (ECU_DIR / "vesc_style" / "README.md").read_text()
    assert db.get_message_by_name("STATUS").length == 6

    def encode(name, signals):
        return db.get_message_by_name(name).encode(signals)

    assert encode("SET_CURRENT", {"Current": 1.234}) == struct.pack(">i", 1234)
    assert encode("SET_CURRENT", {"Current": -5.797}) == struct.pack(">i", -5797)
    assert encode("SET_RPM", {"Rpm": -3820}) == struct.pack(">i", -3820)
    assert encode("STATUS", {"Erpm": -12345, "Current": -3.4}) == struct.pack(">ih", -12345, -34)
    assert encode("SET_ENABLE", {"Enable": "ENABLE"}) == b"\x01"
    assert encode("ECU_STATE", {"State": "FAULT", "Fault": "FAULT_CODE_FEEDBACK_TIMEOUT", "Alive": 7}) == bytes([2, 128, 7])
    assert protocol.kt_nm_per_a == pytest.approx(0.276, rel=1e-15)
    current_frame, sent_value = protocol.command(1.6)
    assert (current_frame.arbitration_id, current_frame.is_extended_id) == (0x12A, True)
    assert sent_value == round(1.6 / KT_NM_PER_A * 1000) == 5797
    assert bytes(current_frame.data) == struct.pack(">i", 5797)
    assert protocol.erpm_to_rad_s(3820) == pytest.approx(3820 * 2 * math.pi / 60 / 4, rel=1e-15)


# --- the ECU on a bus ------------------------------------------------------------------------------

@dataclass
class Adapter:
    """The test's own view of one ECU's protocol, from the DBC and the README (not the stand-in's code)."""

    name: str
    node_id: int
    closed: tuple[str, str]
    idle: tuple[str, str]
    timed_out: tuple[str, str]
    injected: tuple[str, str]

    def __post_init__(self):
        self.db = load_dbc(self.name)
        self.odrive = self.name == "odrive_style"

    def _frame(self, code: int, name: str, signals: dict) -> can.Message:
        data = self.db.get_message_by_name(name).encode(signals)
        if self.odrive:
            return can.Message(arbitration_id=self.node_id << 5 | code, data=data, is_extended_id=False)
        return can.Message(arbitration_id=code << 8 | self.node_id, data=data, is_extended_id=True)

    def enable(self):
        return (self._frame(0x07, "Set_Axis_State", {"Axis_Requested_State": 8}) if self.odrive
                else self._frame(0x50, "SET_ENABLE", {"Enable": 1}))

    def disable(self):
        return (self._frame(0x07, "Set_Axis_State", {"Axis_Requested_State": 1}) if self.odrive
                else self._frame(0x50, "SET_ENABLE", {"Enable": 0}))

    def speed_native(self, k: int) -> float:
        """The k-th feedback in the wire's unit, exact there: rev/s in float32 (ODrive), erpm (VESC). At rest
        first (the torque saturates), then within a few rad/s of the reference (it does not)."""
        if k == 0:
            return 0
        return 16.0 + 0.125 * (k % 9 - 4) if self.odrive else 3820 + 40 * (k % 9 - 4)

    def to_rad_s(self, native: float) -> float:
        return native * 2 * math.pi if self.odrive else native * 2 * math.pi / 60 / 4

    def feedback(self, native: float):
        return (self._frame(0x09, "Get_Encoder_Estimates", {"Pos_Estimate": 0.0, "Vel_Estimate": native})
                if self.odrive else self._frame(0x09, "STATUS", {"Erpm": native, "Current": 0.0}))

    def reference(self, native: float):
        return (self._frame(0x0D, "Set_Input_Vel", {"Input_Vel": native, "Input_Torque_FF": 0.0}) if self.odrive
                else self._frame(0x03, "SET_RPM", {"Rpm": native}))

    def reference_native(self, step: int = 0):
        """About 100 rad/s, then (``step`` 1) about 104 rad/s."""
        return (16.0 + 0.625 * step) if self.odrive else 3820 + 150 * step

    def reference_rad_s(self, step: int = 0) -> float:
        native = self.reference_native(step)
        return self.to_rad_s(float32(native) if self.odrive else native)

    def heartbeat(self, msg: can.Message) -> tuple[str, str] | None:
        if self.odrive and msg.arbitration_id == self.node_id << 5 | 0x01 and not msg.is_extended_id:
            signals = self.db.get_message_by_name("Heartbeat").decode(msg.data)
            return (str(signals["Axis_State"]), str(signals["Axis_Error"]))
        if not self.odrive and msg.arbitration_id == 0x51 << 8 | self.node_id and msg.is_extended_id:
            signals = self.db.get_message_by_name("ECU_STATE").decode(msg.data)
            return (str(signals["State"]), str(signals["Fault"]))
        return None

    def command_raw(self, msg: can.Message) -> float | None:
        """The command signal's raw value (float32 N.m, int32 mA), from the bytes by ``struct``."""
        if self.odrive and msg.arbitration_id == self.node_id << 5 | 0x0E and not msg.is_extended_id:
            return struct.unpack("<f", msg.data)[0]
        if not self.odrive and msg.arbitration_id == 0x01 << 8 | self.node_id and msg.is_extended_id:
            return struct.unpack(">i", msg.data)[0]
        return None

    def expected_raw(self, torque_nm: float) -> float:
        return float32(torque_nm) if self.odrive else round(torque_nm / KT_NM_PER_A * 1000)


ADAPTERS = {
    "odrive_style": dict(node_id=3, closed=("CLOSED_LOOP_CONTROL", "NONE"), idle=("IDLE", "NONE"),
                         timed_out=("IDLE", "WATCHDOG_TIMER_EXPIRED"), injected=("IDLE", "INJECTED_FAULT")),
    "vesc_style": dict(node_id=0x2A, closed=("ENABLED", "FAULT_CODE_NONE"), idle=("DISABLED", "FAULT_CODE_NONE"),
                       timed_out=("FAULT", "FAULT_CODE_FEEDBACK_TIMEOUT"), injected=("FAULT", "FAULT_CODE_INJECTED")),
}


class Running:
    """The stand-in's ``main`` in a thread on a fresh virtual channel, and the test's own bus on it."""

    def __init__(self, adapter: Adapter, *options: str) -> None:
        self.adapter = adapter
        channel = f"ecu-{uuid.uuid4().hex}"
        self.bus = can.Bus(interface="virtual", channel=channel)  # first: it sees the ECU's first frame
        self.seen: list[tuple[float, can.Message]] = []
        self.stop = threading.Event()
        self.result: list[int] = []
        argv = ["-i", "virtual", "-c", channel, "--node-id", str(adapter.node_id), *options]
        module = load_stand_in(adapter.name)
        self.thread = threading.Thread(target=lambda: self.result.append(module.main(argv, stop=self.stop)))
        self.thread.start()
        try:
            self.wait(lambda msg: adapter.heartbeat(msg) == adapter.idle)  # its bus is open: ours can talk to it
        except BaseException:
            self.close()
            raise

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def wait(self, condition, timeout_s: float = WAIT_S) -> can.Message:
        """The next frame for which ``condition`` holds; every frame received is kept in ``seen``."""
        deadline = time.perf_counter() + timeout_s
        while (left_s := deadline - time.perf_counter()) > 0:
            msg = self.bus.recv(timeout=left_s)
            if msg is not None:
                self.seen.append((time.perf_counter(), msg))
                if condition(msg):
                    return msg
        raise AssertionError(f"{self.adapter.name}: no such frame within {timeout_s} s")

    def quiet_for(self, condition, duration_s: float) -> None:
        """No frame for which ``condition`` holds during ``duration_s``."""
        deadline = time.perf_counter() + duration_s
        while (left_s := deadline - time.perf_counter()) > 0:
            msg = self.bus.recv(timeout=left_s)
            if msg is not None:
                self.seen.append((time.perf_counter(), msg))
                assert not condition(msg), f"{self.adapter.name}: unexpected {msg}"

    def close(self) -> int:
        self.stop.set()
        self.thread.join(WAIT_S)
        self.bus.shutdown()
        assert not self.thread.is_alive() and self.result, f"{self.adapter.name}: main did not return"
        return self.result[0]


@pytest.fixture(params=NAMES)
def adapter(request):
    return Adapter(request.param, **ADAPTERS[request.param])


@pytest.fixture
def run(adapter):
    started = []

    def start(*options: str) -> Running:
        started.append(Running(adapter, *options))
        return started[-1]

    yield start
    for running in started:
        if running.thread.is_alive():
            running.close()


def read_log(path: Path) -> list[dict[str, float]]:
    with open(path, newline="") as file:
        return [{key: float(value) for key, value in row.items()} for row in csv.DictReader(file)]


@pytest.mark.bus
def test_enable_commands_from_the_law_then_disable(adapter, run, tmp_path):
    log_path = tmp_path / "ecu.csv"
    ecu = run("--log", str(log_path))
    is_command = lambda msg: adapter.command_raw(msg) is not None  # noqa: E731
    ecu.send(adapter.reference(adapter.reference_native()))
    ecu.send(adapter.enable())
    ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.closed)
    assert not any(is_command(msg) for _, msg in ecu.seen), "no command before the first feedback"

    # The first tick comes half a period after the first feedback, and uses it.
    ecu.send(adapter.feedback(adapter.speed_native(0)))
    first = ecu.wait(is_command)
    speed_ref_rad_s = adapter.reference_rad_s()
    reference = reference_controller()
    reference.reset(speed_ref_rad_s)
    torque_nm = reference.update(speed_ref_rad_s, adapter.to_rad_s(adapter.speed_native(0))).output
    assert torque_nm == TORQUE_LIMIT_NM
    assert adapter.command_raw(first) == adapter.expected_raw(torque_nm)

    sent_rad_s = {adapter.to_rad_s(adapter.speed_native(0))}
    for k in range(1, 40):
        if k == 20:
            ecu.send(adapter.reference(adapter.reference_native(1)))  # the pre-filter's step response
        ecu.send(adapter.feedback(adapter.speed_native(k)))
        sent_rad_s.add(adapter.to_rad_s(adapter.speed_native(k)))
        ecu.wait(is_command)
    ecu.send(adapter.disable())
    ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.idle)
    ecu.quiet_for(is_command, 0.02)
    assert ecu.close() == 0

    commands = [adapter.command_raw(msg) for _, msg in ecu.seen if is_command(msg)]
    assert commands[-1] == 0, "one command of 0 on disable"
    rows = read_log(log_path)
    assert len(rows) == len(commands) - 1 >= 40, "a log row per tick, a command per tick"
    assert [row["sent_value"] for row in rows] == commands[:-1]
    assert all(any(math.isclose(row["speed_rad_s"], value, rel_tol=1e-15) for value in sent_rad_s) for row in rows)
    references_rad_s = (adapter.reference_rad_s(0), adapter.reference_rad_s(1))
    assert all(any(math.isclose(row["speed_ref_rad_s"], value, rel_tol=1e-15) for value in references_rad_s)
               for row in rows)
    assert rows[-1]["speed_ref_rad_s"] != rows[0]["speed_ref_rad_s"]
    torques_nm = [row["torque_nm"] for row in rows]
    assert TORQUE_LIMIT_NM in torques_nm and sum(abs(torque) < TORQUE_LIMIT_NM for torque in torques_nm) > 20, \
        "saturated and not: the anti-windup and the pre-filter both matter"
    reference = reference_controller()
    reference.reset(rows[0]["speed_ref_rad_s"])
    for row in rows:
        torque_nm = reference.update(row["speed_ref_rad_s"], row["speed_rad_s"]).output
        assert row["torque_nm"] == torque_nm
        assert row["sent_value"] == adapter.expected_raw(torque_nm)
    ticks_s = [row["t_s"] for row in rows]
    assert all(later > earlier for earlier, later in zip(ticks_s, ticks_s[1:]))


@pytest.mark.bus
def test_feedback_timeout_faults_until_the_next_enable(adapter, run):
    ecu = run("--feedback-timeout-s", "0.03")
    ecu.send(adapter.enable())
    ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.closed)
    for k in range(3):
        ecu.send(adapter.feedback(adapter.speed_native(k)))
        ecu.wait(lambda msg: adapter.command_raw(msg) is not None)
    ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.timed_out)
    ecu.quiet_for(lambda msg: adapter.command_raw(msg) is not None, 0.02)
    commands = [adapter.command_raw(msg) for _, msg in ecu.seen if adapter.command_raw(msg) is not None]
    assert commands[-1] == 0 and commands[-2] != 0, "the fault sends one command of 0"
    ecu.send(adapter.disable())  # a disable leaves the error reported
    ecu.quiet_for(lambda msg: adapter.heartbeat(msg) not in (None, adapter.timed_out), 0.03)
    ecu.send(adapter.enable())   # an enable clears it
    ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.closed)
    assert ecu.close() == 0


@pytest.mark.bus
def test_injected_fault(adapter, run):
    ecu = run("--fail-after-s", "0.04", "--feedback-timeout-s", "5")
    ecu.send(adapter.enable())
    closed = ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.closed)
    injected = ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.injected)
    # Send times (the virtual bus stamps a frame as it is sent): the first closed-loop heartbeat went out
    # at most a heartbeat period after the enable.
    assert injected.timestamp - closed.timestamp >= 0.04 - 0.01
    assert ecu.close() == 0


@pytest.mark.bus
def test_silent_after_sends_nothing(adapter, run):
    ecu = run("--silent-after-s", "0.05")
    ecu.send(adapter.enable())
    closed = ecu.wait(lambda msg: adapter.heartbeat(msg) == adapter.closed)  # sent once in closed loop
    ecu.quiet_for(lambda msg: False, 0.12)
    sent_s = [msg.timestamp for _, msg in ecu.seen]  # stamped as sent (the virtual bus's time.time())
    assert max(sent_s) - closed.timestamp < 0.05 + 1e-3, "nothing after --silent-after-s of closed loop"
    ecu.send(adapter.feedback(adapter.speed_native(1)))
    ecu.quiet_for(lambda msg: True, 0.03)
    assert ecu.close() == 0


# --- the process -----------------------------------------------------------------------------------

def stand_in_process(name: str, *options: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(ECU_DIR / name / "stand_in.py"), *options], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly(name, signum, tmp_path):
    log_path = tmp_path / "ecu.csv"
    process = stand_in_process(name, "-i", "virtual", "-c", "alone", "--log", str(log_path))
    try:
        assert "IDLE until enabled" in process.stderr.readline()  # it runs its loop
        process.send_signal(signum)
        _, stderr = process.communicate(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert log_path.read_text().splitlines() == ["t_s,speed_rad_s,speed_ref_rad_s,torque_nm,sent_value"]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("options", [["-i", "virtual", "-c", "x", "--kp", "-1"], ["-c", "x"],
                                     ["-i", "virtual", "-c", "x", "--node-id", "300"],
                                     ["-i", "virtual", "-c", "x", "--period-s", "nan"]])
def test_bad_arguments_one_line_exit_2(name, options):
    process = stand_in_process(name, *options)
    _, stderr = process.communicate(timeout=10)
    assert process.returncode == 2
    assert len(stderr.strip().splitlines()) == 1, stderr


@pytest.mark.parametrize("name", NAMES)
def test_stand_in_uses_neither_the_harness_nor_the_plant(name):
    source = (ECU_DIR / name / "stand_in.py").read_text()
    imports = [line for line in source.splitlines() if line.startswith(("import ", "from "))]
    assert not [line for line in imports if "harness" in line or "plant" in line]
