"""The controller-side feedback watchdog (issue 11, item 4): feedback stops, the controller latches FAULT
and its output goes to zero; the bench latches CONTROLLER_FAULT and runs to its end. Real frames through
python-can's virtual bus and the codec (the DBC through cantools); the watchdog's clock is a fake one the
test moves (pure logic), except in one real-time test with generous margins."""

from __future__ import annotations

import json
import os
import threading

import can
import cantools
import numpy as np
import pytest

from conftest import ROOT, SCENARIOS, first_fault_status, run_hil
from test_frame_checks import run_against
from harness import resources
from harness.errors import ControllerError
from harness.kinds import kind_of, load_scenario
from harness.kinds.speed_loop.node import SpeedControllerNode
from harness.launch import ProcessController, make_node, open_node_bus
from harness.loop.realtime import WARM_UP_PERIODS
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions, open_bus
from harness.wire.codec import Codec

pytestmark = pytest.mark.bus

CODEC = Codec(resources.dbc_path())
DBC = cantools.database.load_file(str(ROOT / "dbc" / "hil_bench.dbc"))
TIMEOUT_S = 0.5
#: (scenario, strategy, the feedback frame's signals, the answer's output signals) of each kind
KINDS = {
    "speed_loop": ("espina_table2_no_load", "conditioned", {"Speed": 3.0, "Iq": 0.0, "Id": 0.0}, ("TorqueRef",)),
    "phase_current": ("ghoshal_fig13_current_tracking", "pr_method2_float", {"Ia": 1.0, "Ib": -0.5, "Ic": -0.5},
                      ("Va", "Vb", "Vc")),
}


def quiet(_line: str) -> None:
    pass


class FakeClock:
    """A monotonic clock that moves only when the test says."""

    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


class Bench:
    """The bench's end of a virtual channel, speaking a kind's frames through the codec."""

    def __init__(self, scenario, channel: str) -> None:
        self.roles = kind_of(scenario).frames
        self.period_us = scenario.control_period_us
        self.bus = open_bus(BusOptions(interface="virtual", channel=channel))
        self.sequence = 0

    def control(self, command: str) -> None:
        frame = CODEC.frame(self.roles.control)
        self.bus.send(frame.encode({"BenchCommand": frame.choice("BenchCommand", command),
                                    "ControlPeriod": self.period_us, "Sequence": self.sequence}))
        self.sequence += 1

    def reference(self, values: dict[str, float]) -> None:
        self.bus.send(CODEC.frame(self.roles.reference).encode({**values, "Sequence": self.sequence}))
        self.sequence += 1

    def feedback(self, signals: dict[str, float], counter: int) -> None:
        self.bus.send(CODEC.frame(self.roles.feedback).encode({**signals, "Counter": counter}))

    def answers(self) -> list[dict]:
        """The answer frames waiting, their CRC checked by the codec and their raw values decoded by cantools
        straight from the DBC (without the CRC); telemetry skipped."""
        return [answer for msg in iter(lambda: self.bus.recv(timeout=0), None)
                if (answer := answer_of(self.roles.answer, msg)) is not None]


def answer_of(name: str, msg: can.Message) -> dict | None:
    """An answer frame's signals (None for another frame), its CRC checked."""
    message = DBC.get_message_by_name(name)
    if msg.arbitration_id != message.frame_id:
        return None
    CODEC.frame(name).accept(msg)  # CrcError if its CRC is not its payload's
    signals = message.decode(msg.data, decode_choices=False)
    del signals["Crc"]
    return signals


def started(kind: str, channel: str, **options):
    """A node of ``kind`` (its scenario's, through launch.make_node) and a bench, the node RUNNING."""
    name, strategy, _, _ = KINDS[kind]
    scenario = load_scenario(name)
    node = make_node(open_node_bus(BusOptions(interface="virtual", channel=channel), CODEC, scenario), CODEC,
                     scenario, strategy, **options)
    bench = Bench(scenario, channel)
    return scenario, node, bench


def state(bench: Bench, name: str) -> int:
    return CODEC.frame(bench.roles.answer).choice(bench.roles.state, name)


@pytest.mark.parametrize("kind", list(KINDS))
def test_feedback_stops_the_node_latches_fault_with_zero_output_until_start(kind, caplog):
    """Each kind's node (the shared NodeBase mechanism) on a fake clock: feedback every period is answered
    RUNNING; TIMEOUT_S without feedback is still fine, a microsecond more latches FAULT with one zero answer
    echoing the last counter; later feedback gets zero in FAULT; START runs again as a fresh node would
    (its answers the same bytes as a twin's that never timed out); RESET clears it too."""
    _, _, signals, outputs = KINDS[kind]
    clock = FakeClock()
    scenario, node, bench = started(kind, f"wd-{kind}", feedback_timeout_s=TIMEOUT_S, clock=clock)
    _, twin, twin_bench = started(kind, f"wd-{kind}-twin", feedback_timeout_s=None)
    running, fault, idle = state(bench, "RUNNING"), state(bench, "FAULT"), state(bench, "IDLE")
    period_s = scenario.control_period_s
    try:
        def both(step) -> tuple[list[dict], list[dict]]:
            for b, n in ((bench, node), (twin_bench, twin)):
                step(b)
                n.pump(n.bus.queue.qsize)
            return bench.answers(), twin_bench.answers()

        both(lambda b: b.control("START"))
        for counter in range(5):
            clock.now_s += period_s
            mine, theirs = both(lambda b: b.feedback(signals, counter))
            assert mine == theirs and mine[0]["ControllerState"] == running
        assert any(mine[0][s] != 0 for s in outputs)  # a real output, so that zero below means something

        clock.now_s += TIMEOUT_S
        node.pump(node.bus.queue.qsize)
        assert bench.answers() == [] and node.state == running  # not more than the timeout yet
        clock.now_s += 1e-6
        node.pump(node.bus.queue.qsize)
        [report] = bench.answers()
        assert report == {**{s: 0 for s in outputs}, "ControllerState": fault, "CounterEcho": 4}
        node.pump(node.bus.queue.qsize)
        clock.now_s += 10.0
        node.pump(node.bus.queue.qsize)
        assert bench.answers() == []  # one report only: latched
        assert sum("feedback watchdog" in r.getMessage() for r in caplog.records if r.name == "harness.loop.node") == 1
        account = node.account()
        assert account["feedback_timeouts"] == 1
        assert account["first_feedback_timeout_s"] == pytest.approx(5 * period_s + TIMEOUT_S + 1e-6, abs=1e-9)

        for counter in (5, 6):
            bench.feedback(signals, counter)
            node.pump(node.bus.queue.qsize)
            [answer] = bench.answers()  # no telemetry in FAULT
            assert answer["ControllerState"] == fault and answer["CounterEcho"] == counter
            assert all(answer[s] == 0 for s in outputs)

        mine, theirs = both(lambda b: b.control("START"))
        assert [a["ControllerState"] for a in mine] == [running]
        for counter in range(3):
            clock.now_s += period_s
            bench.feedback(signals, counter)
            twin_bench.feedback(signals, counter)
            node.pump(node.bus.queue.qsize)
            twin.pump(twin.bus.queue.qsize)
            sent = [bytes(m.data) for m in iter(lambda: bench.bus.recv(timeout=0), None)]
            assert sent == [bytes(m.data) for m in iter(lambda: twin_bench.bus.recv(timeout=0), None)]

        clock.now_s += 2 * TIMEOUT_S
        node.pump(node.bus.queue.qsize)
        assert bench.answers()[0]["ControllerState"] == fault
        bench.control("RESET")
        node.pump(node.bus.queue.qsize)
        assert [a["ControllerState"] for a in bench.answers()] == [idle]
        clock.now_s += 2 * TIMEOUT_S
        node.pump(node.bus.queue.qsize)
        assert bench.answers() == []  # no watchdog when not RUNNING
        assert node.account()["feedback_timeouts"] == 2
    finally:
        for b, n in ((bench, node), (twin_bench, twin)):
            n.bus.shutdown()
            b.bus.shutdown()


def test_no_feedback_at_all_after_start_latches_fault_without_a_report(caplog):
    """The clock starts at START: no feedback for the timeout after it latches FAULT, with nothing to echo
    (no answer); the first feedback then gets zero torque in FAULT."""
    clock = FakeClock()
    _, node, bench = started("speed_loop", "wd-silent", feedback_timeout_s=TIMEOUT_S, clock=clock)
    try:
        bench.control("START")
        node.pump(node.bus.queue.qsize)
        bench.answers()
        clock.now_s += TIMEOUT_S + 1e-6
        node.pump(node.bus.queue.qsize)
        assert bench.answers() == [] and node.feedback_timeouts == 1
        assert "none since START" in caplog.text
        bench.feedback(KINDS["speed_loop"][2], 0)
        node.pump(node.bus.queue.qsize)
        assert bench.answers() == [{"TorqueRef": 0, "ControllerState": state(bench, "FAULT"), "CounterEcho": 0}]
    finally:
        node.bus.shutdown()
        bench.bus.shutdown()


def test_the_watchdog_trips_on_the_real_clock_in_serve():
    """A node served in a thread on time.monotonic, watchdog 2 s (a busy machine's thread stalls reach tenths of
    a second; a stall past it before the first feedback is handled would trip with nothing to echo): all its
    frames are queued before it
    runs; it answers them, then no more come and it reports FAULT on its own (waited for up to 30 s). The
    report echoes the last counter it answered RUNNING, and all it answers after is zero in FAULT."""
    _, node, bench = started("speed_loop", "wd-real", feedback_timeout_s=2.0)
    running, fault = state(bench, "RUNNING"), state(bench, "FAULT")
    stop = threading.Event()
    thread = threading.Thread(target=node.serve, kwargs={"exit_on_stop": True, "stop": stop}, daemon=True)
    try:
        bench.control("START")
        for counter in range(5):
            bench.feedback(KINDS["speed_loop"][2], counter)
        thread.start()
        answers = []
        while not answers or answers[-1]["ControllerState"] != fault:
            msg = bench.bus.recv(timeout=30.0)
            assert msg is not None, f"no FAULT report within 30 s; answers: {answers}"
            if (answer := answer_of("Command", msg)) is not None:
                answers.append(answer)
        # the START's acknowledgement, feedback answered RUNNING up to some counter n (all 5 unless the node
        # stalled for 2 s in between), then the report echoing n again
        ack, *fed, report = answers
        assert ack["ControllerState"] == running
        assert [a["CounterEcho"] for a in fed] == list(range(len(fed))) and 1 <= len(fed) <= 5
        assert all(a["ControllerState"] == running for a in fed)
        assert report["ControllerState"] == fault and report["TorqueRef"] == 0
        assert report["CounterEcho"] == fed[-1]["CounterEcho"]
        bench.feedback(KINDS["speed_loop"][2], 9)
        later = None
        while later is None:
            msg = bench.bus.recv(timeout=30.0)
            assert msg is not None, "no answer to feedback 9 within 30 s"
            later = answer_of("Command", msg)
        assert later["ControllerState"] == fault and later["TorqueRef"] == 0
        bench.control("STOP")
        thread.join(timeout=30.0)
        assert not thread.is_alive()
        account = node.account()
        assert account["feedback_timeouts"] == 1 and account["first_feedback_timeout_s"] >= 2.0
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(timeout=30.0)
        node.bus.shutdown()
        bench.bus.shutdown()


TRIP_AT_COUNTER = 20


class WatchdogNode(SpeedControllerNode):
    """The reference controller on a fake clock that jumps past its feedback timeout once it has answered
    feedback 20 (after ``warm_up_feedbacks`` others): its watchdog then trips for real, deterministically
    (no machine is that slow otherwise)."""

    warm_up_feedbacks = 0

    def __init__(self, *args, **options) -> None:
        self.fake_clock = FakeClock()
        super().__init__(*args, feedback_timeout_s=TIMEOUT_S, clock=self.fake_clock, **options)
        self.jumped = False
        self.feedbacks = 0

    def handle(self, msg):
        command = super().handle(msg)
        if msg.arbitration_id == self._feedback_id:
            self.feedbacks += 1
            if (not self.jumped and self.feedbacks > self.warm_up_feedbacks
                    and self._last_counter == TRIP_AT_COUNTER):
                self.jumped = True
                self.fake_clock.now_s += 2 * TIMEOUT_S
        return command


class RealtimeWatchdogNode(WatchdogNode):
    """The same, tripping in the run, not in the realtime clock's warm-up (its 100 feedback frames)."""

    warm_up_feedbacks = WARM_UP_PERIODS


def test_the_bench_latches_controller_fault_and_runs_to_the_end(tmp_path):
    """A lockstep run against the node whose watchdog trips after feedback 20: its report (FAULT echoing
    20) latches CONTROLLER_FAULT at tick 20 and is not taken for a second node's answer; the run is
    complete; the trace is the clean run's up to what was applied before the fault was met ([21, 22) had
    answer 20's torque, command delay 1), zero torque after; PlantStatus says CONTROLLER_FAULT."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01})
    clean = run_against(SpeedControllerNode, scenario, tmp_path / "clean", "wd-bench-clean")["results"]["conditioned"]
    result = run_against(WatchdogNode, scenario, tmp_path / "fault", "wd-bench-fault")["results"]["conditioned"]
    assert clean["fault"] is None and clean["complete"]
    assert result["complete"], result
    assert result["fault"].startswith(f"the controller reported FAULT answering tick {TRIP_AT_COUNTER} (its "
                                      "feedback watchdog, or its own protection) at t = 0.0020 s (tick 20)")
    assert result["fault_t_s"] == pytest.approx(TRIP_AT_COUNTER * 1e-4)
    assert result["timing"]["frame_checks"]["bad_total"] == 0
    assert result["timing"]["duplicate_commands"] == 0
    assert result["timing"]["controller_account"] is None  # not the bench's controller
    clean_trace = read_trace_csv(tmp_path / "clean" / "trace_conditioned.csv")
    trace = read_trace_csv(tmp_path / "fault" / "trace_conditioned.csv")
    applied = trace["torque_applied_nm"]
    np.testing.assert_array_equal(applied[:TRIP_AT_COUNTER + 2], clean_trace["torque_applied_nm"][:TRIP_AT_COUNTER + 2])
    assert applied[TRIP_AT_COUNTER + 1] != 0
    assert (applied[TRIP_AT_COUNTER + 2:-1] == 0).all()
    assert (trace["torque_command_nm"][TRIP_AT_COUNTER + 1:] == 0).all()
    np.testing.assert_array_equal(trace["speed_rad_s"][:TRIP_AT_COUNTER + 3],
                                  clean_trace["speed_rad_s"][:TRIP_AT_COUNTER + 3])
    # met while the bench waited for answer 21: the status of tick 22 is the first to say so
    assert first_fault_status(tmp_path / "fault" / "frames_conditioned.blf") == ("CONTROLLER_FAULT", TRIP_AT_COUNTER + 2)


def test_realtime_latches_controller_fault_at_the_tick_the_report_echoes(tmp_path):
    """The same node in a realtime run (1 kHz; the plant's own watchdog off, so that a busy machine's late
    answers cannot trip CONTROLLER_TIMEOUT first): whenever its report comes, the fault is CONTROLLER_FAULT
    at tick 20 and the report is no bad frame; zero torque is applied from the tick whose PlantStatus first
    says FAULT (sent as that period is applied; not before tick 20) to the end."""
    scenario = load_scenario("espina_table2_1khz", {"scenario.duration_s": 0.1, "scenario.watchdog_periods": 100000})
    out = tmp_path / "realtime"
    result = run_against(RealtimeWatchdogNode, scenario, out, "wd-realtime", "realtime")
    run = result["results"]["conditioned"]
    assert run["complete"], run
    assert run["fault"].startswith(f"the controller reported FAULT answering tick {TRIP_AT_COUNTER} ")
    assert run["fault_t_s"] == pytest.approx(TRIP_AT_COUNTER * 1e-3)
    assert run["timing"]["frame_checks"]["bad_total"] == 0
    applied = read_trace_csv(out / "trace_conditioned.csv")["torque_applied_nm"][:-1]
    code, latched_tick = first_fault_status(out / "frames_conditioned.blf")  # 100 periods: the counter is the tick
    assert code == "CONTROLLER_FAULT" and TRIP_AT_COUNTER <= latched_tick < len(applied)
    assert (applied[latched_tick:] == 0).all()


def test_hil_exits_4_when_the_inline_controller_times_out(tmp_path):
    """``hil run`` with its own (inline) controller and ``controller_watchdog_s`` far below what sending
    one answer takes: the node trips at its first look at the clock (after START's acknowledgement, or
    after answering feedback 0), the bench latches CONTROLLER_FAULT at tick 0, applies zero torque all
    run, and hil exits 4; the report has the controller's own account."""
    out = tmp_path / "out"
    result = run_hil("run", "espina_table2_no_load", "--set", "scenario.duration_s=0.01", "--set",
                     "scenario.controller_watchdog_s=1e-9", "--strategy", "conditioned", "--out", str(out))
    assert result.returncode == 4, result.stderr
    run = json.loads((out / "report.json").read_text())["results"]["conditioned"]
    assert run["complete"] and run["fault"].startswith("the controller reported FAULT answering tick 0 ")
    trace = read_trace_csv(out / "trace_conditioned.csv")
    assert (trace["torque_applied_nm"][:-1] == 0).all()
    account = run["timing"]["controller_account"]
    assert account["feedback_timeouts"] == 1 and account["bad_frames"] == {} and account["skipped"] == 0
    assert account["answered"] - 101 in (0, 1)  # every feedback, and the report if it had a counter to echo


def test_scenario_key_defaults_to_the_answer_timeout():
    assert load_scenario("espina_table2_no_load").controller_watchdog_s == 5.0
    assert load_scenario("espina_table2_no_load", {"scenario.answer_timeout_s": 7}).controller_watchdog_s == 7.0
    scenario = load_scenario("espina_table2_no_load",
                             {"scenario.answer_timeout_s": 7, "scenario.controller_watchdog_s": 0.25})
    assert scenario.controller_watchdog_s == 0.25
    from harness.errors import ScenarioError

    with pytest.raises(ScenarioError, match="controller_watchdog_s: expected a number > 0"):
        load_scenario("espina_table2_no_load", {"scenario.controller_watchdog_s": 0})


def test_a_controller_process_writes_its_account_as_it_exits(tmp_path):
    """ProcessController: ``hil controller --account-file`` next to its log, written when it exits (here by
    the bench's SIGTERM after a failed run: nothing came), read once it has exited."""
    scenario = load_scenario(SCENARIOS / "espina_table2_no_load.toml")
    options = BusOptions(interface="virtual", channel="wd-process").resolved()
    controller = ProcessController(scenario, "conditioned", options, tmp_path / "controller_conditioned.log")
    with pytest.raises(ControllerError, match="the test's run failed"):
        with controller:
            assert controller.account() is None  # still running
            raise ControllerError("the test's run failed")
    assert controller.account() == {"bad_frames": {}, "skipped": 0, "feedback_timeouts": 0,
                                    "first_feedback_timeout_s": None, "answered": 0}
    assert (tmp_path / "controller_conditioned.account.json").exists()
    assert not os.path.exists(tmp_path / "controller_conditioned.account.json.partial")
