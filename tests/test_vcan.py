"""The vcan lane: real SocketCAN (vcan0, and vcan1 with CAN FD) through python-can's ``socketcan``
interface, run by ``scripts/vcan-run`` (on this machine, inside a QEMU guest whose kernel has vcan;
where the host has vcan, on the host). Lockstep only, and few: under TCG Python is about 8x slower.

* Table II over vcan0 with the reference controller in its own process scores exactly as over the
  in-process virtual bus;
* a CAN FD frame goes round vcan1, and the bench runs on an FD bus;
* the frame log replays with python-can's player and decodes with cantools;
* the C firmware of examples/firmware/ (pack/unpack generated from the DBC by cantools) runs the
  conditioned and tracking strategies against the plant, and scores as the Python reference does;
* the two stand-in ECUs of examples/ecu, each on its own protocol (11-bit CANSimple-style, 29-bit VESC-style)
  through its mapping file, free-running: the one realtime test of the lane, at a 4 ms period (the guest
  runs Python about 8x slower), checked as over udp_multicast (tests/ecu_record.py: what holds at any load).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from harness.wire.bus import BusOptions, open_bus
from harness import resources
from harness.record.trace import read_trace_csv
from harness.kinds import load_scenario

from conftest import ROOT, run_hil, run_process, set_args, virtual_report
from ecu_record import ODRIVE, VESC, run_and_check_stand_in

pytestmark = pytest.mark.vcan

FIRMWARE_DIR = ROOT / "examples" / "firmware"
FIRMWARE = FIRMWARE_DIR / "build" / "hil_speed_controller"
SCORES = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s", "steady_state_error", "iae",
          "peak_torque_nm", "saturated_time_s", "peak_integrator_nm")


@pytest.fixture(scope="session", autouse=True)
def vcan_up():
    """The lane's interfaces are up, vcan1 with CAN FD's mtu; a lane without them fails, it never skips."""
    for channel, mtu in (("vcan0", "16"), ("vcan1", "72")):
        net = Path(f"/sys/class/net/{channel}")
        if not net.exists() or (net / "mtu").read_text().strip() != mtu or not int((net / "flags").read_text(), 16) & 1:
            pytest.fail(f"{channel} is not up with mtu {mtu}: run this lane through scripts/vcan-run (see scripts/test)")


def test_table2_over_vcan0_scores_exactly_as_over_the_virtual_bus(tmp_path):
    """Espina et al. Table II's step, the conditioned PI in its own process (``hil controller``) on vcan0."""
    path = load_scenario("espina_table2_no_load").path
    virtual = virtual_report(path, "conditioned", tmp_path / "virtual")["results"]["conditioned"]
    out = tmp_path / "vcan"
    result = run_hil("run", str(path), "--strategy", "conditioned", "-i", "socketcan", "-c", "vcan0",
                     "--no-rrd", "--out", str(out), timeout_s=900)
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["bus"]["interface"] == "socketcan" and report["controller"] == "process"
    vcan = report["results"]["conditioned"]
    assert {k: vcan[k] for k in SCORES} == {k: virtual[k] for k in SCORES}
    assert (out / "trace_conditioned.csv").read_bytes() == (tmp_path / "virtual" / "trace_conditioned.csv").read_bytes()
    assert vcan["rise_time_s"] == pytest.approx(50.9e-3, rel=0.10)    # Table II: conditioned t_r = 50.9 ms


def test_can_fd_round_trip_and_the_bench_on_an_fd_bus(tmp_path):
    options = BusOptions(interface="socketcan", channel="vcan1", fd=True)
    sender, receiver = open_bus(options), open_bus(options)
    try:
        sent = can.Message(arbitration_id=0x3A5, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                           is_extended_id=False)
        sender.send(sent)
        got = receiver.recv(timeout=5)
        assert got is not None and got.is_fd and got.bitrate_switch
        assert (got.arbitration_id, bytes(got.data), got.dlc) == (0x3A5, bytes(range(64)), 64)
    finally:
        sender.shutdown()
        receiver.shutdown()
    result = run_hil("run", "espina_table2_no_load", "--set", "scenario.duration_s=0.005", "--strategy", "tracking",
                     "-i", "socketcan", "-c", "vcan1", "--fd", "--no-rrd", "--out", str(tmp_path / "fd"), timeout_s=600)
    assert result.returncode == 0, result.stderr
    assert json.loads((tmp_path / "fd" / "report.json").read_text())["bus"]["fd"] is True


def test_the_frame_log_replays_with_the_player_and_decodes_with_cantools(tmp_path):
    out = tmp_path / "run"
    result = run_hil("run", "espina_table2_no_load", "--set", "scenario.duration_s=0.005", "--strategy", "conditioned",
                     "-i", "socketcan", "-c", "vcan0", "--no-rrd", "--out", str(out), timeout_s=600)
    assert result.returncode == 0, result.stderr
    logged = list(can.LogReader(str(out / "frames_conditioned.blf")))
    listener = open_bus(BusOptions(interface="socketcan", channel="vcan0"))
    # A Notifier drains the socket while the player sends: a socket read only afterwards lost the log's last
    # 42 frames once (its receive buffer full) on a loaded machine.
    reader = can.BufferedReader()
    notifier = can.Notifier(listener, [reader], timeout=0.1)
    try:
        player = run_process([sys.executable, "-m", "can.player", "-i", "socketcan", "-c", "vcan0",
                              "--ignore-timestamps", str(out / "frames_conditioned.blf")], timeout_s=300)
        assert player.returncode == 0, player.stderr
        replayed = []
        while (msg := reader.get_message(timeout=1.0)) is not None:
            replayed.append(msg)
    finally:
        notifier.stop()
        listener.shutdown()
    assert [(m.arbitration_id, bytes(m.data)) for m in replayed] == [(m.arbitration_id, bytes(m.data)) for m in logged]
    database = cantools.database.load_file(str(resources.dbc_path()))
    names = [database.get_message_by_frame_id(m.arbitration_id).name for m in replayed]
    for msg in replayed:
        database.decode_message(msg.arbitration_id, msg.data)
    assert names.count("Feedback") == names.count("Command") - 1 == 51   # ticks 0..50; START's ack too


def _firmware() -> Path:
    """examples/firmware, built by make (its pack/unpack generated from the DBC); up to date already when
    scripts/test built it on the host before the lane."""
    build = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR)], capture_output=True, text=True)
    assert build.returncode == 0, build.stdout + build.stderr
    return FIRMWARE


@pytest.mark.parametrize("strategy", ["conditioned", "tracking"])
def test_c_firmware_scores_as_the_python_reference(tmp_path, strategy):
    """The C firmware on vcan0 as an external controller (``--controller external``), stopped by pid,
    on Table II's step cut to 0.1 s (past settling at 57 ms; the lane is slow under TCG).

    It runs the same double-precision law in the same order as harness.controllers.speed (its unit tests
    find all 4800 values of the Python reference bit-exact), so its torque commands are expected to
    be the same frames. The stated tolerance allows one quantum of the DBC's TorqueRef (1e-5 N.m) in
    any command, where C's round() and Python's could part on an exact half-quantum tie: the torque
    trace and peak within 1e-5 N.m, the times within one control period, the overshoot within
    1e-3 rad/s (one quantum held for the whole 0.1 s moves the speed by 1e-5 x 0.1 / J = 1.3e-6 rad/s).
    """
    overrides = {"scenario.duration_s": 0.1}
    scenario = load_scenario("espina_table2_no_load", overrides)
    settings = scenario.controller
    virtual = virtual_report("espina_table2_no_load", strategy, tmp_path / "python", overrides)["results"][strategy]
    out = tmp_path / "firmware"
    out.mkdir()
    command = [str(_firmware()), "--interface", "vcan0", "--strategy", strategy,
               "--kp", repr(settings.gains.kp_nm_s_per_rad), "--ki", repr(settings.gains.ki_nm_per_rad),
               "--torque-limit", repr(settings.torque_limit_nm), "--period-us", str(scenario.control_period_us),
               "--exit-on-stop"]
    if strategy == "tracking":
        command += ["--tracking-time-constant", repr(settings.tracking_time_constant_s)]
    with (out / "firmware.log").open("w") as log:
        firmware = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        result = run_hil("run", "espina_table2_no_load", *set_args(overrides), "--strategy", strategy,
                         "--controller", "external", "-i", "socketcan", "-c", "vcan0", "--no-rrd", "--out", str(out),
                         timeout_s=900)
    finally:
        try:
            firmware.wait(timeout=10)      # --exit-on-stop: it leaves after the bench's STOP
        except subprocess.TimeoutExpired:
            os.killpg(firmware.pid, signal.SIGTERM)
            firmware.wait(timeout=10)
    assert result.returncode == 0, result.stderr + (out / "firmware.log").read_text()
    assert firmware.returncode == 0, (out / "firmware.log").read_text()      # it left after STOP, cleanly
    ours = json.loads((out / "report.json").read_text())["results"][strategy]
    period_s = scenario.control_period_s
    for key in ("rise_time_s", "peak_time_s", "settling_time_s"):
        assert ours[key] == pytest.approx(virtual[key], abs=period_s), key
    assert ours["overshoot"] == pytest.approx(virtual["overshoot"], abs=1e-3)
    assert ours["peak_torque_nm"] == pytest.approx(virtual["peak_torque_nm"], abs=1e-5)
    trace = read_trace_csv(out / f"trace_{strategy}.csv")
    reference = read_trace_csv(tmp_path / "python" / f"trace_{strategy}.csv")
    assert abs(trace["torque_command_nm"] - reference["torque_command_nm"]).max() <= 1e-5 + 1e-12
    artifacts = os.environ.get("HIL_TEST_ARTIFACTS")  # scripts/test prints them after the lanes
    if artifacts:
        keys = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s", "peak_torque_nm")
        Path(artifacts, f"firmware_{strategy}.json").write_text(json.dumps(
            {"strategy": strategy, "firmware": {k: ours[k] for k in keys}, "python": {k: virtual[k] for k in keys},
             "largest_torque_command_difference_nm": float(abs(trace["torque_command_nm"]
                                                               - reference["torque_command_nm"]).max())}))


#: ``hil tune --zeta 0.707 --period 4e-3 --delay-periods 1``: the speed PI for a 4 ms period and its delay
ECU_PERIOD_S, ECU_KP, ECU_KI = 4e-3, 0.0552248, 1.58148


@pytest.mark.parametrize("case", [ODRIVE, VESC], ids=lambda case: case.name)
def test_stand_in_ecus_through_their_mappings_on_vcan0(tmp_path, case):
    """Each stand-in ECU in its own process on vcan0 (11-bit and 29-bit ids, a 6-byte frame), the plant
    free-running against it through the example's mapping: Table II's step at 4 ms with gains tuned for it."""
    settings = {"scenario.control_period_s": ECU_PERIOD_S, "scenario.duration_s": 0.4,
                "controller.kp_nm_s_per_rad": ECU_KP, "controller.ki_nm_per_rad": ECU_KI,
                "scenario.watchdog_periods": 100000}
    run_and_check_stand_in(case, tmp_path, "espina_table2_1khz", settings, ["-i", "socketcan", "-c", "vcan0"], [],
                           ("--period-s", repr(ECU_PERIOD_S), "--kp", repr(ECU_KP), "--ki", repr(ECU_KI)))
