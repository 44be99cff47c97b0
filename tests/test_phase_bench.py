"""Ghoshal & John's scenarios end to end in one process: the runner, the RL load (or the stimulus)
and the reference phase controllers inline, every frame through python-can's virtual bus.

The independent references: the laws themselves run without a bus (the
frames may only quantise: 1 mA, 1 mV, 10 mV), the integer arithmetic of the
16-bit word (where it must roll over), the exact z-domain response of the
realisation (11)-(13), and the closed-loop phasor of a proportional
controller on the zero-order-held RL load with one period of delay.
"""

from __future__ import annotations

import cmath
import json
import math

import can
import numpy as np
import pytest
from scipy.signal import lfilter

from harness.bench import run_scenario
from harness.wire.bus import BusOptions
from harness import resources
from harness.wire.codec import Codec
from harness.controllers.current import PhaseCurrentController
from harness.controllers.current.arithmetic import FixedPoint
from harness.analysis.ac import harmonic_phasors
from harness.kinds.phase_current.layout import COLUMNS as PHASE_COLUMNS
from harness.kinds.phase_current.scores import PHASE_METRIC_UNITS
from harness.record.trace import read_trace_csv
from harness.kinds import load_scenario
from harness.reproduce.ghoshal_closed_forms import p_loop_current_ratio

from conftest import SCENARIOS

pytestmark = pytest.mark.bus

GHOSHAL = sorted(p.stem for p in SCENARIOS.glob("ghoshal_*.toml"))
TELEMETRY_V = 0.001        # PhaseControllerTelemetry resolution
COMMAND_V = 0.02           # PhaseVoltageCommand resolution


def quiet(_line: str) -> None:
    pass


def run(name, out, strategies=None, overrides=None):
    scenario = load_scenario(name, overrides)
    report = run_scenario(scenario, strategies or list(scenario.strategies), out, BusOptions(), "auto",
                          progress=quiet)
    return scenario, json.loads(json.dumps(report))


def test_every_figure_has_a_scenario():
    assert GHOSHAL == ["ghoshal_fig10_pr_method1", "ghoshal_fig12_pr_method2", "ghoshal_fig13_current_tracking",
                       "ghoshal_fig13_realtime_1khz", "ghoshal_fig13_saturating", "ghoshal_fig2_pi_rollover", "ghoshal_fig4_pi_conditional", "ghoshal_fig6_pi_tracking",
                       "ghoshal_fig7_pr_frequency_response", "ghoshal_pi_error_reversal", "ghoshal_pr_windup"]
    for name in GHOSHAL:
        scenario = load_scenario(name)
        text = scenario.path.read_text()
        assert scenario.kind in ("open_loop", "phase_current")
        if scenario.open_loop:
            assert "Open loop: no plant" in text     # the scenario file says so


@pytest.fixture(scope="module")
def fig2(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig2")
    scenario, report = run("ghoshal_fig2_pi_rollover", out)
    return scenario, report, out


def test_fig2_rolls_over_at_the_sample_the_word_predicts(fig2):
    scenario, report, out = fig2
    fixed = report["results"]["pi_fixed"]
    a = FixedPoint(scenario.controller.fixed_point)
    gains, period_s = scenario.controller.gains, scenario.control_period_s
    e_code = a.from_volts(1.25)
    proportional = (a.coefficient(gains.kp) * e_code) >> 16
    increment = (a.coefficient(gains.ki_per_s * period_s) * e_code) >> 16
    wrap_tick = (a.format.max_code - proportional) // increment + 1
    assert fixed["first_rollover_s"] == pytest.approx(wrap_tick * period_s, abs=1e-12)
    assert fixed["rollovers"] == 1 and report["results"]["pi_float"]["rollovers"] == 0
    assert fixed["peak_output_v"] == pytest.approx(a.format.max_code * a.format.lsb_v, abs=TELEMETRY_V)
    assert report["kind"] == "open_loop" and set(PHASE_METRIC_UNITS) <= set(fixed)
    assert "## Fig. 2" in (out / "report.md").read_text()


def test_fig2_trace_is_the_law_itself_through_the_frames(fig2):
    """What the bench recorded is the law run without a bus, to the frames' resolution."""
    scenario, _, out = fig2
    trace = read_trace_csv(out / "trace_pi_fixed.csv")
    assert list(trace) == list(PHASE_COLUMNS)
    controller = PhaseCurrentController("pi_fixed", scenario.controller)
    direct = [controller.update((2.5, 2.5, 2.5), (0.0, 0.0, 0.0)) for _ in range(len(trace["t_s"]))]
    np.testing.assert_allclose(trace["ea_v"], 1.25, rtol=0, atol=1e-12)   # 2.5 A of reference = 1.25 V of error
    np.testing.assert_allclose(trace["ya_v"], [o[0][0].unsaturated_v for o in direct], rtol=0, atol=TELEMETRY_V / 2)
    np.testing.assert_allclose(trace["va_command_v"], [o[1][0] for o in direct], rtol=0, atol=COMMAND_V / 2)
    frames = list(can.LogReader(str(out / "frames_pi_fixed.blf")))
    codec = Codec(resources.dbc_path())
    # START's acknowledgement and one answer a tick
    assert sum(f.arbitration_id == codec.frame("PhaseVoltageCommand").frame_id for f in frames) == len(trace["t_s"]) + 1


def test_lockstep_phase_runs_are_deterministic(tmp_path):
    traces = []
    for name in ("one", "two"):
        run("ghoshal_fig12_pr_method2", tmp_path / name, ["pr_method2_fixed"], {"scenario.duration_s": 0.05})
        traces.append((tmp_path / name / "trace_pr_method2_fixed.csv").read_bytes())
    assert traces[0] == traces[1]


def test_fig7_outputs_are_the_realisation_of_what_the_controller_saw(tmp_path):
    """The bench's y is the transfer function of (11)-(13), Kp + Ki T (1 - z^-1) / (1 - (2 - (wT)^2) z^-1 + z^-2),
    applied (scipy's lfilter) to the e the bench recorded (what the controller computed from the frames),
    to the telemetry's resolution; the fitted gains are those of the same function at each tone (the fit
    itself is tested on synthetic data in test_phase_scoring). The 16-bit controller is compared with the
    law run on the same e without a bus: the frames change nothing."""
    scenario, report = run("ghoshal_fig7_pr_frequency_response", tmp_path, ["pr_float", "pr_fixed"],
                           {"scenario.duration_s": 1.2, "stimulus.dwell_s": 0.1})
    gains, period_s = scenario.controller.gains, scenario.control_period_s
    b = gains.resonant_rad_s * period_s
    ki_t = gains.ki_per_s * period_s
    for strategy in ("pr_float", "pr_fixed"):
        trace = read_trace_csv(tmp_path / f"trace_{strategy}.csv")
        if strategy == "pr_float":
            expected = gains.kp * trace["ea_v"] + lfilter([ki_t, -ki_t], [1.0, -(2 - b * b), 1.0], trace["ea_v"])
        else:
            law = PhaseCurrentController(strategy, scenario.controller).phases[0]
            expected = np.array([law.update(e).unsaturated_v for e in trace["ea_v"]])
        np.testing.assert_allclose(trace["ya_v"], expected, rtol=0, atol=TELEMETRY_V / 2 + 1e-9)
    rows = report["results"]["pr_float"]["frequency_response"]
    assert [r["omega_rad_s"] for r in rows] == list(scenario.waveform.omegas_rad_s)


def test_fig13_tracks_4_a_rms_with_zero_steady_state_error(tmp_path):
    scenario, report = run("ghoshal_fig13_current_tracking", tmp_path, ["pr_method2_fixed", "pr_method2_float"])
    load = scenario.load
    needed_v = 4.0 * math.sqrt(2) * abs(load.impedance_ohm(314.0))        # 248 V of the bus's 300 V
    for strategy in ("pr_method2_fixed", "pr_method2_float"):
        result = report["results"][strategy]
        assert result["reference_amplitude_a"] == pytest.approx(4.0 * math.sqrt(2), rel=1e-4)
        assert abs(result["amplitude_error_pct"]) < 0.1 and abs(result["phase_error_deg"]) < 0.1
        assert result["current_thd_pct"] < 0.5 and result["saturated_time_s"] == 0
        # y's fundamental is the voltage that drives the measured current through the held load, one period
        # early: i[k+1] = a i[k] + (1 - a)/R v[k] gives V = I (z - a) R / (1 - a), and y = z V / (V per V of y);
        # the telemetry's 1 mV and the command's 10 mV average out to below 1e-4 over five cycles
        trace = read_trace_csv(tmp_path / f"trace_{strategy}.csv")
        window = trace["t_s"] >= scenario.duration_s - 5 * 2 * math.pi / 314.0
        current = harmonic_phasors(trace["t_s"][window], trace["ia_a"][window], 314.0, 1)[0]
        output = harmonic_phasors(trace["t_s"][window], trace["ya_v"][window], 314.0, 1)[0]
        a = math.exp(-scenario.control_period_s / load.time_constant_s)
        z = cmath.exp(1j * 314.0 * scenario.control_period_s)
        volts_per_output_v = scenario.controller.phase_voltage_v(1.0)
        predicted = current * (z - a) * load.resistance_ohm / (1 - a) * z / volts_per_output_v
        assert output == pytest.approx(predicted, rel=1e-4)
        assert result["output_fundamental_v"] == pytest.approx(abs(predicted), rel=1e-4)
        assert abs(predicted) * volts_per_output_v == pytest.approx(needed_v, rel=0.01)  # about V / |Z|


def test_windup_method1_leaves_the_proportional_loop_and_method2_recovers(tmp_path):
    scenario, report = run("ghoshal_pr_windup", tmp_path)
    results = report["results"]
    # the plain PR winds up: in 16 bits it rolls over, in float it stays saturated after the drop
    assert results["pr_fixed"]["rollovers"] > 0 and results["pr_float"]["rollovers"] == 0
    assert results["pr_float"]["saturation_end_s"] > 0.05
    assert results["pr_method2_fixed"]["saturation_end_s"] < results["pr_float"]["saturation_end_s"]
    for strategy in ("pr_fixed", "pr_float", "pr_method2_fixed"):      # all track the 3 A rms in the end
        assert abs(results[strategy]["amplitude_error_pct"]) < 0.5
    # Method 1 withdrew its resonant part: a P loop, whose phasor is known in closed form
    ratio = p_loop_current_ratio(scenario, scenario.controller.gains.kp, 314.0)
    method1 = results["pr_method1_fixed"]
    assert method1["current_amplitude_a"] / method1["reference_amplitude_a"] == pytest.approx(abs(ratio), rel=0.005)
    assert method1["phase_error_deg"] == pytest.approx(math.degrees(cmath.phase(ratio)), abs=0.3)
    assert method1["peak_output_v"] <= scenario.controller.gains.output_limit_v + TELEMETRY_V


def test_pi_reversal_leaves_saturation_when_the_closed_form_says(tmp_path):
    """Float PI: x = Ki E t_r at the reversal; y = x - Kp E - Ki E t falls to Y_max after
    (Ki E t_r - Kp E - Y_max) / (Ki E), rounded up to the next sample."""
    scenario, report = run("ghoshal_pi_error_reversal", tmp_path)
    gains, period_s, e = scenario.controller.gains, scenario.control_period_s, 1.25
    reversal_s = scenario.scoring.event_time_s
    exit_s = (gains.ki_per_s * e * reversal_s - gains.kp * e - gains.output_limit_v) / (gains.ki_per_s * e)
    results = report["results"]
    assert results["pi_float"]["saturation_exit_s"] == pytest.approx(math.ceil(exit_s / period_s) * period_s,
                                                                      abs=period_s)
    # tracking sat at Y_ss = 6.25 V (eq (9)) when the error reversed; y = x - Kp E = 2.925 V at once
    assert results["pi_tracking_fixed"]["saturated_time_s"] > 0.3
    assert results["pi_tracking_fixed"]["saturation_exit_s"] == 0.0
    assert results["pi_conditional_fixed"]["peak_output_v"] <= gains.output_limit_v   # never beyond (Fig. 4)
    # the 16-bit PI rolled over before the reversal came, and sat at the wrong rail under a positive error
    fixed = results["pi_fixed"]
    assert fixed["rollovers"] >= 1 and fixed["first_rollover_s"] < reversal_s


def test_fig6_tracking_settles_at_eq9(tmp_path):
    _, report = run("ghoshal_fig6_pi_tracking", tmp_path, ["pi_tracking_float"])
    assert report["results"]["pi_tracking_float"]["final_output_v"] == pytest.approx(5.0 + 1.25 / 1.0,
                                                                                     abs=TELEMETRY_V)


def test_the_phase_node_answers_and_start_rearms_method1():
    """PhaseControllerNode on a virtual bus, frame by frame: START acknowledged RUNNING, each PhaseCurrents
    answered by telemetry then the command (counter echoed), and a second START (Fig. 9's "manual
    reset") brings Method 1's withdrawn resonant part back."""
    from harness.wire.bus import open_bus
    from harness.kinds.phase_current.node import PhaseControllerNode

    scenario = load_scenario("ghoshal_fig10_pr_method1")
    codec = Codec(resources.dbc_path())
    options = BusOptions(interface="virtual", channel="phase-node-test").resolved()
    bench = open_bus(options)
    node_bus = open_bus(options, PhaseControllerNode.accepted_frames(codec))
    try:
        controller = PhaseCurrentController("pr_method1_fixed", scenario.controller)
        node = PhaseControllerNode(node_bus, codec, controller)
        running = codec.choice("PhaseVoltageCommand", "ControllerState", "RUNNING")

        def start(sequence: int) -> dict:
            command = codec.choice("BenchControl", "BenchCommand", "START")
            bench.send(codec.frame("BenchControl").encode({"BenchCommand": command, "ControlPeriod": scenario.control_period_us,
                                                   "Sequence": sequence}))
            node.pump(node_bus.queue.qsize)
            answer = codec.frame("PhaseVoltageCommand").accept(bench.recv(timeout=1))  # its CRC checked
            del answer["Crc"]
            return answer

        assert start(7) == pytest.approx({"Va": 0, "Vb": 0, "Vc": 0, "ControllerState": running, "CounterEcho": 7})
        for k in range(3000):   # 10 A of error = 5 V: y leaves the +-2.5 V range, Method 1 withdraws
            bench.send(codec.frame("PhaseCurrentReference").encode({"IaRef": 10.0, "IbRef": 0.0, "IcRef": 0.0, "Sequence": k & 0xFF}))
            bench.send(codec.frame("PhaseCurrents").encode({"Ia": 0.0, "Ib": 0.0, "Ic": 0.0, "Counter": k & 0xFF}))
            node.pump(node_bus.queue.qsize)
            telemetry = codec.frame("PhaseControllerTelemetry").decode(bench.recv(timeout=1))
            command = codec.frame("PhaseVoltageCommand").decode(bench.recv(timeout=1))
            assert telemetry["CounterEcho"] == command["CounterEcho"] == k & 0xFF
        assert controller.phases[0].withdrawn and not controller.phases[1].withdrawn
        assert telemetry["OutputA"] == pytest.approx(0.8 * 5.0, abs=TELEMETRY_V)      # y = Kp e, saturated
        assert command["Va"] == pytest.approx(2.5 / 5.0 * 300.0, abs=COMMAND_V)         # y' = 2.5 V = 150 V
        assert telemetry["Law"] == 4 and telemetry["FixedPoint"] == 1
        start(8)
        assert not controller.phases[0].withdrawn
    finally:
        bench.shutdown()
        node_bus.shutdown()
