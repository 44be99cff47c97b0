"""The realtime runner's command accounting, driven frame by frame (pure logic, no clock)."""

from __future__ import annotations

import math

import pytest

from harness.bus import BusOptions, open_bus
from harness.codec import BenchCodec
from harness.errors import ControllerError, ScenarioError
from harness.realtime import RealtimeRunner
from harness.recorder import FrameLog, Trace
from harness.scenario import load_scenario


@pytest.fixture
def runner(tmp_path, scenario_variant):
    scenario = load_scenario(scenario_variant("espina_table2_1khz", duration_s="1.0"))
    codec = BenchCodec()
    bus = open_bus(BusOptions(interface="virtual", channel="accounting"))
    log = FrameLog(tmp_path / "frames.blf")
    yield RealtimeRunner(scenario, bus, codec, log, Trace(scenario.periods + 1))
    log.close()
    bus.shutdown()


def answer(runner: RealtimeRunner, tick: int, torque_nm: float, *, sent_at_tick: int, decided: int) -> None:
    """The Command echoing ``tick``'s counter arrives while tick ``sent_at_tick`` is the newest feedback."""
    runner.tick = sent_at_tick
    runner._decided = decided
    runner.feedback_sent_s[tick] = 0.0
    command = {"TorqueRef": torque_nm, "ControllerState": runner.controller_running, "CounterEcho": tick & 0xFF}
    runner._on_command(1e-3, command)


def test_on_time_late_duplicate_and_out_of_order(runner):
    commands = runner.trace.columns["torque_command_nm"]
    answer(runner, 0, 0.1, sent_at_tick=0, decided=-1)   # before tick 1 decides: on time
    answer(runner, 2, 0.3, sent_at_tick=2, decided=1)    # on time
    answer(runner, 1, 0.2, sent_at_tick=2, decided=2)    # tick 2 already decided without it: late, out of order
    answer(runner, 2, 0.9, sent_at_tick=3, decided=2)    # a second answer to tick 2: duplicate, ignored
    timing = runner.timing
    assert (timing.late_commands, timing.out_of_order_commands, timing.duplicate_commands) == (1, 1, 1)
    assert list(commands[:3]) == [0.1, 0.2, 0.3]
    assert timing.latency_s[2] == pytest.approx(1e-3)


def test_counters_wrap_at_256_to_the_newest_tick(runner):
    commands = runner.trace.columns["torque_command_nm"]
    answer(runner, 300, 0.5, sent_at_tick=301, decided=300)   # counter 300 & 0xFF = 44
    assert commands[300] == 0.5 and math.isnan(commands[44])
    answer(runner, 299, 0.4, sent_at_tick=301, decided=300)   # late: tick 300 decided already
    assert commands[299] == 0.4 and runner.timing.late_commands == 1


def test_an_answer_in_another_state_is_an_error(runner):
    runner.tick = 5
    with pytest.raises(ControllerError, match="answered tick 5 in state 0 instead of RUNNING"):
        runner._on_command(0.0, {"TorqueRef": 0.0, "ControllerState": 0, "CounterEcho": 5})


def test_realtime_refuses_zero_command_delay(tmp_path, scenario_variant):
    scenario = load_scenario(scenario_variant("espina_table2_1khz", command_delay_periods="0"))
    codec = BenchCodec()
    bus = open_bus(BusOptions(interface="virtual", channel="no-delay"))
    log = FrameLog(tmp_path / "frames.blf")
    try:
        with pytest.raises(ScenarioError, match="command_delay_periods: realtime needs >= 1"):
            RealtimeRunner(scenario, bus, codec, log, Trace(scenario.periods + 1)).run()
    finally:
        log.close()
        bus.shutdown()
