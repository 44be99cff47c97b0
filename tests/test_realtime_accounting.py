"""The realtime clock's command accounting, driven frame by frame (pure logic, no clock), for both kinds."""

from __future__ import annotations

import math

import pytest

from harness import resources
from harness.errors import ControllerError, ScenarioError
from harness.kinds import kind_of, load_scenario
from harness.loop.realtime import RealtimeClock
from harness.record.frame_log import FrameLog
from harness.record.trace import Trace
from harness.wire.bus import BusOptions, open_bus
from harness.wire.codec import Codec


def make_clock(scenario, tmp_path, channel: str):
    """A realtime clock over the scenario's kind's side, on a virtual bus nobody answers; and its cleanup."""
    kind = kind_of(scenario)
    bus = open_bus(BusOptions(interface="virtual", channel=channel))
    log = FrameLog(tmp_path / f"{channel}.blf")
    side = kind.make_side(scenario, bus, Codec(resources.dbc_path()), log, Trace(scenario.periods + 1, kind.columns))

    def close() -> None:
        log.close()
        bus.shutdown()

    return RealtimeClock(side), close


@pytest.fixture
def clock(tmp_path):
    clock, close = make_clock(load_scenario("espina_table2_1khz", {"scenario.duration_s": 1.0}), tmp_path,
                              "accounting")
    yield clock
    close()


def answer(clock: RealtimeClock, tick: int, values: dict, *, sent_at_tick: int, decided: int) -> None:
    """The answer echoing ``tick``'s counter arrives while tick ``sent_at_tick`` is the newest feedback."""
    side = clock.side
    side.tick = sent_at_tick
    clock._decided = decided
    side._sent_s[tick % side.counter_modulus] = 0.0
    clock._on_answer(1e-3, {**values, "ControllerState": side.controller_running, "CounterEcho": tick & 0xFF})


def torque(torque_nm: float) -> dict:
    return {"TorqueRef": torque_nm}


def test_on_time_late_duplicate_and_out_of_order(clock):
    commands = clock.side.trace.columns["torque_command_nm"]
    answer(clock, 0, torque(0.1), sent_at_tick=0, decided=-1)   # before tick 1 decides: on time
    answer(clock, 2, torque(0.3), sent_at_tick=2, decided=1)    # on time
    answer(clock, 1, torque(0.2), sent_at_tick=2, decided=2)    # tick 2 already decided without it: late, out of order
    answer(clock, 2, torque(0.3), sent_at_tick=3, decided=2)    # tick 2's answer again: duplicate, ignored
    answer(clock, 2, torque(0.9), sent_at_tick=3, decided=2)    # another command for tick 2: a second node's
    timing = clock.side.timing
    assert (timing.late_commands, timing.out_of_order_commands, timing.duplicate_commands) == (1, 1, 1)
    assert clock.side.checks.bad == {"conflicting": 1}
    assert list(commands[:3]) == [0.1, 0.2, 0.3]
    assert timing.latency_s[2] == pytest.approx(1e-3)


def test_counters_wrap_at_256_to_the_newest_tick(clock):
    commands = clock.side.trace.columns["torque_command_nm"]
    answer(clock, 300, torque(0.5), sent_at_tick=301, decided=300)   # counter 300 & 0xFF = 44
    assert commands[300] == 0.5 and math.isnan(commands[44])
    answer(clock, 299, torque(0.4), sent_at_tick=301, decided=300)   # late: tick 300 decided already
    assert commands[299] == 0.4 and clock.side.timing.late_commands == 1


def test_missing_commands_are_the_due_ticks_never_answered(clock):
    """Ticks 0..9 run; with one period of delay the answers to ticks 0..7 were due (8 is applied at 9, the
    last tick, which applies nothing). Answered: 0, 2, 3 and 8 (not due)."""
    for tick in (0, 2, 3, 8):
        answer(clock, tick, torque(0.1), sent_at_tick=tick, decided=tick - 1)
    clock.side.trace.length = 10
    assert clock.missing_commands() == 8 - 3


def test_an_answer_in_another_state_is_an_error(clock):
    clock.side.tick = 5
    with pytest.raises(ControllerError, match="answered tick 5 in state 0 instead of RUNNING"):
        clock._on_answer(0.0, {"TorqueRef": 0.0, "ControllerState": 0, "CounterEcho": 5})


def test_the_phase_current_side_files_its_answers_the_same_way(tmp_path):
    """The same accounting, for the phase-current kind: three phase voltages per answer."""
    scenario = load_scenario("ghoshal_fig13_current_tracking", {"scenario.duration_s": 0.1})
    clock, close = make_clock(scenario, tmp_path, "phase-accounting")
    try:
        answer(clock, 0, {"Va": 10.0, "Vb": -5.0, "Vc": -5.0}, sent_at_tick=0, decided=-1)
        answer(clock, 1, {"Va": 11.0, "Vb": -6.0, "Vc": -5.0}, sent_at_tick=2, decided=2)   # late
        answer(clock, 1, {"Va": 11.0, "Vb": -6.0, "Vc": -5.0}, sent_at_tick=2, decided=2)   # duplicate
        answer(clock, 1, {"Va": 99.0, "Vb": 0.0, "Vc": 0.0}, sent_at_tick=2, decided=2)     # conflicting
        columns = clock.side.trace.columns
        assert [columns[f"v{p}_command_v"][1] for p in "abc"] == [11.0, -6.0, -5.0]
        assert clock.side.answer_command[1] == (11.0, -6.0, -5.0)
        assert clock.side.checks.bad == {"conflicting": 1}
        timing = clock.side.timing
        assert (timing.late_commands, timing.duplicate_commands) == (1, 1)
    finally:
        close()


def test_realtime_refuses_zero_command_delay(tmp_path):
    scenario = load_scenario("espina_table2_1khz", {"scenario.command_delay_periods": 0})
    clock, close = make_clock(scenario, tmp_path, "no-delay")
    try:
        with pytest.raises(ScenarioError, match="command_delay_periods: realtime needs >= 1"):
            clock.run()
    finally:
        close()
