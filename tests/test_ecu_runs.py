"""The two stand-in ECUs of examples/ecu, each on its own protocol through its mapping file, against the plant.

* over udp_multicast in a private network namespace, the stand-in in its own process (its own timer): the run
  completes free-running; the plant applied the newest command before each tick and its state is the replay
  of what it applied; the ECU's own log, the frame log and the trace agree to the bit (tests/ecu_record.py);
  and the run, tick by tick, and its step scores are the native reference's (the bench's conditioned
  controller) replayed offline on the ECU's DBC's quanta under the run's own timing, whatever that timing
  was. What timing the run had is printed, never asserted, as are the scores the native reference would
  have had on the bench's own DBC under it;
* on python-can's virtual bus with the stand-in in a thread: an ECU that reports an error or falls silent
  ends the run as a fault, with the disable frames sent at once.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from harness.bench import run_scenario
from harness.ecu.mapping import load_mapping
from harness.kinds import kind_of, load_scenario
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions

from conftest import NETNS_RUN
from ecu_record import ODRIVE, VESC, EcuCase, mapping_for_test, native_free_running, run_and_check_stand_in
from realtime_record import NO_WATCHDOG
from test_ecu_stand_ins import load_stand_in

CASES = {"odrive_style": ODRIVE, "vesc_style": VESC}
UDP_GROUP = "239.74.163.2"
NO_WATCHDOG_SETTINGS = {"scenario.watchdog_periods": NO_WATCHDOG}  # over espina_table2_1khz


def shown(score: float | None) -> str:
    """A score of a report: null where it is undefined (a run that never settled, its timing wrecked)."""
    return "undefined" if score is None else f"{score:.6g}"


@pytest.mark.multiprocess
@pytest.mark.parametrize("name", CASES)
def test_a_stand_in_ecu_is_the_native_law_replayed_on_its_own_timing_and_dbc_quanta(
        name, namespace, tmp_path):
    """Over udp_multicast, the stand-in in its own process: every check of tests/ecu_record.py; the native
    reference's own free-running run is printed beside (its timing is its own: not compared)."""
    bus, wrapper = ["-i", "udp_multicast", "-c", UDP_GROUP], [str(NETNS_RUN)]
    ours = run_and_check_stand_in(CASES[name], tmp_path, "espina_table2_1khz", NO_WATCHDOG_SETTINGS, bus, wrapper)
    native = native_free_running(tmp_path, "espina_table2_1khz", NO_WATCHDOG_SETTINGS, bus, wrapper)
    print("  beside the native reference's own free-running run (its timing, not the ECU's): "
          + ", ".join(f"{score} {ours[score]:.6g} / {shown(native[score])}" for score in ours)
          + f"; its periods without a command: {native['timing']['missing_commands']}")


# -- faults, in process --------------------------------------------------------

def run_against_stand_in(case: EcuCase, tmp_path: Path, scenario, *options: str,
                         heartbeat_timeout_s: float | None = 30.0) -> tuple[dict, Path]:
    """The stand-in on a virtual bus in a thread of this process, the plant free-running against it (the
    heartbeat's timeout the mapping's own with None)."""
    channel = f"ecu-{case.name}-{tmp_path.name}"
    module = load_stand_in(case.name)
    stop = threading.Event()
    thread = threading.Thread(target=module.main, args=(["-i", "virtual", "-c", channel, *options],), kwargs={"stop": stop})
    kind = kind_of(scenario)
    mapping = load_mapping(mapping_for_test(case, tmp_path, heartbeat_timeout_s=heartbeat_timeout_s), kind.ecu_roles,
                           kind.ecu_motor(scenario), scenario.control_period_s)
    thread.start()
    try:
        report = run_scenario(scenario, ["external"], tmp_path / "out", BusOptions(interface="virtual", channel=channel),
                              "external", mode="realtime", progress=lambda _: None, ecu=mapping)
    finally:
        stop.set()
        thread.join(timeout=30)
    assert not thread.is_alive()
    return json.loads(json.dumps(report))["results"]["external"], tmp_path / "out"


def disable_frames_after(out: Path, case: EcuCase, message: str, signal: str, value: str) -> list[float]:
    """When (frame log timestamps) the bench sent ``message`` with ``signal`` = ``value``."""
    db = cantools.database.load_file(case.dbc)
    definition = db.get_message_by_name(message)
    frame_id = definition.frame_id | (case.node_id << case.node_id_shift)
    found = []
    with can.LogReader(out / "frames_external.blf") as reader:
        for msg in reader:
            if msg.arbitration_id == frame_id and definition.decode(bytes(msg.data))[signal] == value:
                found.append(msg.timestamp)
    return found


@pytest.mark.bus
def test_an_ecu_that_reports_an_error_ends_the_run_as_a_fault_and_is_disabled(tmp_path):
    """The ODrive-style ECU injects an error 0.15 s into closed loop (0.1 s of warm-up, then 0.05 s of the run):
    CONTROLLER_FAULT naming the error; Set_Axis_State IDLE goes out at the fault, not only at the end."""
    scenario = load_scenario("espina_table2_1khz", NO_WATCHDOG_SETTINGS)
    result, out = run_against_stand_in(ODRIVE, tmp_path, scenario, "--fail-after-s", "0.15", "--feedback-timeout-s", "30")
    assert result["complete"]
    assert result["fault"] is not None and "Heartbeat.Axis_Error = INJECTED_FAULT (4096)" in result["fault"]
    trace = read_trace_csv(out / "trace_external.csv")
    fault_tick = round(result["fault_t_s"] / 1e-3)
    assert np.all(trace["torque_applied_nm"][fault_tick + 1:-1] == 0.0)  # zero torque from the fault on
    assert trace["ecu_error"][-1] == 4096
    disables = disable_frames_after(out, ODRIVE, "Set_Axis_State", "Axis_Requested_State", "IDLE")
    assert len(disables) == 2  # at the fault, and at the end of the run


@pytest.mark.bus
def test_an_ecu_that_falls_silent_ends_the_run_as_a_timeout(tmp_path):
    """The VESC-style ECU stops every frame 0.15 s into closed loop (0.1 s of warm-up, then 0.05 s of the run): no
    ECU_STATE for the heartbeat's 0.1 s timeout is CONTROLLER_TIMEOUT, and SET_ENABLE DISABLE goes out."""
    scenario = load_scenario("espina_table2_1khz", NO_WATCHDOG_SETTINGS)
    result, out = run_against_stand_in(VESC, tmp_path, scenario, "--silent-after-s", "0.15", "--feedback-timeout-s", "30",
                                       heartbeat_timeout_s=None)
    assert result["complete"]
    assert result["fault"] is not None and "no ECU_STATE from the ECU for 0.1 s" in result["fault"]
    assert 0.15 - 0.1 < result["fault_t_s"]  # silent from 0.05 s of the run, lost 0.1 s later at the earliest
    disables = disable_frames_after(out, VESC, "SET_ENABLE", "Enable", "DISABLE")
    assert len(disables) >= 1
