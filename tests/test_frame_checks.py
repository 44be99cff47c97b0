"""Frames the bench did not expect (issue 11): counted by kind, logged, never applied, and a fault only past
the scenario's budget; a second node answering the bench is found and named. Over python-can's virtual bus
in this process: the reference controller in a thread, other nodes' frames from their own bus objects."""

from __future__ import annotations

import copy
import sys
import threading

import can
import numpy as np
import pytest

from harness import resources
from harness.bench import run_scenario
from harness.controllers.speed import SpeedLoopController
from harness.kinds import load_scenario
from harness.kinds.speed_loop.node import SpeedControllerNode
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions, open_bus
from harness.wire.codec import Codec

pytestmark = pytest.mark.bus

CODEC = Codec(resources.dbc_path())
STRAY_AT_COUNTER = 10


def quiet(_line: str) -> None:
    pass


class StrayFramesNode(SpeedControllerNode):
    """The reference controller, which at feedback 10 also puts on the bus, before its answer, one frame of
    each kind the bench must not apply (what another node, a bad cable or a bad build would send); once."""

    strays_sent = False

    def _on_feedback(self, feedback):
        frames = super()._on_feedback(feedback)
        if feedback["Counter"] != STRAY_AT_COUNTER or self.strays_sent:
            return frames
        self.strays_sent = True
        telemetry, command = frames
        short = copy.copy(command)
        short.data, short.dlc = command.data[:3], 3
        echo_ahead = CODEC.frame("Command").encode({"TorqueRef": 1.0, "ControllerState": 1, "CounterEcho": 200})
        feedback_from_us = CODEC.frame("Feedback").encode({"Speed": 5.0, "Iq": 0.0, "Id": 0.0, "Counter": 11})
        others = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False)
        extended = can.Message(arbitration_id=command.arbitration_id, data=bytes(command.data), is_extended_id=True)
        corrupted = copy.copy(command)
        corrupted.data = bytearray(command.data)
        corrupted.data[0] ^= 0x04  # a bit of TorqueRef flipped on the way: the CRC no longer matches
        return [short, echo_ahead, feedback_from_us, others, extended, corrupted, telemetry, command]


class SecondNode:
    """A rogue node on the bench's bus: it answers every ``Feedback`` with a ``Command`` of its own (the
    issue's reproduction, with a torque the reference controller never sends in the first 50 ms)."""

    torque_nm = -1.0

    def __init__(self, options: BusOptions) -> None:
        self.bus = open_bus(options, [CODEC.frame("Feedback")])
        self.stop = threading.Event()
        self.answered = 0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self._command = CODEC.frame("Command")

    def _serve(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                counter = CODEC.frame("Feedback").decode(msg)["Counter"]
                self.bus.send(self._command.encode({"TorqueRef": self.torque_nm, "ControllerState": 1,
                                                    "CounterEcho": counter}))
                self.answered += 1

    def __enter__(self) -> SecondNode:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self.bus.shutdown()


def run_against(node_class, scenario, out, channel: str, mode: str = "lockstep", *, second_node: bool = False) -> dict:
    """``scenario`` (conditioned) against ``node_class`` served in a thread on its own virtual channel, in
    ``mode``; with ``second_node``, the rogue node of :class:`SecondNode` on the bus too."""
    options = BusOptions(interface="virtual", channel=channel)
    bus = open_bus(options, node_class.accepted_frames(CODEC))
    controller = SpeedLoopController.from_settings("conditioned", scenario.controller)
    strategy_id = CODEC.frame("ControllerTelemetry").choice("Strategy", "conditioned")
    node = node_class(bus, CODEC, controller, strategy_id, scenario.control_period_s)
    stop = threading.Event()
    thread = threading.Thread(target=node.serve, kwargs={"exit_on_stop": True, "stop": stop}, daemon=True)
    thread.start()
    try:
        if second_node:
            with SecondNode(options):
                return run_scenario(scenario, ["conditioned"], out, options, "external", mode, progress=quiet)
        return run_scenario(scenario, ["conditioned"], out, options, "external", mode, progress=quiet)
    finally:
        stop.set()
        thread.join(timeout=10)
        bus.shutdown()


@pytest.fixture(scope="module")
def clean_and_stray(tmp_path_factory):
    """Table II's step for 50 ms (500 periods, so the default budget allows 5 bad frames), once against the
    reference controller and once against the same controller sending the stray frames."""
    folder = tmp_path_factory.mktemp("stray")
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.05})
    clean = run_against(SpeedControllerNode, scenario, folder / "clean", "checks-clean")
    stray = run_against(StrayFramesNode, scenario, folder / "stray", "checks-stray")
    return folder, clean["results"]["conditioned"], stray["results"]["conditioned"]


def test_stray_frames_are_counted_by_kind_and_never_applied(clean_and_stray):
    folder, clean, stray = clean_and_stray
    assert stray["complete"] and stray["fault"] is None, stray
    checks = stray["timing"]["frame_checks"]
    assert checks["bad"] == {"malformed": 1, "unexpected_echo": 1, "foreign_sender": 1, "crc": 1}
    assert checks["ignored_by_id"] == {"0x555": 1, "0x00000101x": 1}
    assert checks["first"]["malformed"].startswith(f"tick {STRAY_AT_COUNTER}: 0x101 [")
    assert clean["timing"]["frame_checks"]["bad_total"] == 0
    # nothing of them reached the plant: the trace is the clean run's, bit for bit
    clean_trace = read_trace_csv(folder / "clean" / "trace_conditioned.csv")
    stray_trace = read_trace_csv(folder / "stray" / "trace_conditioned.csv")
    for column in ("speed_rad_s", "torque_applied_nm", "torque_command_nm", "integrator_nm"):
        np.testing.assert_array_equal(stray_trace[column], clean_trace[column], err_msg=column)


def test_every_frame_the_bench_ignored_is_in_the_frame_log(clean_and_stray):
    folder, _, stray = clean_and_stray
    frames = list(can.LogReader(str(folder / "stray" / "frames_conditioned.blf")))
    received = [f for f in frames if f.is_rx]
    assert sum(f.arbitration_id == 0x555 for f in received) == 1
    assert sum(f.arbitration_id == 0x101 and f.is_extended_id for f in received) == 1
    assert sum(f.arbitration_id == 0x101 and f.dlc == 3 for f in received) == 1
    assert sum(f.arbitration_id == 0x100 for f in received) == 1  # the Feedback another node sent
    # 501 answers, the START's acknowledgement, and the echo ahead and the corrupted one
    assert sum(f.arbitration_id == 0x101 and not f.is_extended_id and f.dlc == 8 for f in received) == 501 + 1 + 2
    assert stray["timing"]["frames_logged"] == len(frames)


def test_bad_frames_past_the_budget_latch_the_fault(tmp_path):
    """A budget of 2 bad frames (0.4 % of 500 periods): the stray node's 3 trip BAD_FRAMES at the tick they
    came; the plant applies zero torque from the next period on and the report names the fault."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.05, "scenario.bad_frames_pct": 0.4})
    result = run_against(StrayFramesNode, scenario, tmp_path, "checks-budget")["results"]["conditioned"]
    assert result["fault"].startswith("bad frames: 3 bad frames, more than 0.4 % of the periods at t = ")
    fault_tick = round(result["fault_t_s"] / 1e-4)
    assert fault_tick == STRAY_AT_COUNTER  # met while the bench waited for answer 10
    # lockstep had stepped over [10, 11) before answer 10 came (command_delay_periods = 1)
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    assert trace["torque_applied_nm"][fault_tick] == pytest.approx(1.6)
    assert (trace["torque_applied_nm"][fault_tick + 1:-1] == 0.0).all()


def test_a_second_node_answering_the_bench_is_found_and_named(tmp_path):
    """The issue's rogue node: once took Table II's overshoot from 1.38 to 184.5 rad/s with exit 0. Now its
    answers disagree with the controller's, each is a bad frame, and past the budget (1 % of 500
    periods: 5) the run ends as the fault BAD_FRAMES, naming the second node."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.05})
    report = run_against(SpeedControllerNode, scenario, tmp_path, "checks-rogue", second_node=True)
    result = report["results"]["conditioned"]
    assert "a second node answers the bench" in result["fault"], result
    checks = result["timing"]["frame_checks"]
    assert checks["bad"]["conflicting"] >= 6
    assert "was answered with" in checks["first"]["conflicting"]


def test_a_malformed_frame_never_stops_the_controller_node():
    """The issue: the reference controller died with a traceback on a short SpeedReference. Now it counts
    it (and a BenchControl of the wrong length, one with a bad CRC) and acknowledges the START that
    follows; a repeated feedback counter is dropped, a jump (a lost frame) is answered and counted."""
    options = BusOptions(interface="virtual", channel="checks-node")
    scenario = load_scenario("espina_table2_no_load")
    controller = SpeedLoopController.from_settings("clamp", scenario.controller)
    node_bus, bench = open_bus(options, SpeedControllerNode.accepted_frames(CODEC)), open_bus(options)
    try:
        node = SpeedControllerNode(node_bus, CODEC, controller, 1, scenario.control_period_s)
        reference = CODEC.frame("SpeedReference").encode({"SpeedRef": 100.0, "Sequence": 0})
        start = CODEC.frame("BenchControl").encode({"BenchCommand": 2, "ControlPeriod": 100, "Sequence": 4})
        corrupted = bytearray(start.data)
        corrupted[1] ^= 0x01  # ControlPeriod 101 us: it would refuse START, were the frame believed
        for msg, length in ((reference, 3), (start, 2), (start, 8)):
            bench.send(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                   data=(corrupted if length == 2 else bytes(msg.data))[:length]))
        bench.send(can.Message(arbitration_id=start.arbitration_id, is_extended_id=False, data=corrupted))
        bench.send(start)
        node.pump(node_bus.queue.qsize)
        assert node.bad_frames == {"malformed": 2, "crc": 1}
        for _ in range(2):  # the good START, twice (a BenchControl is acknowledged whatever its Sequence)
            ack = CODEC.frame("Command").accept(bench.recv(timeout=1.0))
            assert (ack["ControllerState"], ack["CounterEcho"]) == (1, 4)  # RUNNING, the START's Sequence
        feedback = CODEC.frame("Feedback").encode({"Speed": 1.0, "Iq": 0.0, "Id": 0.0, "Counter": 0})
        for msg in (feedback, feedback, CODEC.frame("Feedback").encode({"Speed": 1.0, "Iq": 0.0, "Id": 0.0,
                                                                          "Counter": 2})):
            bench.send(msg)
        node.pump(node_bus.queue.qsize)
        answers = [CODEC.frame_for(m).name for m in iter(lambda: bench.recv(timeout=0), None)]
        assert answers == ["ControllerTelemetry", "Command"] * 2  # the repeat dropped, the jump answered
        assert node.bad_frames["repeated"] == 1 and node.skipped == 1
    finally:
        node_bus.shutdown()
        bench.shutdown()


OTHER_NODE_SCRIPT = (  # sh -c SCRIPT PYTHON NODE MODE HIL-ARGS...: the other node, ready, then hil; stopped by pid
    'python="$1" node="$2" mode="$3"; shift 3; fifo="$(mktemp -u)"; mkfifo "$fifo"; '
    '"$python" "$node" "$mode" > "$fifo" & pid=$!; read line < "$fifo"; rm "$fifo"; '
    '"$python" -m harness.cli "$@"; rc=$?; kill "$pid"; wait "$pid" 2>/dev/null; exit "$rc"'
)


def run_beside_other_node(mode: str, hil_args: list[str]):
    from conftest import NETNS_RUN, ROOT, run_process

    node = ROOT / "tests" / "nodes" / "udp_other_node.py"
    return run_process([str(NETNS_RUN), "sh", "-c", OTHER_NODE_SCRIPT, "sh", sys.executable, str(node), mode,
                        *hil_args])


@pytest.mark.multiprocess
def test_stray_datagrams_on_udp_multicast_are_counted_and_the_run_completes(namespace, tmp_path):
    """The issue: one datagram that is not a frame ended the run (python-can's unpack error). Now the
    plant counts each (``undecodable``) and the frames on unknown ids, the controller process counts its
    own, and the trace is the clean run's over the virtual bus, bit for bit."""
    import json

    from conftest import virtual_report

    virtual_report("espina_table2_no_load", "conditioned", tmp_path / "virtual", {"scenario.duration_s": 0.08})
    out = tmp_path / "udp"
    result = run_beside_other_node("stray", ["run", "espina_table2_no_load", "--set", "scenario.duration_s=0.08",
                                             "--strategy", "conditioned", "-i", "udp_multicast", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    checks = json.loads((out / "report.json").read_text())["results"]["conditioned"]["timing"]["frame_checks"]
    # one of each at the first and every 100th of the run's 801 Feedback frames the other node saw (a
    # pair it sent late, after the run's last receive, is not counted)
    strays = checks["bad"]["undecodable"]
    assert set(checks["bad"]) == {"undecodable"} and 1 <= strays <= 9
    assert checks["ignored_by_id"] == {"0x555": pytest.approx(strays, abs=1)}
    assert (out / "trace_conditioned.csv").read_bytes() == (tmp_path / "virtual" / "trace_conditioned.csv").read_bytes()
    assert "dropping a frame it cannot trust (undecodable" in (out / "controller_conditioned.log").read_text()


@pytest.mark.multiprocess
def test_the_issues_rogue_node_on_udp_multicast_is_found(namespace, tmp_path):
    """The issue's reproduction, whole: Table II at 1 kHz over udp_multicast with a second process
    answering every Feedback. It once gave an overshoot of 184.5 rad/s, exit 0; now the run ends as the
    fault BAD_FRAMES naming the second node, and ``hil`` exits 4."""
    import json

    out = tmp_path / "rogue"
    result = run_beside_other_node("rogue", ["run", "espina_table2_1khz", "--strategy", "conditioned",
                                             "-i", "udp_multicast", "-c", "239.74.163.2", "--out", str(out)])
    assert result.returncode == 4, result.stderr
    run = json.loads((out / "report.json").read_text())["results"]["conditioned"]
    assert "a second node answers the bench" in run["fault"]
    assert run["timing"]["frame_checks"]["bad"]["conflicting"] > 1
