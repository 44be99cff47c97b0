"""The bench end to end in one process: plant and runner here, the reference
controller inline (lockstep) or in a thread (realtime), every frame through
python-can's virtual bus."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import can
import numpy as np
import pytest

from harness import resources
from harness.bench import run_scenario
from harness.controllers.speed import STRATEGIES, SpeedLoopController
from harness.kinds import load_scenario
from harness.kinds.speed_loop.layout import COLUMNS
from harness.kinds.speed_loop.node import SpeedControllerNode
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions, open_bus
from harness.wire.codec import Codec

pytestmark = pytest.mark.bus

STABLE_KEYS = ("rise_time_s", "peak_time_s", "overshoot", "overshoot_pct", "settling_time_s",
               "steady_state_error", "iae")


def quiet(_line: str) -> None:
    pass


@pytest.fixture(scope="module")
def table2_compare(tmp_path_factory):
    """Every strategy on Table II's step, shortened to 0.12 s (past none's first peak at ~99 ms)."""
    out = tmp_path_factory.mktemp("table2")
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.12})
    return run_scenario(scenario, list(STRATEGIES), out, BusOptions(), "auto", progress=quiet), out


def test_report_has_every_strategy_with_stable_keys(table2_compare):
    report, out = table2_compare
    assert report["complete"] and report["mode"] == "lockstep" and report["bus"]["interface"] == "virtual"
    assert list(report["results"]) == list(STRATEGIES)
    for result in report["results"].values():
        assert all(isinstance(result[key], float) for key in STABLE_KEYS if key != "settling_time_s")
    assert set(report["versions"]) >= {"python", "python-can", "cantools", "numpy", "rerun-sdk"}
    assert json.loads((out / "report.json").read_text()) == report
    markdown = (out / "report.md").read_text()
    assert "| t_r (ms) |" in markdown and "(50.9)" in markdown


def test_conditioned_rise_time_within_10_percent_of_table2(table2_compare):
    report, _ = table2_compare
    # Table II: conditioned t_r = 50.9 ms; it follows from J and the torque limit
    # (100 rad/s at 1.6 N.m / 0.8e-3 kg m^2 = 2000 rad/s^2 takes 50 ms).
    assert report["results"]["conditioned"]["rise_time_s"] == pytest.approx(50.9e-3, rel=0.10)


def test_conditioned_rise_time_within_10_percent_of_table3(tmp_path):
    scenario = load_scenario("espina_table3_full_load", {"scenario.duration_s": 0.12})
    report = run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", progress=quiet)
    # Table III: 80.6 ms; (1.6 - 0.64) N.m / J = 1200 rad/s^2 gives 83 ms.
    assert report["results"]["conditioned"]["rise_time_s"] == pytest.approx(80.6e-3, rel=0.10)


def test_none_winds_up_and_every_strategy_removes_the_windup_overshoot(table2_compare):
    results = table2_compare[0]["results"]
    worst_anti_windup = max(r["overshoot"] for name, r in results.items() if name != "none")
    # Integrator wound to ~Ki * integral(e) = 123 * 2.5 rad = 300 N.m by the time
    # the speed reaches 100 rad/s: it must unwind through a long overshoot.
    assert results["none"]["overshoot"] > 20.0
    assert results["none"]["overshoot"] > 10 * worst_anti_windup
    assert worst_anti_windup < 6.0  # Table II's worst (tracking with gain) is 4 rad/s


def test_telemetry_over_the_bus_shows_the_conditioned_integrator_held(table2_compare):
    _, out = table2_compare
    trace = read_trace_csv(out / "trace_conditioned.csv")
    saturated = trace["saturated"] == 1
    # From tick 1 on the pre-filtered error (eq (10), tau = Kp/Ki = 3.2 ms) saturates the output
    assert not saturated[0] and saturated[1:100].all()
    held = np.flatnonzero(saturated)
    held = held[held < np.argmin(saturated)]  # the first saturated stretch
    # eq (12): I[k+1] = I[k] while saturated; telemetry quantises to 1e-4 N.m
    assert np.all(np.diff(trace["integrator_nm"][held]) == 0)
    winding = read_trace_csv(out / "trace_none.csv")["integrator_nm"]
    assert winding.max() > 100  # none: the integrator winds up to hundreds of N.m


def test_traces_have_unit_columns_and_a_row_per_tick(table2_compare):
    _, out = table2_compare
    header = (out / "trace_tracking.csv").read_text().splitlines()[0].split(",")
    assert header == list(COLUMNS)
    trace = read_trace_csv(out / "trace_tracking.csv")
    assert len(trace["t_s"]) == 1201
    np.testing.assert_allclose(np.diff(trace["t_s"]), 1e-4, rtol=1e-9)
    assert np.nanmax(np.abs(trace["torque_command_nm"])) <= 1.6 + 1e-5  # the controller's e_sat, quantised
    # one period of command delay: the command answering tick k is applied over [k+1, k+2)
    assert trace["torque_applied_nm"][0] == 0.0
    np.testing.assert_array_equal(trace["torque_applied_nm"][1:-1], trace["torque_command_nm"][:-2])


def test_frame_log_replays_with_can_player_and_decodes_with_cantools(table2_compare, tmp_path):
    report, out = table2_compare
    log = out / report["results"]["conditioned"]["files"]["frames"]
    frames = list(can.LogReader(str(log)))
    assert len(frames) == report["results"]["conditioned"]["timing"]["frames_logged"]
    codec = Codec(resources.dbc_path())
    ids = {f.arbitration_id for f in frames}
    assert {codec.frame(name).frame_id for name in ("Feedback", "Command", "ControllerTelemetry", "BenchControl",
                                                    "SpeedReference", "PlantStatus")} <= ids
    feedback = [f for f in frames if f.arbitration_id == codec.frame("Feedback").frame_id]
    assert len(feedback) == 1201  # one per tick, ticks 0..1200

    player = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay-test", str(log)],
                            capture_output=True, text=True, timeout=120)
    assert player.returncode == 0, player.stderr

    candump = tmp_path / "frames.log"
    convert = subprocess.run([sys.executable, "-m", "can.logconvert", str(log), str(candump)],
                             capture_output=True, text=True, timeout=120)
    assert convert.returncode == 0, convert.stderr
    head = "\n".join(candump.read_text().splitlines()[:400])
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(resources.dbc_path())],
                             input=head, capture_output=True, text=True, timeout=120)
    assert decoded.returncode == 0, decoded.stderr
    assert "Feedback(" in decoded.stdout and "Command(" in decoded.stdout and "BenchControl(" in decoded.stdout


def test_lockstep_runs_are_deterministic(tmp_path):
    traces = []
    for run in ("a", "b"):
        out = tmp_path / run
        scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.06})
        run_scenario(scenario, ["tracking_gain"], out, BusOptions(), "auto", progress=quiet)
        traces.append((out / "trace_tracking_gain.csv").read_bytes())
    assert traces[0] == traces[1]


class DyingControllerNode(SpeedControllerNode):
    """The reference controller that dies after answering ``lives`` feedback frames."""

    lives = 25

    def _on_feedback(self, feedback):
        if self.lives == 0:
            raise RuntimeError("controller crashed")
        self.lives -= 1
        return super()._on_feedback(feedback)


class MuteAtTheEndNode(SpeedControllerNode):
    """Answers 25 feedback frames, then sends the 26th's telemetry and never its Command."""

    lives = 25

    def _on_feedback(self, feedback):
        frames = super()._on_feedback(feedback)
        if self.lives == 0:
            return frames[:1]
        self.lives -= 1
        return frames


def run_against_external_node(node_class, scenario, out, period_s=None):
    """Run ``scenario`` (conditioned) against ``node_class`` served in a thread on its own virtual channel."""
    options = BusOptions(interface="virtual", channel=f"external-{node_class.__name__}")
    codec = Codec(resources.dbc_path())
    bus = open_bus(options, node_class.accepted_frames(codec))
    controller = SpeedLoopController.from_settings("conditioned", scenario.controller)
    node = node_class(bus, codec, controller, 3, period_s or scenario.control_period_s)
    stop = threading.Event()

    def serve():
        try:
            node.serve(exit_on_stop=True, stop=stop)
        except RuntimeError:  # DyingControllerNode's crash
            pass

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        return run_scenario(scenario, ["conditioned"], out, options, "external", progress=quiet), codec
    finally:
        stop.set()
        thread.join(timeout=10)
        bus.shutdown()


def test_a_controller_that_dies_trips_the_watchdog_and_the_run_goes_on(tmp_path):
    """Lockstep's watchdog, as realtime's: no answer to tick 25 within answer_timeout_s latches
    CONTROLLER_TIMEOUT there; zero torque from the next period (one of command delay: [25, 26) had its
    command already), and the run goes to its end without waiting: a whole trace and a fault."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01, "scenario.answer_timeout_s": 0.5})
    report, codec = run_against_external_node(DyingControllerNode, scenario, tmp_path)
    result = report["results"]["conditioned"]
    assert result["complete"] is True
    assert result["fault"].startswith("controller timeout: no Command answering Feedback counter 25 within 0.5 s; "
                                      "last frames seen: ")
    assert result["fault_t_s"] == pytest.approx(25e-4, abs=1e-12)
    assert result["timing"]["missing_commands"] == 101 - 25
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    assert len(trace["t_s"]) == 101
    assert np.isfinite(trace["torque_command_nm"][:25]).all() and np.isnan(trace["torque_command_nm"][25:]).all()
    assert trace["torque_applied_nm"][25] == trace["torque_command_nm"][24]
    assert (trace["torque_applied_nm"][26:-1] == 0.0).all()
    frames = list(can.LogReader(str(tmp_path / "frames_conditioned.blf")))
    assert sum(f.arbitration_id == codec.frame("Command").frame_id for f in frames) == 26  # START ack + 25 answers


def test_telemetry_that_came_without_its_answer_is_kept(tmp_path):
    """From tick 25 the controller sends its telemetry and no Command: the watchdog trips at 25, and the 26th
    telemetry frame, which came while the bench waited for its answer, is filed all the same (after the
    trip the bench no longer waits: later frames are filed if they come before the run's end)."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01, "scenario.answer_timeout_s": 0.5})
    report, _ = run_against_external_node(MuteAtTheEndNode, scenario, tmp_path)
    assert report["results"]["conditioned"]["fault"].startswith(
        "controller timeout: no Command answering Feedback counter 25 within 0.5 s")
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    assert len(trace["t_s"]) == 101 and np.isnan(trace["torque_command_nm"][25])
    assert np.isfinite(trace["integrator_nm"][:26]).all() and np.isfinite(trace["saturated"][:26]).all()


def test_no_controller_on_the_bus_times_out_with_a_clear_error(tmp_path):
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01, "scenario.startup_timeout_s": 0.3})
    report = run_scenario(scenario, ["clamp"], tmp_path, BusOptions(), "external", progress=quiet)
    error = report["results"]["clamp"]["error"]
    assert error == ("no controller acknowledged BenchControl START within 0.3 s; "
                     "no frame from the controller was seen")
    assert (tmp_path / "frames_clamp.blf").stat().st_size > 0


def test_a_controller_on_another_control_period_is_refused(tmp_path):
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01})
    report, codec = run_against_external_node(SpeedControllerNode, scenario, tmp_path, period_s=1e-3)
    error = report["results"]["conditioned"]["error"]
    assert "answered START in state 2 instead of RUNNING" in error and "100 us control period" in error
    # the frames of a run refused before its first tick are logged too: the START and its FAULT answer
    frames = [(codec.frame_for(f).name, codec.frame_for(f).decode(f), f.is_rx)
              for f in can.LogReader(str(tmp_path / "frames_conditioned.blf"))]
    assert [(name, rx) for name, _, rx in frames][-2:] == [("BenchControl", False), ("Command", True)]
    assert frames[-1][1]["ControllerState"] == codec.choice("Command", "ControllerState", "FAULT")


def test_realtime_in_process_applies_what_came_in_time(tmp_path):
    """Realtime with the controller in a thread: complete, timed, and every answer that
    came in time applied one period after its feedback (the lockstep delay). No watchdog: on a busy
    machine the controller thread may not run for 10 periods, and the trip would apply zero torque."""
    scenario = load_scenario("espina_table2_1khz", {"scenario.duration_s": 0.05, "scenario.watchdog_periods": 100000})
    report = run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", mode="realtime",
                          progress=quiet)
    result = report["results"]["conditioned"]
    assert report["mode"] == "realtime" and result["complete"]
    timing = result["timing"]
    assert timing["periods"] == 50 and timing["tick_lateness_s"]["p50"] is not None
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    commands, applied = trace["torque_command_nm"], trace["torque_applied_nm"]
    # Each period applies the answer to the tick before, or (late) the newest earlier answer.
    on_time = np.count_nonzero(applied[1:-1] == commands[:-2])
    assert on_time >= 49 - timing["late_commands"] - timing["missing_commands"]
    for k in range(1, 50):
        assert applied[k] == 0.0 or applied[k] in commands[:k]
    timing_csv = np.genfromtxt(tmp_path / "timing_conditioned.csv", delimiter=",", names=True)
    assert timing_csv.dtype.names == ("tick", "t_s", "tick_lateness_s", "loop_latency_s")


def test_overspeed_trips_the_plant_to_zero_torque(tmp_path):
    """[plant.limits] overspeed_rad_s below the step: the plant trips, applies zero torque, the report says when."""
    scenario = load_scenario("espina_table2_no_load",
                             {"scenario.duration_s": 0.05, "plant.limits.overspeed_rad_s": 50.0})
    report = run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", progress=quiet)
    result = report["results"]["conditioned"]
    assert result["complete"] is True and result["fault"].startswith("overspeed: ")
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    trip = round(result["fault_t_s"] / 1e-4)
    assert trace["speed_rad_s"][trip] > 50.0 >= trace["speed_rad_s"][trip - 1]  # the first tick beyond the limit
    assert (trace["torque_applied_nm"][trip:-1] == 0).all() and trace["torque_applied_nm"][trip - 1] > 0


def test_the_inline_pump_answers_every_waiting_frame_filtered_or_not():
    """NodeBase.pump answers whatever waits, frames its bus's filter drops among them (PlantStatus),
    and leaves nothing (a receive that gives None for a filtered frame does not end it)."""
    codec = Codec(resources.dbc_path())
    options = BusOptions(interface="virtual", channel="inline-pump").resolved()
    bench = open_bus(options)
    node_bus = open_bus(options, SpeedControllerNode.accepted_frames(codec))
    try:
        scenario = load_scenario("espina_table2_no_load")
        controller = SpeedLoopController.from_settings("conditioned", scenario.controller)
        node = SpeedControllerNode(node_bus, codec, controller, 3, scenario.control_period_s)
        start = codec.choice("BenchControl", "BenchCommand", "START")
        bench.send(codec.frame("BenchControl").encode(
            {"BenchCommand": start, "ControlPeriod": scenario.control_period_us, "Sequence": 5}))
        node.pump(node_bus.queue.qsize)  # as InlineController pumps
        assert codec.frame("Command").decode(bench.recv(timeout=1))["CounterEcho"] == 5
        status = codec.frame("PlantStatus")
        for counter in range(3):
            bench.send(status.encode({name: 0 for name in status.signal_names}))  # not the node's
            bench.send(codec.frame("SpeedReference").encode({"SpeedRef": 50.0, "Sequence": counter}))
            bench.send(codec.frame("Feedback").encode({"Speed": 0.0, "Iq": 0.0, "Id": 0.0, "Counter": counter}))
            bench.send(status.encode({name: 0 for name in status.signal_names}))
        node.pump(node_bus.queue.qsize)  # as InlineController pumps
        answers = [codec.frame_for(msg).name for msg in iter(lambda: bench.recv(timeout=0), None)]
        assert answers == ["ControllerTelemetry", "Command"] * 3
        assert node_bus.queue.qsize() == 0 and node.speed_ref_rad_s == 50.0
    finally:
        bench.shutdown()
        node_bus.shutdown()
