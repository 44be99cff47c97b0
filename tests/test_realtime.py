"""Realtime mode: the plant on the wall clock against controllers in their own processes over udp_multicast
in a private network namespace.

Each test checks what realtime guarantees against the run's own record (tests/realtime_record.py): the
answers as the frame log shows them, the torque applied over every period as the protocol says, the
drive's state as a replay of what was applied, a fault at the tick the record puts it. What timing the run
had is printed, never asserted: these hold on a machine at any load. (How close a realtime run comes to
lockstep is the machine's business: benchmarks/realtime_vs_lockstep.py measures it.)
"""

from __future__ import annotations

import json
import os

import pytest

from harness.kinds import load_scenario

from conftest import NETNS_RUN, first_fault_status, run_against_hil_controller, run_hil, set_args
from realtime_record import NO_WATCHDOG, SPEED_LOOP, check_drive_replay, check_run

pytestmark = pytest.mark.multiprocess

TIMING_KEYS = {"mode", "periods", "wall_s", "tick_lateness_s", "overruns", "loop_latency_s", "latency_definition",
               "late_commands",
               "missing_commands", "duplicate_commands", "out_of_order_commands", "frames_per_s", "bits_per_s",
               "bus_load_pct", "bitrate_bit_s", "bitrate_assumed", "frames_logged", "frame_log_stalls", "frame_checks",
               "bad_commands", "controller_account"}


def test_realtime_applies_what_came_as_the_protocol_says(namespace, tmp_path):
    """``hil run`` in realtime with its controller process: every period applies the answer to the tick
    before if it had come, else the newest one before it, exactly as the frame log shows them; the drive's
    state follows from what was applied."""
    settings = {"scenario.watchdog_periods": NO_WATCHDOG}
    scenario = load_scenario("espina_table2_1khz", settings)
    out = tmp_path / "realtime"
    result = run_hil("run", "espina_table2_1khz", *set_args(settings), "--strategy", "conditioned", "--mode",
                     "realtime", "--no-rrd", "-i", "udp_multicast", "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "realtime" and report["controller"] == "process"
    outcome, trace, run = check_run(out, "conditioned", scenario, SPEED_LOOP)
    assert outcome["complete"] and outcome["fault"] is None
    assert set(outcome["timing"]) - {"cpus", "busy_poll"} == TIMING_KEYS
    assert outcome["timing"]["periods"] == 300
    # the controller process's own account, written as it left on the bench's STOP: no frame it could not
    # trust, no watchdog trip, and at most the run's 300 + 1 feedback frames answered (the warm-up's, before
    # the second START, are not counted; a datagram lost on the way would be missing)
    account = outcome["timing"]["controller_account"]
    assert account["bad_frames"] == {} and account["feedback_timeouts"] == 0
    assert account["first_feedback_timeout_s"] is None and 0 < account["answered"] <= 301
    assert outcome["files"]["controller_account"] == "controller_conditioned.account.json"
    if len(os.sched_getaffinity(0)) > 1:  # the plant's loop gets a CPU of its own
        assert set(outcome["timing"]["cpus"]["plant"]).isdisjoint(outcome["timing"]["cpus"]["controller"])
    assert run.first_answers  # the controller answered
    check_drive_replay(scenario, trace)


def test_a_slow_controller_is_reported_late(namespace, tmp_path):
    """Each answer held back two feedback frames: it always arrives after the tick it was due at, so every
    answer that came is late, and each period holds the newest answer the log shows had come."""
    settings = {"scenario.duration_s": 0.1, "scenario.watchdog_periods": NO_WATCHDOG}
    scenario = load_scenario("espina_table2_1khz", settings)
    out = tmp_path / "slow"
    result, report = run_against_hil_controller(
        out, "espina_table2_1khz", [*set_args(settings), "--strategy", "conditioned", "--answer-lag", "2"],
        ["run", "espina_table2_1khz", *set_args(settings), "--mode", "realtime", "--controller", "external",
         "--no-rrd", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    outcome, trace, run = check_run(out, "external", scenario, SPEED_LOOP)
    assert outcome["fault"] is None  # late is not silent: no watchdog trip
    # The answer to tick t is sent when feedback t + 2 arrives: heard during tick t + 2 at the earliest.
    assert all(a.heard_tick >= a.tick + 2 for a in run.answers)
    assert outcome["timing"]["late_commands"] == len(run.first_answers) > 0
    check_drive_replay(scenario, trace)


def test_a_silent_controller_trips_the_watchdog(namespace, tmp_path):
    """``hil plant`` (realtime, external controller) against a controller that falls silent after 50 answers:
    the watchdog latches CONTROLLER_TIMEOUT at the tick the frame log says (the first more than 10 periods
    after an answer was last heard), the drive gets zero torque from there on, and the plant says so on the
    bus at that tick."""
    settings = {"scenario.duration_s": 0.2, "scenario.watchdog_periods": 10}
    scenario = load_scenario("espina_table2_1khz", settings)
    out = tmp_path / "silent"
    result, report = run_against_hil_controller(
        out, "espina_table2_1khz", [*set_args(settings), "--strategy", "conditioned", "--silent-after", "50"],
        ["plant", "espina_table2_1khz", *set_args(settings), "--no-rrd", "--out", str(out)])
    assert result.returncode == 4, result.stderr  # the plant faulted
    assert "the plant faulted" in result.stderr
    assert report["mode"] == "realtime"
    outcome, trace, run = check_run(out, "external", scenario, SPEED_LOOP)
    assert outcome["complete"] is True
    assert outcome["fault"].startswith("controller timeout: no Command for 10 periods at t = ")
    assert sorted(a.tick for a in run.answers) == list(range(50))  # it answered 50 feedbacks, then nothing
    assert outcome["timing"]["missing_commands"] == 200 - 1 - 50
    fault_tick = round(outcome["fault_t_s"] / 1e-3)
    assert first_fault_status(out / "frames_external.blf") == ("CONTROLLER_TIMEOUT", fault_tick % 256)
    check_drive_replay(scenario, trace)
