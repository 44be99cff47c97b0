"""The protections a real drive has (issue 11): over-speed and over-current trips (a state that is not finite
trips too, and ends the run), and a command beyond what the plant can apply clipped, refused or a fault as
the scenario's ``bad_command`` says. In process, over python-can's virtual bus."""

from __future__ import annotations

import math
import threading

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
BAD_FROM, BAD_UNTIL, BAD_TORQUE_NM = 20, 30, 50.0  # the 50 N.m, at counters 20..29
#: what the plant reads of it: 50 N.m in TorqueRef's 1e-5 N.m steps
ON_THE_BUS_NM = CODEC.frame("Command").decode(
    CODEC.frame("Command").encode({"TorqueRef": BAD_TORQUE_NM, "ControllerState": 1, "CounterEcho": 0}))["TorqueRef"]


def quiet(_line: str) -> None:
    pass


class OutOfRangeNode(SpeedControllerNode):
    """The reference controller, but for ticks 20-29, when it commands 50 N.m (the drive's limit is 1.6)."""

    def _on_feedback(self, feedback):
        telemetry, command = super()._on_feedback(feedback)
        if BAD_FROM <= feedback["Counter"] < BAD_UNTIL:
            values = CODEC.frame("Command").decode(command)
            del values["Crc"]
            command = CODEC.frame("Command").encode({**values, "TorqueRef": BAD_TORQUE_NM})
        return [telemetry, command]


def run(node_class, scenario, out, channel: str) -> dict:
    options = BusOptions(interface="virtual", channel=channel)
    bus = open_bus(options, node_class.accepted_frames(CODEC))
    node = node_class(bus, CODEC, SpeedLoopController.from_settings("conditioned", scenario.controller), 3,
                      scenario.control_period_s)
    stop = threading.Event()
    thread = threading.Thread(target=node.serve, kwargs={"exit_on_stop": True, "stop": stop}, daemon=True)
    thread.start()
    try:
        return run_scenario(scenario, ["conditioned"], out, options, "external", progress=quiet)["results"]["conditioned"]
    finally:
        stop.set()
        thread.join(timeout=10)
        bus.shutdown()


@pytest.mark.parametrize("policy", ["clip", "refuse", "fault"])
def test_a_command_beyond_the_torque_limit_is_counted_and_handled_as_the_scenario_says(policy, tmp_path):
    """The issue: 50 N.m became 1.6 N.m without a word. Each bad command is counted; ``clip`` lets the
    drive's limiter apply +1.6 N.m (the iq limit, eq (3): 1.6 / (1.5 P lambda_m) = 5.80 A), ``refuse``
    holds the last good command, ``fault`` latches BAD_COMMAND at the first and applies zero torque."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01, "scenario.bad_command": policy})
    result = run(OutOfRangeNode, scenario, tmp_path, f"protections-{policy}")
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    applied, iq_ref = trace["torque_applied_nm"], trace["iq_ref_a"]
    bad = slice(BAD_FROM + 1, BAD_UNTIL + 1)  # one period of command delay
    if policy == "fault":
        assert result["timing"]["bad_commands"] == 1
        assert result["fault"].startswith(f"bad command: {ON_THE_BUS_NM!r} is beyond what the plant can apply at "
                                          "t = 0.0021 s (tick 21)")
        assert (applied[BAD_FROM + 1:-1] == 0.0).all()
        return
    assert result["complete"] and result["fault"] is None
    assert result["timing"]["bad_commands"] == BAD_UNTIL - BAD_FROM
    if policy == "clip":
        assert (applied[bad] == ON_THE_BUS_NM).all()
        np.testing.assert_allclose(iq_ref[bad], 1.6 / (1.5 * 4 * 0.046), rtol=1e-12)
    else:
        assert (applied[bad] == applied[BAD_FROM]).all() and abs(applied[BAD_FROM]) <= 1.6


def test_over_current_trips_at_the_first_tick_beyond_the_limit(tmp_path):
    """With the trip lowered to 3 A (the step drives iq to its 5.8 A limit), the fault latches at the first
    tick whose |i_dq| exceeds 3 A in the same run without the trip, and zero torque follows."""
    short = {"scenario.duration_s": 0.01}
    clean = run(SpeedControllerNode, load_scenario("espina_table2_no_load", short), tmp_path / "clean",
                "protections-clean")
    assert clean["fault"] is None
    reference = read_trace_csv(tmp_path / "clean" / "trace_conditioned.csv")
    first = int(np.argmax(np.hypot(reference["iq_a"], reference["id_a"]) > 3.0))
    tripped = load_scenario("espina_table2_no_load", {**short, "plant.limits.overcurrent_a": 3.0})
    result = run(SpeedControllerNode, tripped, tmp_path / "tripped", "protections-trip")
    assert result["fault"].startswith("over-current: |i_dq| ") and " A beyond 3 A at t = " in result["fault"]
    assert round(result["fault_t_s"] / 1e-4) == first
    trace = read_trace_csv(tmp_path / "tripped" / "trace_conditioned.csv")
    assert (trace["torque_applied_nm"][first:-1] == 0.0).all()


def test_a_state_that_is_not_finite_trips_and_ends_the_run(tmp_path):
    """The issue: an inertia of 1e-300 blew the integration up, NaN reached the encoder ("cannot convert
    float NaN to integer") and the overspeed trip never fired on NaN. Now the trip fires on the first
    state that is not finite and the run ends there, its trace kept."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.01, "plant.motor.inertia_kg_m2": 1e-300})
    result = run(SpeedControllerNode, scenario, tmp_path, "protections-nan")
    assert not result["complete"]
    assert result["error"].startswith("the plant's state is not finite at tick ")
    assert result["fault"].startswith("the plant's state is not finite (speed ")
    trace = read_trace_csv(tmp_path / "trace_conditioned.csv")
    assert np.isfinite(trace["speed_rad_s"]).all() and len(trace["speed_rad_s"]) == round(result["fault_t_s"] / 1e-4)
    assert not math.isnan(result["fault_t_s"])


def test_a_realtime_run_whose_timing_was_not_held_says_so_and_exits_5(tmp_path):
    """The issue: a realtime run with 300 of 300 overruns was marked complete with no warning. A plant that
    needs more than a period for each period's work (500 RK4 sub-steps of 2 us for each 1 ms: several ms on
    any machine) overruns every period; past the scenario's budget the run is marked so, and hil exits 5.
    Without a budget it only warns."""
    import json

    from conftest import run_hil

    slow = ["espina_table2_1khz", "--set", "scenario.duration_s=0.05", "--set", "scenario.watchdog_periods=100000",
            "--set", "plant.integration.max_substep_s=2e-6"]
    result = run_hil("run", *slow, "--strategy", "conditioned", "--mode", "realtime", "--no-rrd",
                     "--out", str(tmp_path / "warned"))
    assert result.returncode == 0, result.stderr
    assert "hil: warning: conditioned: " in result.stderr and "periods overran" in result.stderr
    result = run_hil("run", *slow, "--set", "scenario.max_overruns_pct=1", "--strategy", "conditioned", "--mode",
                     "realtime", "--no-rrd", "--out", str(tmp_path / "budgeted"))
    assert result.returncode == 5, result.stderr
    timing = json.loads((tmp_path / "budgeted" / "report.json").read_text())["results"]["conditioned"]["timing"]
    assert timing["held"] is False and timing["not_held"].endswith("periods overran, more than 1 %")
    assert "hil: error: the timing was not held: conditioned: " in result.stderr
