"""Ghoshal and John beyond the figures on main (issue 15 item 6), through the real bench in lockstep:
Fig. 13 with a demand that saturates, eq (9) over a sweep of K_lim in floating point and in the 16-bit
datapath, and Method 2's distortion against input size and limit (the text after Fig. 12).

The independent references: the closed-loop phasor of a proportional controller on the zero-order-held RL
load with one period of delay (what Method 1 is once withdrawn, Fig. 9), eq (9) and the integer arithmetic
of the 16-bit word (its dead band), the homogeneity of the floating-point law, and the paper's own words.
The study's closed forms (harness/reproduce/ghoshal_closed_forms.py) are checked against the numbers
docs/decisions.md gives.
"""

from __future__ import annotations

import cmath
import math

import pytest

from harness.api import Bench, load_scenario
from harness.controllers.current.arithmetic import FixedPoint
from harness.reproduce import ghoshal_closed_forms as closed

from conftest import SCENARIOS

pytestmark = pytest.mark.bus

SATURATING = SCENARIOS / "ghoshal_fig13_saturating.toml"
TELEMETRY_V = 0.001        # PhaseControllerTelemetry.OutputA's resolution: y recorded within half of it
CURRENT_A = 0.001          # PhaseCurrents' resolution
ERROR_V = 1.25             # Figs. 2-6


def bench(tmp_path) -> Bench:
    return Bench(tmp_path, rrd=False, page=False)


@pytest.fixture(scope="module")
def saturating(tmp_path_factory):
    return bench(tmp_path_factory.mktemp("saturating")).compare(SATURATING)


def test_the_saturating_variant_cannot_be_driven_even_by_a_square_wave():
    """The scenario's reason (its comments): 4 A rms needs 248 V a phase; a 360 V bus gives 180 V, and even
    a square wave of 180 V has a fundamental of 4/pi x 180 = 229 V."""
    scenario = load_scenario(SATURATING)
    peak_a = math.sqrt(2) * scenario.waveform.amplitude.initial          # [reference] is in A rms
    needed_v = peak_a * abs(scenario.load.impedance_ohm(scenario.waveform.omega_rad_s))
    limit_v = scenario.load.phase_voltage_limit_v
    assert needed_v == pytest.approx(4 * math.sqrt(2) * abs(complex(35, 314 * 0.084)))
    assert limit_v == 180.0 and 4 / math.pi * limit_v < needed_v < 4 / math.pi * 200.0   # 400 V would reach it
    # the controller's limit is the whole bus: Y_max = 5 V commands Vdc / 2
    assert scenario.controller.phase_voltage_v(scenario.controller.gains.output_limit_v) == pytest.approx(limit_v)


def test_methods_1_and_2_differ_from_the_plain_pr_when_the_demand_saturates(saturating):
    results = {name: result.scores for name, result in saturating.results.items()}
    plain_fixed, plain_float = results["pr_fixed"], results["pr_float"]
    method1, method2 = results["pr_method1_fixed"], results["pr_method2_fixed"]
    # Section III-A, eq (14): the sustained error winds the plain PR up; its 16-bit word rolls over
    assert plain_fixed.rollovers >= 1 and plain_float.rollovers == 0
    assert plain_float.telemetry_clipped_time_s > 0           # y beyond the frame's +-32.767 V
    # Fig. 11: Method 2's y stays within an excess E / K_lim-sized band of the limit (here under 0.5 V)
    assert method2.rollovers == 0 and method2.peak_output_v < 5.5
    # "the resonant part of the controller provides low gain other than the resonant frequency. Therefore it
    # can be expected that the output y would not be distorted" (Section III-C): Method 2's current is less
    # distorted than the plain PR's, in either arithmetic, by more than half
    assert method2.current_thd_pct < 0.5 * plain_float.current_thd_pct
    assert method2.current_thd_pct < 0.5 * plain_fixed.current_thd_pct
    # Fig. 9: Method 1 withdrew its resonant part and is a P loop (y = Kp e within the limits), far from both
    assert method1.saturated_time_s == 0 and method1.peak_output_v <= 5.0 + TELEMETRY_V / 2
    assert abs(method1.amplitude_error_pct - method2.amplitude_error_pct) > 40
    assert abs(method1.amplitude_error_pct - plain_float.amplitude_error_pct) > 40
    assert abs(method2.current_thd_pct - plain_float.current_thd_pct) > 5


def test_method1_withdrawn_is_the_proportional_loop_in_closed_form(saturating):
    """Withdrawn, Method 1 is linear: I / I_ref = G / (1 + G), G = K (1 - a) / R / (z (z - a)) on the held
    load with one period of delay. Tolerance 1 mA: the current frames' 1 mA (each sample within 0.5 mA)
    and the 16-bit floor of Kp e (one code, 0.305 mV of y, 11 mV of phase voltage, 0.25 mA through
    |Z| = 43.8 ohm)."""
    scenario = saturating.scenario
    settings, load, period_s = scenario.controller, scenario.load, scenario.control_period_s
    k_ohm = settings.gains.kp * settings.scaling.voltage_base_v / settings.scaling.current_base_a
    a = math.exp(-period_s / (load.inductance_h / load.resistance_ohm))
    z = cmath.exp(1j * 314.0 * period_s)
    g = k_ohm * (1 - a) / load.resistance_ohm / (z * (z - a))
    ratio = g / (1 + g)
    scores = saturating["pr_method1_fixed"].scores
    assert scores.current_amplitude_a == pytest.approx(abs(ratio) * scores.reference_amplitude_a, abs=CURRENT_A)
    assert scores.phase_error_deg == pytest.approx(math.degrees(cmath.phase(ratio)),
                                                   abs=math.degrees(CURRENT_A / scores.current_amplitude_a))
    assert closed.p_loop_current_ratio(scenario, settings.gains.kp, 314.0) == pytest.approx(ratio, rel=1e-12)


@pytest.mark.parametrize("k_lim", [2.0, 10.0, 50.0])
def test_eq9_over_k_lim_in_float_and_in_16_bits(tmp_path, k_lim):
    """y under e = 1.25 settles at Y_ss = Y_max + E / K_lim (eq (9)). Float: within eq (8)'s transient left
    after the run, (distance at the first saturated sample) (1 - Ki K_lim T)^n, and half a telemetry step.
    16 bits: the integrator's step floor(c t / 2^16) (c = round(Ki T 2^16) = 136) is zero for a tracked input
    t under D = ceil(2^16 / c) = 482 codes, and y climbs to Y_ss from below, so it stops with
    y - y' in [(e - D + 1) / K_lim, e / K_lim] codes (e = 4096 codes): at most (D - 1) / K_lim codes below
    Y_ss, never above; plus the rounding of Y_max and e to codes (one code) and half a telemetry step."""
    report = bench(tmp_path).compare("ghoshal_fig6_pi_tracking", ["pi_tracking_float", "pi_tracking_fixed"],
                                     overrides={"controller.k_lim": k_lim, "scenario.duration_s": 0.3})
    gains, period_s = report.scenario.controller.gains, report.scenario.control_period_s
    y_ss = 5.0 + ERROR_V / k_lim                                        # eq (9)
    float_run = report["pi_tracking_float"]
    trace = float_run.trace
    first = int((trace["saturated_a"] == 1).argmax())
    left = abs(trace["ya_v"][first] - y_ss) * (1 - 20.7 * k_lim * period_s) ** (len(trace["t_s"]) - 1 - first)
    assert float_run.scores.final_output_v == pytest.approx(y_ss, abs=left + TELEMETRY_V / 2)
    a = FixedPoint(report.scenario.controller.fixed_point)
    lsb = a.format.lsb_v
    c = a.coefficient(20.7 * period_s)
    dead_band_codes = math.ceil(65536 / c)
    assert (c, dead_band_codes) == (136, 482)
    y_fixed = report["pi_tracking_fixed"].scores.final_output_v
    assert y_ss - (dead_band_codes - 1) / k_lim * lsb - lsb - TELEMETRY_V / 2 <= y_fixed <= y_ss + lsb + TELEMETRY_V / 2
    # the study's band is this one (with one code / K_lim more for a K_lim that is not a whole number)
    assert closed.tracking_dead_band_v(gains, period_s, a.format) == pytest.approx((dead_band_codes + 1) * lsb / k_lim)
    assert closed.tracking_steady_state_v(gains, ERROR_V) == pytest.approx(y_ss)


def test_the_closed_forms_give_the_numbers_docs_decisions_states():
    """docs/decisions.md: the 16-bit rollover of Fig. 2 at 0.342 s, 6 % after the real-valued 0.322 s; the
    16-bit tracking PI settles 0.147 V below eq (9)'s 6.25 V at K_lim = 1."""
    scenario = load_scenario("ghoshal_fig2_pi_rollover")
    gains, period_s, fmt = scenario.controller.gains, scenario.control_period_s, scenario.controller.fixed_point
    assert closed.pi_rollover_fixed_s(gains, ERROR_V, period_s, fmt) == pytest.approx(0.3416, abs=period_s / 2)
    assert closed.pi_rollover_real_s(gains, ERROR_V, fmt.max_code * fmt.lsb_v) == pytest.approx(0.322, abs=5e-4)
    tracking = load_scenario("ghoshal_fig6_pi_tracking").controller.gains
    assert closed.tracking_dead_band_v(tracking, period_s, fmt) == pytest.approx(0.147, abs=1e-3)
    assert closed.tracking_time_constant_s(tracking) == pytest.approx(0.0483, abs=1e-4)   # 48 ms, eq (7)


@pytest.fixture(scope="module")
def thd_grid(tmp_path_factory):
    """Method 2 (float, Fig. 12's gains) under a sustained error at w, at (input amplitude, output limit)."""
    runs = bench(tmp_path_factory.mktemp("grid"))
    points = [(0.5, 2.5), (1.25, 2.5), (2.0, 2.5), (0.5, 1.0)]
    return {(e, y): runs.run("ghoshal_fig12_pr_method2", "pr_method2_float", overrides={
        "stimulus.amplitude_v": e, "controller.output_limit_v": y, "scenario.duration_s": 0.3,
        "scoring.window_cycles": 5}).scores.output_thd_pct for e, y in points}


def test_method2_distortion_rises_with_the_input_and_falls_with_the_limit(thd_grid):
    """"for higher input value output y becomes significantly distorted. Also if the saturation level chosen
    are smaller such as 10% of rated voltage then level of distortion would increase" (after Fig. 12)."""
    assert thd_grid[(0.5, 2.5)] < thd_grid[(1.25, 2.5)] < thd_grid[(2.0, 2.5)]
    assert thd_grid[(0.5, 1.0)] > thd_grid[(0.5, 2.5)]
    assert thd_grid[(2.0, 2.5)] > 2 * thd_grid[(0.5, 2.5)]                 # "significantly"


def test_method2_distortion_depends_on_input_over_limit_alone(thd_grid):
    """In floating point the law is homogeneous: e and Y_max scaled together scale y and leave its THD.
    The frames quantise e to 0.5 mV (1 mA of PhaseCurrentReference, 10 A a 5 V), at most 1e-3 of the 0.5 V
    input, which moves a THD (a ratio of norms) by at most about 2e-3 of the fundamental: 0.2 points."""
    assert thd_grid[(0.5, 1.0)] == pytest.approx(thd_grid[(1.25, 2.5)], abs=0.2)


def test_fig13_tracking_error_is_the_closed_loop_s(tmp_path):
    """Fig. 13 unsaturated: I / I_ref = L / (1 + L) with L the realisation (11)-(13)'s z-domain response
    times the held RL load with one period of delay; (11)-(13) resonates at w_d = 314.013 rad/s, so the
    error at 314 rad/s is small but not zero (-0.0024 %). Tolerance: the current frames' 0.5 mA a sample
    on the 5.66 A fundamental."""
    report = bench(tmp_path).compare("ghoshal_fig13_current_tracking", ["pr_method2_float"])
    scores = report["pr_method2_float"].scores
    ratio = closed.pr_loop_current_ratio(report.scenario, 314.0)
    within = CURRENT_A / 2 / scores.reference_amplitude_a
    assert 100 * (abs(ratio) - 1) == pytest.approx(-0.0024, abs=1e-4)
    assert scores.amplitude_error_pct == pytest.approx(100 * (abs(ratio) - 1), abs=100 * within)
    assert scores.phase_error_deg == pytest.approx(math.degrees(cmath.phase(ratio)), abs=math.degrees(within))
    assert scores.saturated_time_s == 0


def test_method1_withdraws_where_eq14_reaches_the_limit(tmp_path):
    """Fig. 10: y = (Kp + Ki t / 2) A sin(w t) (eq (14) with zero initial states) first reaches Y_max = 2.5 V
    after its envelope does, at 2 (Y_max / A - Kp) / Ki = 67.2 ms, and by the next peak of |sin| (75 ms);
    Method 1 withdraws at that sample, after which y = Kp e."""
    result = bench(tmp_path).run("ghoshal_fig10_pr_method1", "pr_method1_float", overrides={"scenario.duration_s": 0.1})
    gains = load_scenario("ghoshal_fig10_pr_method1").controller.gains
    crossing_s, tolerance_s = closed.pr_envelope_crossing_s(gains, 0.5, 2.5, 1e-4, 0.1)
    assert 2 * (2.5 / 0.5 - 0.8) / 125 < crossing_s < 7.5 * math.pi / 314
    trace = result.trace
    differs = (abs(trace["ya_v"] - 0.8 * trace["ea_v"]) > 5 * TELEMETRY_V).nonzero()[0]
    withdrawn_s = trace["t_s"][differs[-1] + 1]
    assert withdrawn_s == pytest.approx(crossing_s, abs=tolerance_s)
    assert tolerance_s < 1e-3
