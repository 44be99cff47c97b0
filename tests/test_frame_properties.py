"""Any frame on any id at any time is counted or applied, never an exception (issue 11).

Hypothesis, derandomized (the same examples every run, no example database):

* ``CODEC_EXAMPLES`` frames (any id, either format, remote or not, classic or FD, any length and bytes, and
  the bench's own frames with bits flipped or cut short) through every message's ``accept`` and the codec's
  ``describe``: values, or a ``FrameError``;
* ``NODE_EXAMPLES`` sequences of up to 40 such frames into a running reference controller node, each kind
  of loop: nothing raises, and the node still answers the next good feedback frame;
* ``RUN_EXAMPLES`` lockstep runs of Table II's step (100 periods) against the reference controller, which
  puts up to 6 such frames on the bus before its answers at ticks hypothesis picks (junk on the answer's
  own id is the controller's answer with one or two bits flipped, or cut short; see
  :func:`junk_beside`): the run completes, the plant never applies any of them (speed and torques are the
  clean run's, bit for bit), and every frame is counted as what it is.
"""

from __future__ import annotations

import threading

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness import resources
from harness.bench import run_scenario
from harness.controllers.current import PhaseCurrentController
from harness.controllers.speed import SpeedLoopController
from harness.errors import FrameError
from harness.kinds import load_scenario
from harness.kinds.phase_current.node import PhaseControllerNode
from harness.kinds.speed_loop.node import SpeedControllerNode
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions, open_bus
from harness.wire.codec import Codec

pytestmark = pytest.mark.bus

CODEC_EXAMPLES, NODE_EXAMPLES, RUN_EXAMPLES = 400, 60, 25
SETTINGS = dict(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
CODEC = Codec(resources.dbc_path())
BENCH_IDS = sorted({CODEC.frame(m.name).frame_id for m in CODEC.database.messages})


def message(arbitration_id: int, extended: bool, remote: bool, fd: bool, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, is_remote_frame=remote and not fd,
                       is_fd=fd, data=b"" if remote and not fd else data, dlc=len(data), check=False)


def good_frames() -> st.SearchStrategy[can.Message]:
    """One of the bench's frames, well formed, with values anywhere in (and beyond) their range."""
    def build(name: str, fractions: list[float]) -> can.Message:
        frame = CODEC.frame(name)
        values = {}
        for signal, fraction in zip(frame.signal_names, fractions):
            low, high = frame.bounds(signal)
            values[signal] = low + fraction * (high - low)
        return frame.encode(values)

    names = st.sampled_from([m.name for m in CODEC.database.messages])
    return st.builds(build, names, st.lists(st.floats(-0.2, 1.2), min_size=10, max_size=10))


def damaged(msg: can.Message, flips: list[int], cut: int | None) -> can.Message:
    data = bytearray(msg.data)
    for bit in flips:
        data[bit // 8 % len(data)] ^= 1 << (bit % 8)
    if cut is not None:
        data = data[:cut]
    return message(msg.arbitration_id, msg.is_extended_id, False, False, bytes(data))


def any_frames(fd: bool = True) -> st.SearchStrategy[can.Message]:
    """Any frame; with ``fd`` CAN FD frames too (the bench's buses are classic: a node cannot send them)."""
    ids = st.one_of(st.sampled_from(BENCH_IDS), st.integers(0, 0x7FF))
    raw = st.builds(lambda i, ext, remote, data: message(i, ext, remote, False, data), ids, st.booleans(),
                    st.booleans(), st.binary(max_size=8))
    fd_frames = st.builds(lambda i, data: message(i, False, False, True, data), ids,
                   st.sampled_from([12, 16, 20, 24, 32, 48, 64]).flatmap(lambda n: st.binary(min_size=n, max_size=n)))
    hurt = st.builds(damaged, good_frames(), st.lists(st.integers(0, 63), max_size=3),
                     st.one_of(st.none(), st.integers(0, 7)))
    return st.one_of(raw, hurt, good_frames(), *([fd_frames] if fd else []))


@settings(max_examples=CODEC_EXAMPLES, **SETTINGS)
@given(any_frames())
def test_any_frame_decodes_or_is_refused_by_every_message(msg):
    for m in CODEC.database.messages:
        frame = CODEC.frame(m.name)
        try:
            values = frame.accept(msg)
        except FrameError:
            continue
        assert msg.arbitration_id == frame.frame_id and set(values) == set(frame.signal_names)
    assert isinstance(CODEC.describe(msg), str)


def speed_node(bus):
    scenario = load_scenario("espina_table2_no_load")
    controller = SpeedLoopController.from_settings("conditioned", scenario.controller)
    return SpeedControllerNode(bus, CODEC, controller, 3, scenario.control_period_s)


def phase_node(bus):
    scenario = load_scenario("ghoshal_fig13_current_tracking")
    return PhaseControllerNode(bus, CODEC, PhaseCurrentController("pr_method2_fixed", scenario.controller))


NODES = {"speed_loop": (speed_node, "Feedback", {"Speed": 1.0, "Iq": 0.0, "Id": 0.0}, 100),
         "phase_current": (phase_node, "PhaseCurrents", {"Ia": 0.1, "Ib": 0.0, "Ic": -0.1}, 100)}


@pytest.mark.parametrize("kind", sorted(NODES))
@settings(max_examples=NODE_EXAMPLES, **SETTINGS)
@given(frames=st.lists(any_frames(), max_size=40))
def test_any_frames_into_a_running_node_never_stop_it(kind, frames):
    make, feedback_name, feedback_values, period_us = NODES[kind]
    options = BusOptions(interface="virtual", channel=f"properties-{kind}")
    node_bus, bench = open_bus(options), open_bus(options)
    try:
        node = make(node_bus)
        start = CODEC.frame("BenchControl").encode({"BenchCommand": 2, "ControlPeriod": period_us, "Sequence": 1})
        node.handle(start)
        for msg in frames:
            node.handle(msg)
        while bench.recv(timeout=0) is not None:
            pass
        node.handle(start)  # whatever the junk did (a STOP, a reference), START makes it run again
        node.handle(CODEC.frame(feedback_name).encode({**feedback_values, "Counter": 200}))
        answers = [CODEC.frame_for(m).name for m in iter(lambda: bench.recv(timeout=0), None)]
        assert answers[-1] == node.roles.answer and len(answers) >= 2
    finally:
        node_bus.shutdown()
        bench.shutdown()


class JunkNode(SpeedControllerNode):
    """The reference controller; before its answer at some ticks it sends the junk given for them."""

    junk: dict[int, list[can.Message]] = {}

    def _on_feedback(self, feedback):
        frames = super()._on_feedback(feedback)
        return [*junk_beside(frames[-1], self.junk.get(int(feedback["Counter"]), [])), *frames]


def junk_beside(answer: can.Message, junk: list[can.Message]) -> list[can.Message]:
    """The junk for one tick. On the answer's own id (or the telemetry's, which carries no CRC and is only
    recorded) a random frame could by chance be a good one, so there the junk is the controller's answer
    with one or two bits flipped (a CRC-8 catches every such error) or cut short."""
    out = []
    for n, msg in enumerate(junk):
        if msg.arbitration_id in (answer.arbitration_id, CODEC.frame("ControllerTelemetry").frame_id):
            msg = damaged(answer, [n * 7 % 64, *([n * 13 % 64 + 1] if n % 2 else [])], 5 if n % 3 == 2 else None)
        out.append(msg)
    return out


def run_with_junk(junk: dict[int, list[can.Message]], scenario, out, channel: str) -> dict:
    options = BusOptions(interface="virtual", channel=channel)
    bus = open_bus(options, JunkNode.accepted_frames(CODEC))
    node = JunkNode(bus, CODEC, SpeedLoopController.from_settings("conditioned", scenario.controller), 3,
                    scenario.control_period_s)
    node.junk = junk
    stop = threading.Event()
    thread = threading.Thread(target=node.serve, kwargs={"exit_on_stop": True, "stop": stop}, daemon=True)
    thread.start()
    try:
        report = run_scenario(scenario, ["conditioned"], out, options, "external", progress=lambda _: None)
    finally:
        stop.set()
        thread.join(timeout=10)
        bus.shutdown()
    return report["results"]["conditioned"]


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    """Table II's step for 100 periods, with a budget that never trips (every junk frame is counted)."""
    folder = tmp_path_factory.mktemp("junk")
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01, "scenario.bad_frames_pct": 100,
                                                       "scenario.bad_frames_in_a_row": 1000})
    result = run_with_junk({}, scenario, folder / "clean", "junk-clean")
    assert result["complete"]
    return scenario, read_trace_csv(folder / "clean" / "trace_conditioned.csv")


@settings(max_examples=RUN_EXAMPLES, **SETTINGS)
@given(junk=st.dictionaries(st.integers(0, 99), st.lists(any_frames(fd=False), min_size=1, max_size=6), max_size=8))
def test_junk_on_the_bus_is_counted_and_never_applied(clean_run, tmp_path_factory, junk):
    scenario, clean = clean_run
    out = tmp_path_factory.mktemp("junk-run")
    result = run_with_junk(junk, scenario, out, "junk-run")
    assert result["complete"] and result["fault"] is None, result
    trace = read_trace_csv(out / "trace_conditioned.csv")
    for column in ("speed_rad_s", "torque_applied_nm", "torque_command_nm", "iq_a"):
        np.testing.assert_array_equal(trace[column], clean[column], err_msg=column)
    checks = result["timing"]["frame_checks"]
    # each junk frame is counted once: it comes before the answer the plant waits for
    assert checks["bad_total"] + sum(checks["ignored_by_id"].values()) == sum(len(f) for f in junk.values())
