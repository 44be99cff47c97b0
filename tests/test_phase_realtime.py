"""The phase-current loop in realtime (Ghoshal & John's Fig. 13 at 1 kHz): the same clock as the speed
loop's, so the same guarantees. Assertions are on what the bench recorded (which answers came, when
they were applied, what tripped), never on wall-clock thresholds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.bench import run_scenario
from harness.kinds import load_scenario
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions

from conftest import NETNS_RUN, last_heard_before, run_against_hil_controller, run_hil

SCENARIO = "ghoshal_fig13_realtime_1khz"
STRATEGY = "pr_method2_fixed"
PHASES = "abc"


def quiet(_line: str) -> None:
    pass


def commands_and_applied(trace: dict) -> tuple[np.ndarray, np.ndarray]:
    """(ticks x 3) the controller's answers and the voltages the load was given, per phase."""
    return (np.column_stack([trace[f"v{p}_command_v"] for p in PHASES]),
            np.column_stack([trace[f"v{p}_applied_v"] for p in PHASES]))


def assert_applied_one_period_later(trace: dict, timing: dict) -> None:
    """Each period applies the answer to the tick before (clipped to the bus, as lockstep does), except the
    periods whose answer was late or missing, which hold the newest earlier answer."""
    commands, applied = commands_and_applied(trace)
    limit_v = 300.0  # the load's phase voltage limit, Vdc / 2 (ghoshal_rl_load)
    on_time = ~np.isnan(commands[:-2]).any(axis=1)
    expected = np.clip(commands[:-2], -limit_v, limit_v)
    mismatched = ~(applied[1:-1] == expected).all(axis=1) & on_time
    assert np.count_nonzero(mismatched) <= timing["late_commands"] + timing["missing_commands"]


@pytest.mark.bus
def test_realtime_in_process_applies_what_came_in_time(tmp_path, scenario_variant):
    path = scenario_variant(SCENARIO, duration_s="0.05")
    report = run_scenario(load_scenario(path), [STRATEGY], tmp_path, BusOptions(), "auto", mode="realtime",
                          progress=quiet)
    result = report["results"][STRATEGY]
    assert report["mode"] == "realtime" and report["controller"] == "thread" and result["complete"]
    assert result["timing"]["periods"] == 50 and result["timing"]["tick_lateness_s"]["p50"] is not None
    trace = read_trace_csv(tmp_path / f"trace_{STRATEGY}.csv")
    assert (trace["va_applied_v"][0], trace["vb_applied_v"][0], trace["vc_applied_v"][0]) == (0.0, 0.0, 0.0)
    assert_applied_one_period_later(trace, result["timing"])
    assert (tmp_path / f"timing_{STRATEGY}.csv").is_file()


@pytest.mark.multiprocess
def test_realtime_across_processes_agrees_with_lockstep(namespace, tmp_path):
    """A controller process on udp_multicast, the plant on the wall clock: every answer that came in time
    is applied one period later, exactly as in lockstep; when every answer came in time, the two traces
    and the scores are identical."""
    lockstep = run_scenario(load_scenario(SCENARIO), [STRATEGY], tmp_path / "lockstep", BusOptions(), "auto",
                            progress=quiet)
    out = tmp_path / "realtime"
    result = run_hil("run", SCENARIO, "--strategy", STRATEGY, "--mode", "realtime", "--no-rrd",
                     "-i", "udp_multicast", "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    realtime = report["results"][STRATEGY]
    assert report["mode"] == "realtime" and report["controller"] == "process"
    assert realtime["complete"] and realtime["fault"] is None and realtime["timing"]["periods"] == 400
    trace = read_trace_csv(out / f"trace_{STRATEGY}.csv")
    assert_applied_one_period_later(trace, realtime["timing"])
    if realtime["timing"]["late_commands"] == realtime["timing"]["missing_commands"] == 0:
        reference = read_trace_csv(tmp_path / "lockstep" / f"trace_{STRATEGY}.csv")
        for column in ("ia_a", "va_applied_v", "ya_v"):
            np.testing.assert_array_equal(trace[column], reference[column])
        assert realtime["amplitude_error_pct"] == lockstep["results"][STRATEGY]["amplitude_error_pct"]


@pytest.mark.multiprocess
def test_a_silent_phase_controller_trips_the_watchdog(namespace, tmp_path, scenario_variant):
    """``hil plant`` (realtime, external controller) against a phase controller that falls silent after 50
    answers: the plant latches CONTROLLER_TIMEOUT and applies zero volts from then on."""
    path = scenario_variant(SCENARIO, duration_s="0.2", watchdog_periods="10")
    out = tmp_path / "silent"
    result, report = run_against_hil_controller(out, path, ["--strategy", STRATEGY, "--silent-after", "50"],
                                                ["plant", str(path), "--no-rrd", "--out", str(out)])
    assert result.returncode == 4, result.stderr  # the plant faulted
    outcome = report["results"]["external"]
    assert report["mode"] == "realtime" and outcome["complete"] is True
    assert outcome["fault"].startswith("controller timeout: no PhaseVoltageCommand for 10 periods at t = ")
    assert outcome["fault"].endswith("zero volts from then on")
    trace = read_trace_csv(out / "trace_external.csv")
    commands, applied = commands_and_applied(trace)
    assert not np.isnan(commands[:50]).any() and np.isnan(commands[50:]).all()  # it answered 50 feedbacks
    fault_tick = round(outcome["fault_t_s"] / 1e-3)
    last_heard = last_heard_before(out / "timing_external.csv", fault_tick)
    # the first tick more than 10 periods after the last answer (+-1: the estimate of when the bench saw it)
    assert fault_tick - last_heard in (10, 11, 12)
    assert (applied[fault_tick:-1] == 0).all()
    assert outcome["timing"]["missing_commands"] == 200 - 1 - 50
