"""The phase-current loop in realtime (Ghoshal & John's Fig. 13 at 1 kHz): the same clock as the speed
loop's, so the same guarantees, checked the same way against the run's own record
(tests/realtime_record.py): the answers as the frame log shows them, the phase voltages applied over every
period as the protocol says, the load's currents as a replay of what was applied, a fault at the tick the
record puts it. What timing the run had is printed, never asserted."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.bench import run_scenario
from harness.kinds import load_scenario
from harness.wire.bus import BusOptions
from plant.rl_load import RlInverterLoad

from conftest import NETNS_RUN, run_against_hil_controller, run_hil, set_args
from realtime_record import NO_WATCHDOG, PHASE_CURRENT, check_run

SCENARIO = "ghoshal_fig13_realtime_1khz"
STRATEGY = "pr_method2_fixed"
CURRENT_COLUMNS = ("ia_a", "ib_a", "ic_a")


def quiet(_line: str) -> None:
    pass


def clipped_to_the_bus(scenario):
    """What the load applies of a command (plant/rl_load.py): each phase clipped to +-Vdc / 2."""
    limit_v = scenario.load.phase_voltage_limit_v
    return lambda values: tuple(min(max(v, -limit_v), limit_v) for v in values)


def check_load_replay(scenario, trace: dict[str, np.ndarray]) -> None:
    """The RL load (plant/rl_load.py) stepped directly, one control period at a time, with the voltages the
    trace applied, gives the trace's currents at every tick. The same model with the same step on the same
    inputs gives the same floats, so the tolerance is zero, whatever the timing was."""
    load = RlInverterLoad(scenario.load, scenario.control_period_s)
    applied = np.column_stack([trace[f"v{p}_applied_v"] for p in "abc"])
    replay = np.empty((len(trace["t_s"]), 3))
    for k in range(len(trace["t_s"])):
        if k:
            load.step(tuple(applied[k - 1]))
        replay[k] = load.currents_a
    np.testing.assert_array_equal(np.column_stack([trace[c] for c in CURRENT_COLUMNS]), replay)


@pytest.mark.bus
def test_realtime_in_process_applies_what_came_as_the_protocol_says(tmp_path):
    """The reference controller in a thread on python-can's virtual bus."""
    scenario = load_scenario(SCENARIO, {"scenario.duration_s": 0.05, "scenario.watchdog_periods": NO_WATCHDOG})
    report = run_scenario(scenario, [STRATEGY], tmp_path, BusOptions(), "auto", mode="realtime", progress=quiet)
    assert report["mode"] == "realtime" and report["controller"] == "thread"
    outcome, trace, run = check_run(tmp_path, STRATEGY, scenario, PHASE_CURRENT, clipped_to_the_bus(scenario))
    assert outcome["complete"] and outcome["fault"] is None and outcome["timing"]["periods"] == 50
    assert run.first_answers  # the controller answered
    check_load_replay(scenario, trace)
    assert (tmp_path / f"timing_{STRATEGY}.csv").is_file()


@pytest.mark.multiprocess
def test_realtime_across_processes_applies_what_came_as_the_protocol_says(namespace, tmp_path):
    """A controller process on udp_multicast, the plant on the wall clock."""
    settings = {"scenario.watchdog_periods": NO_WATCHDOG}
    scenario = load_scenario(SCENARIO, settings)
    out = tmp_path / "realtime"
    result = run_hil("run", SCENARIO, *set_args(settings), "--strategy", STRATEGY, "--mode", "realtime", "--no-rrd",
                     "-i", "udp_multicast", "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "realtime" and report["controller"] == "process"
    outcome, trace, run = check_run(out, STRATEGY, scenario, PHASE_CURRENT, clipped_to_the_bus(scenario))
    assert outcome["complete"] and outcome["fault"] is None and outcome["timing"]["periods"] == 400
    assert run.first_answers
    check_load_replay(scenario, trace)


@pytest.mark.multiprocess
def test_a_silent_phase_controller_trips_the_watchdog(namespace, tmp_path):
    """``hil plant`` (realtime, external controller) against a phase controller that falls silent after 50
    answers: the plant latches CONTROLLER_TIMEOUT at the tick the frame log says and applies zero volts
    from then on."""
    settings = {"scenario.duration_s": 0.2, "scenario.watchdog_periods": 10}
    scenario = load_scenario(SCENARIO, settings)
    out = tmp_path / "silent"
    result, report = run_against_hil_controller(
        out, SCENARIO, [*set_args(settings), "--strategy", STRATEGY, "--silent-after", "50"],
        ["plant", SCENARIO, *set_args(settings), "--no-rrd", "--out", str(out)])
    assert result.returncode == 4, result.stderr  # the plant faulted
    assert report["mode"] == "realtime"
    outcome, trace, run = check_run(out, "external", scenario, PHASE_CURRENT, clipped_to_the_bus(scenario))
    assert outcome["complete"] is True
    assert outcome["fault"].startswith("controller timeout: no PhaseVoltageCommand for 10 periods at t = ")
    assert outcome["fault"].endswith("zero volts from then on")
    assert sorted(a.tick for a in run.answers) == list(range(50))  # it answered 50 feedbacks, then nothing
    assert outcome["timing"]["missing_commands"] == 200 - 1 - 50
    check_load_replay(scenario, trace)
