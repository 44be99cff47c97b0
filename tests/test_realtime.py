"""Realtime mode: the plant on the wall clock against controllers in their own
processes over udp_multicast in a private network namespace.

Assertions are on what the bench recorded (which commands came, when they
were applied, what tripped), never on wall-clock thresholds.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from harness.bench import run_scenario
from harness.wire.bus import BusOptions
from harness.record.trace import read_trace_csv
from harness.kinds import load_scenario

from conftest import NETNS_RUN, last_heard_before, run_against_hil_controller, run_hil

pytestmark = pytest.mark.multiprocess

TIMING_KEYS = {"mode", "periods", "wall_s", "tick_lateness_s", "overruns", "loop_latency_s", "late_commands",
               "missing_commands", "duplicate_commands", "out_of_order_commands", "frames_per_s", "bits_per_s",
               "bus_load_pct", "bitrate_bit_s", "bitrate_assumed", "frames_logged", "frame_log_stalls", "frame_checks"}


def test_realtime_agrees_with_lockstep_at_1khz(namespace, tmp_path, scenario_variant):
    """Every answer that came in time is applied one period later, exactly as in lockstep; when all came in
    time the trace and the scores are lockstep's to the last digit. (How many come in time is the machine's
    business: on a loaded 2-core machine some do not, and benchmarks/realtime_vs_lockstep.py measures it.)"""
    # This VM's own pauses reach 10 ms: a watchdog of 10 periods would trip on them, which is not
    # what this test is about (test_a_silent_controller_trips_the_watchdog is).
    path = scenario_variant("espina_table2_1khz", command_delay_periods="1\nwatchdog_periods = 200")
    scenario = load_scenario(path)
    lockstep = run_scenario(scenario, ["conditioned"], tmp_path / "lockstep", BusOptions(), "auto",
                            progress=lambda _: None)["results"]["conditioned"]
    out = tmp_path / "realtime"
    result = run_hil("run", str(path), "--strategy", "conditioned", "--mode", "realtime", "--no-rrd",
                     "-i", "udp_multicast", "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    realtime = report["results"]["conditioned"]
    assert report["mode"] == "realtime" and realtime["complete"] and realtime["fault"] is None
    assert set(realtime["timing"]) - {"cpus", "busy_poll"} == TIMING_KEYS
    assert realtime["timing"]["periods"] == 300
    if len(os.sched_getaffinity(0)) > 1:  # the plant's loop gets a CPU of its own
        assert set(realtime["timing"]["cpus"]["plant"]).isdisjoint(realtime["timing"]["cpus"]["controller"])
    # Every command that came in time was applied one period later, exactly as in lockstep.
    trace = read_trace_csv(out / "trace_conditioned.csv")
    on_time = ~np.isnan(trace["torque_command_nm"][:-2])
    applied = trace["torque_applied_nm"][1:-1]
    late = realtime["timing"]["late_commands"] + realtime["timing"]["missing_commands"]
    assert np.count_nonzero(applied[on_time] != trace["torque_command_nm"][:-2][on_time]) <= late
    if late == 0:
        reference = read_trace_csv(tmp_path / "lockstep" / "trace_conditioned.csv")
        for column in ("speed_rad_s", "torque_applied_nm", "integrator_nm"):
            np.testing.assert_array_equal(trace[column], reference[column])
        assert realtime["overshoot"] == lockstep["overshoot"]
        assert realtime["rise_time_s"] == lockstep["rise_time_s"]


def test_a_slow_controller_is_reported_late(namespace, tmp_path, scenario_variant):
    """Each answer held back two feedback frames: it always arrives after the tick it was due at,
    and the plant applies the newest answer it has, two or three periods old."""
    path = scenario_variant("espina_table2_1khz", duration_s="0.1",
                            command_delay_periods="1\nwatchdog_periods = 200")  # see the agreement test
    out = tmp_path / "slow"
    result, report = run_against_hil_controller(
        out, path, ["--strategy", "conditioned", "--answer-lag", "2"],
        ["run", str(path), "--mode", "realtime", "--controller", "external", "--no-rrd", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    outcome = report["results"]["external"]
    timing = outcome["timing"]
    due = 100 - 1  # commands answering ticks 0..98 are applied at ticks 1..99
    assert outcome["fault"] is None  # late is not silent: no watchdog trip
    trace = read_trace_csv(out / "trace_external.csv")
    commands, applied = trace["torque_command_nm"], trace["torque_applied_nm"]
    # Every answer that came was late; the only ones missing are the last, still on their way at the end.
    answered = ~np.isnan(commands[:due])
    assert timing["late_commands"] == answered.sum() and timing["missing_commands"] == due - answered.sum()
    assert answered[:50].all() and (np.diff(answered.astype(int)) <= 0).all()
    for k in range(3, 98):
        # an answer that came (the newest held), never one fresher than the lag allows: the
        # answer to tick k-1 is sent only when feedback k+1 arrives
        assert applied[k] in commands[: k - 1] or (applied[: k + 1] == 0).all()  # or nothing has come yet
    assert outcome["peak_value"] > 90  # the motor still follows, a few periods behind


def test_a_silent_controller_trips_the_watchdog(namespace, tmp_path, scenario_variant):
    """``hil plant`` (realtime, external controller) against a controller that falls silent after 50 answers."""
    path = scenario_variant("espina_table2_1khz", duration_s="0.2", command_delay_periods="1\nwatchdog_periods = 10")
    out = tmp_path / "silent"
    result, report = run_against_hil_controller(out, path, ["--strategy", "conditioned", "--silent-after", "50"],
                                                ["plant", str(path), "--no-rrd", "--out", str(out)])
    assert result.returncode == 4, result.stderr  # the plant faulted
    assert "the plant faulted" in result.stderr
    outcome = report["results"]["external"]
    assert report["mode"] == "realtime" and outcome["complete"] is True
    assert outcome["fault"].startswith("controller timeout: no Command for 10 periods at t = ")
    trace = read_trace_csv(out / "trace_external.csv")
    commands = trace["torque_command_nm"]
    assert np.isnan(commands[50:]).all() and not np.isnan(commands[:50]).any()  # it answered 50 feedbacks
    fault_tick = round(outcome["fault_t_s"] / 1e-3)
    last_heard = last_heard_before(out / "timing_external.csv", fault_tick)
    # the first tick more than 10 periods after the last Command (+-1: the estimate of when the bench saw it)
    assert fault_tick - last_heard in (10, 11, 12)
    assert (trace["torque_applied_nm"][fault_tick:-1] == 0).all()
    assert outcome["timing"]["missing_commands"] == 200 - 1 - 50
