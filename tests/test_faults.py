"""Fault injection (issue 11, item 1): the scenario's ``[[faults]]`` read strictly, the layer between the bus
and the bench's node frame by frame (real frames through python-can's virtual bus, the DBC through the codec),
and whole runs whose report says what was injected and what the bench detected.

References: each fault's draws are numpy's ``default_rng(seed)`` stream, one draw a targeted frame
(``docs/faults.md``), recomputed here; a sensor offset is compared with the steady state a PI speed loop
reaches (its integral drives the *measured* speed to the reference: the true one settles ``offset`` below);
a harmless fault (a duplicate, a babble on a foreign id) with the same run without it.

Hypothesis (derandomized, no example database): ``SPEC_EXAMPLES`` (300) texts of one to three
``[[faults]]`` entries of any kind and keys load or fail in one line; ``LAYER_EXAMPLES`` (150) sequences of up
to 30 frames on any id, of any length, either way at any tick, through one to four faults of any kind, are
passed on and never raise.
"""

from __future__ import annotations

import json
import time
import uuid

import can
import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from conftest import NETNS_RUN, SCENARIOS, run_hil, set_args
from harness import resources
from harness.errors import CrcError, ScenarioError
from harness.faults.layer import FaultLayer
from harness.faults.record import FaultRecord
from harness.faults.spec import KIND_KEYS, KINDS
from harness.kinds import load_scenario
from harness.kinds.speed_loop.layout import FRAMES
from harness.record.trace import read_trace_csv
from harness.schema import ScenarioHead
from harness.wire.codec import Codec
from test_scenario_properties import LOAD_SETTINGS, junk, loaded_or_one_line, plausible, toml_string, toml_value

pytestmark = pytest.mark.bus

CODEC = Codec(resources.dbc_path())
FEEDBACK, COMMAND = CODEC.frame("Feedback"), CODEC.frame("Command")
PERIOD_S = 1e-3


BUNDLED = "espina_table2_1khz"  # the scenario the faults are set over (it has none of its own)
#: what a test sets over it besides its faults, unless it says otherwise: 0.3 s, a short answer timeout
DEFAULT_RUN = {"scenario.duration_s": 0.3, "scenario.answer_timeout_s": 0.5}


def faulted(*faults: dict, run: dict = DEFAULT_RUN) -> dict:
    """The overrides of a bundled scenario that give it ``faults`` (its ``[[faults]]``) and ``run``."""
    return {**run, "faults": list(faults)}


# -- the [[faults]] entries -----------------------------------------------------------------------------


@pytest.mark.parametrize("entry, message", [
    ({"kind": "smoke"}, "[[faults]] #1 kind: expected one of drop, delay"),
    ({"kind": "drop"}, "[[faults]] #1 frames: missing (a drop fault needs it)"),
    ({"kind": "drop", "frames": ["Nope"]}, "[[faults]] #1 frames: expected a message of the loop"),
    ({"kind": "drop", "frames": ["Feedback"], "probability": 2}, "[[faults]] #1 probability: expected a number >= 0 and <= 1"),
    ({"kind": "drop", "frames": ["Feedback"], "start_s": 9}, "[[faults]] #1 start_s: expected a number >= 0 and <= 0.3"),
    ({"kind": "delay", "frames": ["Feedback"]}, "[[faults]] #1 delay_s: missing"),
    ({"kind": "drop", "frames": ["Feedback"], "bits": 2}, "[[faults]] #1 bits: unknown key for a drop fault"),
    ({"kind": "out_of_range", "frames": ["Command"], "signal": "Speed", "value": 1}, "Command has no signal 'Speed'"),
    ({"kind": "sensor_noise", "signal": "Counter", "std": 1}, "Feedback has no signal 'Counter' to change"),
    ({"kind": "freeze_counter", "frames": ["Feedback"], "seed": -1}, "[[faults]] #1 seed: expected an integer"),
    ({"kind": "babble", "frame_id": 4096}, "[[faults]] #1 frame_id: expected an integer from 0 to 2047"),
    ({"kind": "out_of_range", "frames": ["Command"], "signal": "CounterEcho", "value": 1}, "no signal 'CounterEcho' to change"),
    ({"kind": "drop", "frames": ["BenchControl"]}, "[[faults]] #1 frames: expected a message of the loop"),
    ({"kind": [1]}, "[[faults]] #1 kind: expected one of drop"),
    ({"kind": "sensor_noise", "signal": "Speed", "std": 1e308}, "[[faults]] #1 std: expected a number > 0 and <= 1e+06"),
    ({"kind": "sensor_quantisation", "signal": "Speed", "step": 1e-320}, "[[faults]] #1 step: expected a number >= 1e-09"),
])
def test_a_bad_fault_entry_is_one_line_naming_it(entry, message):
    with pytest.raises(ScenarioError) as err:
        load_scenario(BUNDLED, faulted(entry))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_window_past_the_run_is_to_its_end():
    (spec,) = load_scenario(BUNDLED, faulted({"kind": "drop", "frames": ["Feedback"], "start_s": 0.1,
                                              "duration_s": 1e308})).faults
    assert spec.duration_s == float("inf") and spec.ticks(PERIOD_S) == (100, float("inf"))


def test_a_plant_fault_the_kind_has_no_plant_for_is_refused():
    overrides = faulted({"kind": "inertia_step", "factor": 2}, run={"scenario.duration_s": 0.1})
    with pytest.raises(ScenarioError, match="not a fault of this kind of plant; its plant faults: none"):
        load_scenario("ghoshal_fig2_pi_rollover", overrides)


def test_the_cli_refuses_a_bad_fault_with_exit_2(tmp_path):
    overrides = faulted({"kind": "drop", "frames": ["Command"], "probability": -1})
    result = run_hil("run", BUNDLED, *set_args(overrides), "--strategy", "conditioned", "--out", str(tmp_path / "o"))
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().count("\n") == 0 and "probability" in result.stderr


# -- the layer, frame by frame ----------------------------------------------------------------------------


class Pair:
    """The bench's bus behind a FaultLayer and a node's bus on the same virtual channel; ``tick`` is the run's."""

    def __init__(self, scenario: ScenarioHead) -> None:
        self.scenario = scenario
        channel = f"faults-{uuid.uuid4().hex[:8]}"
        self.bench_bus = can.Bus(interface="virtual", channel=channel)
        self.node = can.Bus(interface="virtual", channel=channel)
        self.record = FaultRecord.for_scenario(self.scenario, None)
        self.layer = FaultLayer(self.bench_bus, self.scenario.faults, CODEC, FRAMES, PERIOD_S, self.record,
                                echoes_own=False)
        self.tick = -1
        self.layer.follow(lambda: self.tick)

    def close(self) -> None:
        self.bench_bus.shutdown()
        self.node.shutdown()

    def feedback(self, counter: int, speed_rad_s: float = 50.0) -> can.Message:
        return FEEDBACK.encode({"Speed": speed_rad_s, "Iq": 1.0, "Id": 0.0, "Counter": counter})

    def send_ticks(self, ticks, speed_rad_s: float = 50.0) -> list[can.Message]:
        """Feedback k at tick k for each k; what reached the node (waited for: virtual delivers in send)."""
        for k in ticks:
            self.tick = k
            self.layer.send(self.feedback(k % 256, speed_rad_s))
        return drain(self.node)


def drain(bus) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0)) is not None:
        out.append(msg)
    return out


@pytest.fixture
def pair():
    made = []

    def make(*faults: dict) -> Pair:
        made.append(Pair(load_scenario(BUNDLED, faulted(*faults))))
        return made[-1]

    yield make
    for p in made:
        p.close()


def test_drop_draws_one_number_a_frame_in_its_window_from_its_seed(pair):
    p = pair({"kind": "drop", "frames": ["Feedback"], "start_s": 0.01, "duration_s": 0.1, "probability": 0.3,
              "seed": 42})
    got = [CODEC.frame("Feedback").decode(m)["Counter"] for m in p.send_ticks(range(200))]
    dropped = np.flatnonzero(np.random.default_rng(42).random(100) < 0.3) + 10  # ticks 10..109 are in the window
    assert got == [k for k in range(200) if k not in set(dropped)]
    assert p.record.summary()[0]["injected"] == len(dropped)


def test_nothing_is_injected_before_the_run(pair):
    p = pair({"kind": "drop", "frames": ["Feedback"]})
    p.tick = -1  # the START handshake, the warm-up
    p.layer.send(p.feedback(0))
    assert len(drain(p.node)) == 1 and p.record.summary()[0]["injected"] == 0


@pytest.mark.parametrize("bits", [1, 2, 3])
def test_corrupt_flips_that_many_bits_and_the_crc_catches_each(pair, bits):
    """CRC-8 0x1D has a Hamming distance of 4 over a CAN frame's 56 data bits: every 1-, 2- and 3-bit error
    is caught (Koopman's CRC tables); the frames are compared with the ones sent bit by bit."""
    p = pair({"kind": "corrupt", "frames": ["Feedback"], "bits": bits, "seed": 5})
    sent = [p.feedback(k) for k in range(50)]
    got = p.send_ticks(range(50))
    for before, after in zip(sent, got):
        flipped = sum(bin(a ^ b).count("1") for a, b in zip(before.data, after.data))
        assert flipped == bits
        with pytest.raises(CrcError):
            FEEDBACK.accept(after)


def test_duplicate_and_reorder(pair):
    p = pair({"kind": "duplicate", "frames": ["Feedback"], "start_s": 0.002, "duration_s": 0.001},
             {"kind": "reorder", "frames": ["SpeedReference"], "hold_s": 60})
    counters = [FEEDBACK.decode(m)["Counter"] for m in p.send_ticks(range(4))]
    assert counters == [0, 1, 2, 2, 3]
    reference = CODEC.frame("SpeedReference").encode({"SpeedRef": 10.0, "Sequence": 7})
    p.layer.send(reference)           # held ...
    p.layer.send(p.feedback(4))       # ... until the next frame has passed
    assert [m.arbitration_id for m in drain(p.node)] == [FEEDBACK.frame_id, reference.arbitration_id]


def test_a_lost_answer_ends_the_wait_for_it(pair):
    """A corrupted answer is delivered (the bench counts it), and the next receive returns at once instead of
    waiting its 30 s out: that exchange is lost (lockstep then holds its command, harness/loop/lockstep.py)."""
    p = pair({"kind": "corrupt", "frames": ["Command"]})
    p.tick = 5
    p.node.send(COMMAND.encode({"TorqueRef": 0.5, "ControllerState": 1, "CounterEcho": 5}))
    with pytest.raises(CrcError):
        COMMAND.accept(p.layer.recv(timeout=30.0))
    started_s = time.perf_counter()
    assert p.layer.recv(timeout=30.0) is None and p.layer.lost(5)
    assert time.perf_counter() - started_s < 29.0  # not the timeout: a guarantee, however busy the machine


def test_what_the_layer_holds_goes_out_before_the_stop(pair):
    """Once the run is over (tick -1) no fault acts, and a frame still delayed goes out before the STOP."""
    p = pair({"kind": "delay", "frames": ["Feedback"], "delay_s": 60})
    p.send_ticks([5])
    p.tick = -1
    control = CODEC.frame("BenchControl")
    p.layer.send(control.encode({"BenchCommand": control.choice("BenchCommand", "STOP"), "ControlPeriod": 1000,
                                 "Sequence": 3}))
    assert [m.arbitration_id for m in drain(p.node)] == [FEEDBACK.frame_id, control.frame_id]


def test_delay_never_delivers_early(pair):
    p = pair({"kind": "delay", "frames": ["Command"], "delay_s": 0.05})
    p.tick = 1
    answer = COMMAND.encode({"TorqueRef": 0.5, "ControllerState": 1, "CounterEcho": 1})
    sent_s = time.perf_counter()
    p.node.send(answer)
    got = p.layer.recv(timeout=10.0)
    assert time.perf_counter() - sent_s >= 0.05  # a guarantee: never earlier, however busy the machine
    assert bytes(got.data) == bytes(answer.data)


def test_jitter_delays_each_frame_by_its_draw(pair):
    """Each answer is late by a uniform draw in [0, jitter_s] (the seed's stream, one a frame), never earlier."""
    p = pair({"kind": "jitter", "frames": ["Command"], "jitter_s": 0.004, "seed": 6})
    p.tick = 3
    draws_s = np.random.default_rng(6).uniform(0.0, 0.004, 5)
    for counter, draw_s in enumerate(draws_s):
        answer = COMMAND.encode({"TorqueRef": 0.1, "ControllerState": 1, "CounterEcho": counter})
        sent_s = time.perf_counter()
        p.node.send(answer)
        assert COMMAND.accept(p.layer.recv(timeout=10.0))["CounterEcho"] == counter
        assert time.perf_counter() - sent_s >= draw_s
    assert p.record.summary()[0]["injected"] == 5


def test_freeze_counter_and_out_of_range_reseal_the_crc(pair):
    p = pair({"kind": "freeze_counter", "frames": ["Feedback"], "start_s": 0.003},
             {"kind": "out_of_range", "frames": ["Command"], "signal": "TorqueRef", "value": 50.0})
    counters = [FEEDBACK.accept(m)["Counter"] for m in p.send_ticks(range(8))]
    assert counters == [0, 1, 2, 3, 3, 3, 3, 3]
    p.node.send(COMMAND.encode({"TorqueRef": 0.5, "ControllerState": 1, "CounterEcho": 7}))
    assert COMMAND.accept(p.layer.recv(timeout=10.0))["TorqueRef"] == pytest.approx(50.0, abs=1e-5)


def test_sensor_faults_change_what_the_controller_reads(pair):
    """Offset, then quantisation, then noise (in file order) on Speed; the noise is the seed's normal
    draws, to Speed's resolution (0.001 rad/s: half of it either way after rounding)."""
    p = pair({"kind": "sensor_offset", "signal": "Speed", "offset": 5.0},
             {"kind": "sensor_quantisation", "signal": "Speed", "step": 2.0},
             {"kind": "sensor_noise", "signal": "Speed", "std": 0.5, "seed": 9})
    read = [FEEDBACK.accept(m)["Speed"] for m in p.send_ticks(range(20), speed_rad_s=50.6)]
    expected = round((50.6 + 5.0) / 2.0) * 2.0 + np.random.default_rng(9).normal(0.0, 0.5, 20)
    resolution = FEEDBACK.message.get_signal_by_name("Speed").scale
    assert np.allclose(read, expected, atol=resolution / 2 + 1e-9)


def test_babble_and_forge_come_from_another_node(pair):
    p = pair({"kind": "babble", "frame_id": 0x7F0, "frames_per_period": 3},
             {"kind": "forge", "frames": ["Feedback"], "message": "Command", "signals": {"TorqueRef": 1.6}})
    on_the_node = p.send_ticks([0])
    assert [m.arbitration_id for m in on_the_node] == [0x7F0] * 3 + [FEEDBACK.frame_id]
    genuine = COMMAND.encode({"TorqueRef": 0.2, "ControllerState": 1, "CounterEcho": 0})
    p.node.send(genuine)
    seen = [p.layer.recv(timeout=10.0) for _ in range(5)]
    assert [m.arbitration_id for m in seen] == [0x7F0] * 3 + [COMMAND.frame_id] * 2
    answers = [COMMAND.accept(m) for m in seen[3:]]  # the genuine answer first, then the second node's
    assert [a["TorqueRef"] for a in answers] == [pytest.approx(0.2), pytest.approx(1.6)]
    assert [a["CounterEcho"] for a in answers] == [0, 0]


# -- whole runs -----------------------------------------------------------------------------------------


def run(overrides: dict, out) -> tuple[int, dict]:
    result = run_hil("run", BUNDLED, *set_args(overrides), "--strategy", "conditioned", "--out", str(out))
    assert result.returncode in (0, 4), result.stderr
    return result.returncode, json.loads((out / "report.json").read_text())["results"]["conditioned"]


def test_a_second_node_answering_is_detected_and_named(tmp_path):
    overrides = faulted({"kind": "forge", "frames": ["Feedback"], "message": "Command", "signals": {"TorqueRef": 1.6},
                         "start_s": 0.05})
    status, result = run(overrides, tmp_path / "o")
    assert status == 4 and "a second node answers the bench" in result["fault"]
    (fault,) = result["faults"]
    assert fault["first_t_s"] == pytest.approx(0.05)
    found = {d["what"]: d for d in fault["detected"]}
    assert found["conflicting"]["by"] == "bench" and found["conflicting"]["first_t_s"] == pytest.approx(0.051)
    assert "fault BAD_FRAMES" in found


def test_corrupted_answers_are_counted_and_never_applied(tmp_path):
    """Three corrupted answers (ticks 100-102): each a bad frame (crc), never applied; lockstep does not wait
    for them (the layer lost those exchanges): the plant holds answer 99's command over [101, 104), as a drive
    does, and three bad frames are within the budget (1 % of 300 periods): the run is complete."""
    overrides = faulted({"kind": "corrupt", "frames": ["Command"], "start_s": 0.1, "duration_s": 0.003, "seed": 1})
    status, result = run(overrides, tmp_path / "o")
    assert status == 0 and result["complete"] and result["fault"] is None
    assert result["timing"]["frame_checks"]["bad"] == {"crc": 3}
    assert result["timing"]["missing_commands"] == 3
    trace = read_trace_csv(tmp_path / "o" / "trace_conditioned.csv")
    assert np.isnan(trace["torque_command_nm"][100:103]).all() and np.isfinite(trace["torque_command_nm"][103])
    assert (trace["torque_applied_nm"][101:104] == trace["torque_command_nm"][99]).all()
    assert trace["torque_applied_nm"][104] == trace["torque_command_nm"][103]
    found = {d["what"]: d["count"] for d in result["faults"][0]["detected"]}
    assert found == {"crc": 3, "command_held": 3}


@pytest.mark.parametrize("body, fault, fault_tick, detected", [
    # the watchdog: more than watchdog_periods (10) exchanges lost in a row: the 11th, tick 110
    ({"kind": "silence", "node": "controller", "start_s": 0.1, "duration_s": 0.02}, "controller timeout", 110,
     {"command_held"}),
    # the first frame frozen keeps its own counter (100); the controller refuses 101.. as repeats
    ({"kind": "freeze_counter", "frames": ["Feedback"], "start_s": 0.1, "duration_s": 0.02}, "controller timeout",
     111, {"command_held"}),
    # the budget: 1 % of 300 periods is 3 bad frames; the 4th, at tick 103, is past it
    ({"kind": "babble", "frame_id": 0x101, "seed": 5, "start_s": 0.1, "duration_s": 0.02}, "bad frames", 103,
     {"crc"}),
    # a forged SpeedReference follows the bench's own next one (every 10 ms, its DBC cycle): the first at tick
    # 100, those of ticks 101-109 with the bench's at 110, past the budget
    ({"kind": "forge", "frames": ["Feedback"], "message": "SpeedReference", "signals": {"SpeedRef": 150.0},
      "start_s": 0.1, "duration_s": 0.02}, "bad frames", 110, {"foreign_sender"}),
])
def test_lockstep_faults_end_where_the_bench_s_rules_say(tmp_path, body, fault, fault_tick, detected):
    status, result = run(faulted(body), tmp_path / "o")
    assert status == 4 and result["fault"].startswith(fault)
    assert result["fault_t_s"] == pytest.approx(fault_tick * PERIOD_S)
    found = {d["what"] for d in result["faults"][0]["detected"]}
    assert found == detected | {"fault " + ("CONTROLLER_TIMEOUT" if fault == "controller timeout" else "BAD_FRAMES")}


def test_lockstep_rides_through_dropped_feedback(tmp_path):
    """30 % of the feedback frames dropped for 20 ms (the seed's draws): each a command held, the run complete,
    and its scores those of the run without the fault (the step is over by 0.1 s: held commands there are
    the settled ones, to the loop's residual)."""
    overrides = faulted({"kind": "drop", "frames": ["Feedback"], "probability": 0.3, "start_s": 0.1,
                         "duration_s": 0.02, "seed": 8})
    status, result = run(overrides, tmp_path / "o")
    drops = int((np.random.default_rng(8).random(20) < 0.3).sum())
    assert status == 0 and result["complete"] and result["fault"] is None
    (fault,) = result["faults"]
    assert fault["injected"] == drops == result["timing"]["missing_commands"]
    assert fault["detected"] == [{"by": "bench", "what": "command_held", "count": drops,
                                  "first_t_s": fault["detected"][0]["first_t_s"]}]


def test_harmless_faults_leave_the_scores_as_they_were(tmp_path):
    """Duplicated answers and a babbling node on a foreign id: counted, and the trace is the one without them.
    Ticks 100-300 are in the windows: 201 babbles of 2 frames, each read before its tick's answer; 200
    duplicates, each read while the bench waits for the next answer (the last one's comes after the run)."""
    clean = {"scenario.duration_s": 0.3}
    overrides = faulted({"kind": "duplicate", "frames": ["Command"], "start_s": 0.1},
                        {"kind": "babble", "frame_id": 0x7F0, "frames_per_period": 2, "start_s": 0.1})
    _, base = run(clean, tmp_path / "clean")
    status, result = run(overrides, tmp_path / "o")
    assert status == 0 and result["complete"] and result["fault"] is None
    assert result["timing"]["duplicate_commands"] == 200
    assert result["timing"]["frame_checks"]["ignored_by_id"] == {"0x7F0": 2 * 201}
    for key in ("rise_time_s", "overshoot", "settling_time_s", "iae"):
        assert result[key] == base[key]
    a, b = (read_trace_csv(d / "trace_conditioned.csv") for d in (tmp_path / "clean", tmp_path / "o"))
    assert np.array_equal(a["speed_rad_s"], b["speed_rad_s"])
    duplicate, babble = result["faults"]
    assert {d["what"] for d in duplicate["detected"]} >= {"duplicate_command"}
    assert {d["what"] for d in babble["detected"]} == {"ignored 0x7F0", "duplicate_command"}  # the same window


def test_a_speed_sensor_offset_moves_the_true_speed_by_it(tmp_path):
    """The PI's integral drives the speed it reads to the reference: with the sensor reading 5 rad/s high, the
    rotor settles 5 rad/s below 100 (to Speed's resolution and the loop's residual at 0.6 s). Nothing on the
    bus shows it: the report says not detected."""
    overrides = faulted({"kind": "sensor_offset", "signal": "Speed", "offset": 5.0, "start_s": 0.2},
                        run={"scenario.duration_s": 0.6})
    status, result = run(overrides, tmp_path / "o")
    assert status == 0
    trace = read_trace_csv(tmp_path / "o" / "trace_conditioned.csv")
    assert trace["speed_rad_s"][-50:] == pytest.approx(95.0, abs=0.05)
    assert result["faults"][0]["detected"] == [] and result["faults"][0]["injected"] == 401


def test_lockstep_runs_with_random_faults_are_identical(tmp_path):
    overrides = faulted({"kind": "sensor_noise", "signal": "Speed", "std": 1.0, "seed": 3},
                        {"kind": "duplicate", "frames": ["Feedback"], "probability": 0.2, "seed": 4})
    for name in ("a", "b"):
        run(overrides, tmp_path / name)
    a, b = (read_trace_csv(tmp_path / n / "trace_conditioned.csv") for n in "ab")
    assert all(np.array_equal(a[c], b[c], equal_nan=True) for c in a)
    assert (tmp_path / "a" / "faults_conditioned.csv").read_text() == (tmp_path / "b" / "faults_conditioned.csv").read_text()
    assert json.loads((tmp_path / "a" / "report.json").read_text())["seed"] == [3, 4]


def test_realtime_rides_through_lost_feedback_as_a_drive_does(tmp_path):
    """Realtime, 30 % of the feedback frames lost for 50 ms: the plant holds its command when an answer is not
    in (detected as command_held) and the watchdog stays quiet (never 10 losses in a row with this seed); the
    losses are the seed's draws, one a tick of the window."""
    overrides = faulted({"kind": "drop", "frames": ["Feedback"], "probability": 0.3, "start_s": 0.1,
                         "duration_s": 0.05, "seed": 8},
                        run={"scenario.duration_s": 0.3, "scenario.watchdog_periods": 10})
    result = run_hil("run", BUNDLED, *set_args(overrides), "--strategy", "conditioned", "--mode", "realtime",
                     "--out", str(tmp_path / "o"))
    report = json.loads((tmp_path / "o" / "report.json").read_text())["results"]["conditioned"]
    drops = np.random.default_rng(8).random(50) < 0.3
    assert not any(drops[i:i + 10].all() for i in range(41))
    (fault,) = report["faults"]
    assert fault["injected"] == drops.sum()
    held = {d["what"]: d for d in fault["detected"]}["command_held"]
    assert held["count"] >= drops.sum()
    assert report["timing"]["missing_commands"] >= drops.sum()
    if report["fault"] is not None:  # only a stall of the machine's own (a busy one) may trip the watchdog
        assert report["fault"].startswith("controller timeout") and result.returncode == 4


def test_faults_act_the_same_against_a_controller_process(namespace, tmp_path):
    """The layer is on the bench's side of the bus: against ``hil controller`` in a process on udp_multicast
    (inside scripts/netns-run), dropped feedback, corrupted answers and a second node answering give the
    trace, the injections and the detections of the same run on the virtual bus with the controller inline
    (three bad frames: the budget's 1 % of 300 periods, not past it).
    On udp the bus returns the second node's frames to the bench itself (the layer does not)."""
    overrides = faulted({"kind": "drop", "frames": ["Feedback"], "probability": 0.3, "start_s": 0.05,
                         "duration_s": 0.02, "seed": 8},
                        {"kind": "corrupt", "frames": ["Command"], "start_s": 0.08, "duration_s": 0.001},
                        {"kind": "forge", "frames": ["Feedback"], "message": "Command", "signals": {"TorqueRef": 0.0},
                         "start_s": 0.2, "duration_s": 0.002})
    _, virtual = run(overrides, tmp_path / "virtual")
    result = run_hil("run", BUNDLED, *set_args(overrides), "--strategy", "conditioned", "-i", "udp_multicast",
                     "--out", str(tmp_path / "udp"), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    udp = json.loads((tmp_path / "udp" / "report.json").read_text())["results"]["conditioned"]
    assert udp["timing"]["frame_checks"]["bad"] == virtual["timing"]["frame_checks"]["bad"] == {"crc": 1,
                                                                                                "conflicting": 2}
    assert udp["faults"] == virtual["faults"]
    a, b = (read_trace_csv(tmp_path / d / "trace_conditioned.csv") for d in ("virtual", "udp"))
    for column in ("speed_rad_s", "torque_command_nm", "torque_applied_nm"):
        assert np.array_equal(a[column], b[column], equal_nan=True), column


# -- properties: any [[faults]] text, any frame through any faults ------------------------------------------

@pytest.fixture(scope="module")
def fault_file(tmp_path_factory):
    return tmp_path_factory.mktemp("fault-properties") / "scenario.toml"


BASE_TEXT = (SCENARIOS / "espina_table2_1khz.toml").read_text()
FAULT_KEYS = sorted({"kind", "start_s", "duration_s", "seed", "probability"}
                    | {key for keys in KIND_KEYS.values() for key in keys})
SPEC_EXAMPLES, LAYER_EXAMPLES = 300, 150


@st.composite
def fault_entries(draw) -> list[dict]:
    """One to three [[faults]] tables: a kind (or junk), a few of all the kinds' keys (or unknown ones), each
    a plausible value, a frame list or junk."""
    entries = []
    for _ in range(draw(st.integers(1, 3))):
        entry = {"kind": draw(st.one_of(st.sampled_from(sorted(KINDS)), junk))}
        for key in draw(st.lists(st.one_of(st.sampled_from(FAULT_KEYS), st.text(min_size=1, max_size=6)),
                                 max_size=6)):
            entry[key] = draw(st.one_of(
                plausible, st.integers(-5, 3000), st.booleans(),
                st.lists(st.sampled_from(["Feedback", "Command", "SpeedReference", "ControllerTelemetry",
                                          "PlantStatus", "BenchControl", "Nope"]), max_size=3),
                st.sampled_from(["Feedback", "Command", "Speed", "TorqueRef", "Counter", "controller", "plant"]),
                st.dictionaries(st.sampled_from(["TorqueRef", "CounterEcho", "Speed", "x"]), plausible, max_size=2),
                junk))
        entries.append(entry)
    return entries


@settings(max_examples=SPEC_EXAMPLES, **LOAD_SETTINGS)
@given(entries=fault_entries())
def test_any_faults_entries_load_or_fail_in_one_line(fault_file, entries):
    text = BASE_TEXT
    for entry in entries:
        text += "\n[[faults]]\n" + "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in entry.items())
    fault_file.write_text(text)
    loaded = loaded_or_one_line(fault_file)
    event("loaded" if isinstance(loaded, ScenarioHead) else "refused")


VALID_FAULTS = [
    {"kind": "drop", "frames": ["Feedback", "Command"], "probability": 0.5},
    {"kind": "delay", "frames": ["Command"], "delay_s": 0.001},
    {"kind": "jitter", "frames": ["Feedback"], "jitter_s": 0.001},
    {"kind": "duplicate", "frames": ["ControllerTelemetry", "Feedback"]},
    {"kind": "reorder", "frames": ["Feedback", "SpeedReference", "Command"], "hold_s": 0.001},
    {"kind": "corrupt", "frames": ["Feedback", "Command", "ControllerTelemetry"], "bits": 9},
    {"kind": "freeze_counter", "frames": ["Feedback", "Command"]},
    {"kind": "silence", "node": "plant", "probability": 0.3},
    {"kind": "babble", "frame_id": 0x101, "frames_per_period": 2, "dlc": 3},
    {"kind": "out_of_range", "frames": ["Command"], "signal": "TorqueRef", "value": 1e9},
    {"kind": "forge", "frames": ["Feedback", "Command"], "message": "Command"},
    {"kind": "sensor_noise", "signal": "Speed", "std": 1e6},
    {"kind": "sensor_quantisation", "signal": "Iq", "step": 1e-9},
]
frames_on_any_id = st.builds(
    lambda frame_id, extended, data, remote: can.Message(arbitration_id=frame_id, is_extended_id=extended,
                                                         data=data, is_remote_frame=remote),
    st.one_of(st.sampled_from([0x10, 0x20, 0xF0, 0x100, 0x101, 0x180]), st.integers(0, 0x7FF)),
    st.booleans(), st.binary(max_size=8), st.booleans())


@settings(max_examples=LAYER_EXAMPLES, **LOAD_SETTINGS)
@given(faults=st.lists(st.sampled_from(VALID_FAULTS), min_size=1, max_size=4),
       steps=st.lists(st.tuples(st.booleans(), frames_on_any_id, st.integers(-1, 400)), max_size=30))
def test_any_frame_through_any_faults_is_passed_on_never_raised(faults, steps):
    """Whatever the frames (any id, length, payload, remote or not) and the faults, the layer raises nothing,
    and everything it sends or delivers is a frame."""
    p = Pair(load_scenario(BUNDLED, {"faults": faults}))
    try:
        for outgoing, msg, tick in steps:
            p.tick = tick
            if outgoing:
                p.layer.send(msg)
            else:
                p.node.send(msg)
            while (got := p.layer.recv(timeout=0)) is not None:
                assert isinstance(got, can.Message)
        for msg in drain(p.node):
            assert isinstance(msg, can.Message)
    finally:
        p.close()
