"""Ghoshal and John on the bench: Figs 2, 4, 6, 7, 10, 12 and 13, Fig. 13 with a demand that saturates, the
distortion of Method 2 against input size and limit (the text after Fig. 12), and eq (9) at K_lim = 10 and
over a sweep of K_lim: each scenario's scores beside what the paper prints or its closed forms give
(:mod:`harness.reproduce.ghoshal_closed_forms`), the cause of each difference, and a figure drawn like the
paper's (:mod:`harness.reproduce.ghoshal_plots`).

The paper prints its gains and limits, not its results' numbers (its figures are oscilloscope pictures), so
the "paper" column is the closed form the paper derives (eqs (7)-(9), (10)-(14)) or the claim its text makes
(Fig. 4: "never goes beyond the saturation limit").
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from harness.analysis.ac import analysis_window, harmonic_phasors
from harness.api import load_scenario
from harness.controllers.current.arithmetic import FixedPoint
from harness.reproduce import ghoshal_closed_forms as closed
from harness.reproduce import ghoshal_plots as plots
from harness.reproduce.items import GHOSHAL, Comparison, Figure, Reproduction, StudyContext

log = logging.getLogger(__name__)

#: PhaseControllerTelemetry.OutputA's resolution (the DBC): y as the bench records it is within half of it.
TELEMETRY_V = 0.001
#: Half of it, and a hair more: a value half way between two steps (5.0625 V) may round either way.
TELEMETRY_HALF_V = TELEMETRY_V / 2 * (1 + 1e-9)
#: PhaseCurrents' resolution (the DBC), in amperes.
CURRENT_A = 0.001
#: Figs. 2-6's constant error (V at the DAC).
ERROR_V = 1.25


@dataclass(frozen=True)
class Plan:
    """How much the study runs: :data:`FULL`, or :data:`QUICK` for CI (``hil reproduce --quick``).

    ===============  ====================  ===================  ===========================================
    field            full                  quick                why the quick value is enough
    ===============  ====================  ===================  ===========================================
    fig2_s           1.0 (the scenario's)  0.36                 the 16-bit rollover comes at 0.342 s
    fig4_s           1.0                   0.2                  y reaches 5 V at 0.129 s
    tracking_s       1.0                   0.3                  6 time constants (48 ms) at K_lim = 1
    fig7_omegas      the scenario's 12     300, 330             the resonance, both sides of w
    fig7_dwell_s     0.4                   0.4                  shorter, the 16-bit resonator's ringing
                                                                (not a pure sine: its products are
                                                                floored) spoils the fit of 330 rad/s
    fig10_s          1.0                   0.35                 the 16-bit PR rolls over at 0.315 s
    fig12_s          1.0                   0.3                  y bounded from 0.07 s
    fig12_cycles     10 (the scenario's)   5                    the last cycles scored
    fig13_s          0.4                   0.25                 the PR loop settles in 0.1 s
    grid_inputs_v    0.25 to 4 (5)         0.5, 2               THD depends on E / Y_max only (float)
    grid_limits_v    0.5 to 5 (4)          1, 2.5               Y_max = 0.5 V: "10 % of rated voltage"
    grid_s           0.6                   0.25                 E / Y_max = 0.05 first saturates at 0.31 s
                                                                (full); 0.2 at 0.07 s (quick)
    grid_cycles      10 (Fig. 12's)        5                    the THD's window: the last cycles
    k_lims           0.5 to 50 (7)         1, 10, 50            eq (9) at Fig. 6's and Fig. 12's K_lim
    every_strategy   True                  False                left out: Fig. 10's float Method 1, Fig.
                                                                12's plain PR, Fig. 13's plain 16-bit PR
                                                                (Method 2's run to the bit: no saturation)
    ===============  ====================  ===================  ===========================================
    """

    fig2_s: float = 1.0
    fig4_s: float = 1.0
    tracking_s: float = 1.0
    fig7_omegas: tuple[float, ...] | None = None
    fig7_dwell_s: float = 0.4
    fig10_s: float = 1.0
    fig12_s: float = 1.0
    fig12_cycles: int = 10
    fig13_s: float = 0.4
    grid_inputs_v: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0)
    grid_limits_v: tuple[float, ...] = (0.5, 1.0, 2.5, 5.0)
    grid_s: float = 0.6
    grid_cycles: int = 10
    k_lims: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
    every_strategy: bool = True


FULL = Plan()
QUICK = Plan(fig2_s=0.36, fig4_s=0.2, tracking_s=0.3, fig7_omegas=(300.0, 330.0), fig7_dwell_s=0.4,
             fig10_s=0.35, fig12_s=0.3, fig12_cycles=5, fig13_s=0.25, grid_inputs_v=(0.5, 2.0),
             grid_limits_v=(1.0, 2.5), grid_s=0.25, grid_cycles=5, k_lims=(1.0, 10.0, 50.0),
             every_strategy=False)


def study(context: StudyContext) -> list[Reproduction]:
    plan = QUICK if context.quick else FULL
    begun = time.monotonic()
    tracking = _tracking_runs(context, plan)
    log.info("ghoshal_figures: the tracking PI at K_lim %s in %.1f s", ", ".join(f"{k:g}" for k in tracking),
             time.monotonic() - begun)
    found = []
    for make in (lambda: _fig2(context, plan), lambda: _fig4(context, plan), lambda: _fig6(context, tracking[1.0]),
                 lambda: _fig7(context, plan), lambda: _fig10(context, plan), lambda: _fig12(context, plan),
                 lambda: _fig13(context, plan), lambda: _fig13_saturating(context, plan),
                 lambda: _thd_grid(context, plan), lambda: _eq9(context, tracking[10.0]),
                 lambda: _k_lim_sweep(context, tracking)):
        begun = time.monotonic()
        found.append(make())
        log.info("ghoshal_figures: %s in %.1f s", found[-1].item, time.monotonic() - begun)
    return found


def _figure(context: StudyContext, name: str, figure, caption: str) -> Figure:
    path = context.folder("figures") / f"{name}.png"
    path.write_bytes(plots.png(figure))
    return Figure(path, caption)


def _fig2(context: StudyContext, plan: Plan) -> Reproduction:
    report = context.bench("fig2").compare("ghoshal_fig2_pi_rollover", overrides={"scenario.duration_s": plan.fig2_s})
    scenario = report.scenario
    gains, period_s, fmt = scenario.controller.gains, scenario.control_period_s, scenario.controller.fixed_point
    fixed, real = report["pi_fixed"].scores, report["pi_float"].scores
    word_v = fmt.max_code * fmt.lsb_v
    t_end_s = float(report["pi_float"].trace["t_s"][-1])
    return Reproduction(GHOSHAL, "Fig. 2", "PI with saturation, e = 1.25: windup and rollover of the 16-bit word", (
        Comparison("pi_fixed 1st rollover, the word's integers", "s", float(fixed.first_rollover_s),
                   closed.pi_rollover_fixed_s(gains, ERROR_V, period_s, fmt), period_s / 2),
        Comparison("pi_fixed 1st rollover, real-valued eq (2)", "s", float(fixed.first_rollover_s),
                   closed.pi_rollover_real_s(gains, ERROR_V, word_v), None,
                   "the Q16.16 product truncates the integrator's step Ki T E from 8.48 to 8 codes a sample: "
                   "the word fills 6 % later"),
        Comparison("pi_fixed peak y (the word's largest value)", "V", float(fixed.peak_output_v), word_v,
                   TELEMETRY_V),
        Comparison("pi_float y at the end (Kp E + Ki E t)", "V", float(real.final_output_v),
                   gains.kp * ERROR_V + gains.ki_per_s * ERROR_V * t_end_s,
                   gains.ki_per_s * period_s * ERROR_V + TELEMETRY_V,
                   "forward Euler: the integrator lags eq (2) by at most one step"),
    ), (_figure(context, "fig2", plots.scope(report, ["pi_fixed", "pi_float"], "Fig. 2"),
                "y and y' of the 16-bit and the floating-point PI under e = 1.25: y' holds at +5 V until the "
                "16-bit y rolls over and y' jumps to -5 V."),),
        (report.folder,), "The paper prints no time; its Fig. 2 shows the rollover of its FPGA's 16-bit word.")


def _fig4(context: StudyContext, plan: Plan) -> Reproduction:
    report = context.bench("fig4").compare("ghoshal_fig4_pi_conditional",
                                           overrides={"scenario.duration_s": plan.fig4_s})
    gains, period_s = report.scenario.controller.gains, report.scenario.control_period_s
    step_v = gains.ki_per_s * period_s * ERROR_V
    comparisons = []
    for strategy, result in report.results.items():
        scores = result.scores
        comparisons += [
            Comparison(f"{strategy} peak y (the limit)", "V", float(scores.peak_output_v), gains.output_limit_v,
                       step_v + TELEMETRY_V, "the integrator holds before the step that would cross the limit: "
                       "y stops within one step Ki T E below it"),
            Comparison(f"{strategy} held integrator x = y - Kp E (Y_max - Kp E)", "V",
                       float(scores.final_output_v) - gains.kp * ERROR_V, gains.output_limit_v - gains.kp * ERROR_V,
                       step_v + TELEMETRY_V),
            Comparison(f"{strategy} time y spent beyond the limits", "s", float(scores.saturated_time_s), 0.0, 0.0),
        ]
    return Reproduction(GHOSHAL, "Fig. 4", "PI with conditional integration, e = 1.25", tuple(comparisons), (
        _figure(context, "fig4", plots.scope(report, list(report.results), "Fig. 4"),
                "y rises to +5 V and stays there: 'the PI controller output never goes beyond the saturation "
                "limit'."),), (report.folder,))


def _tracking_runs(context: StudyContext, plan: Plan) -> dict:
    """The tracking PI of Fig. 6 under e = 1.25 at each K_lim of the sweep (and at 1 and 10), float and fixed."""
    bench = context.bench("tracking")
    return {k_lim: bench.compare("ghoshal_fig6_pi_tracking", ["pi_tracking_float", "pi_tracking_fixed"],
                                 overrides={"controller.k_lim": k_lim, "scenario.duration_s": plan.tracking_s})
            for k_lim in sorted({*plan.k_lims, 1.0, 10.0})}


def _y_ss_comparisons(report) -> list[Comparison]:
    """Each arithmetic's last y against eq (9): float within eq (8)'s remaining transient, 16 bits within
    the dead band below (:func:`closed.tracking_dead_band_v`)."""
    scenario = report.scenario
    gains, period_s, fmt = scenario.controller.gains, scenario.control_period_s, scenario.controller.fixed_point
    y_ss = closed.tracking_steady_state_v(gains, ERROR_V)
    found = []
    for strategy, result in report.results.items():
        residual = _remaining_transient_v(result, gains, period_s, y_ss)
        y_end = float(result.scores.final_output_v)
        if strategy.endswith("_fixed"):
            band = closed.tracking_dead_band_v(gains, period_s, fmt)
            found.append(Comparison(f"{strategy} Y_ss at K_lim = {gains.k_lim:g}", "V", y_end, y_ss,
                                    band + 2 * fmt.lsb_v + TELEMETRY_HALF_V + residual,
                                    f"the 16-bit dead band: the integrator stops once Ki T (e - K_lim (y - y')) "
                                    f"truncates to zero codes: up to {band:.4f} V below eq (9), and the "
                                    f"telemetry's 1 mV (here {y_ss - y_end:.4f} V below)"))
        else:
            found.append(Comparison(f"{strategy} Y_ss at K_lim = {gains.k_lim:g}", "V", y_end, y_ss,
                                    TELEMETRY_HALF_V + residual))
    return found


def _remaining_transient_v(result, gains, period_s: float, y_ss: float) -> float:
    """eq (8)'s transient left at the end, from the first saturated sample's distance to Y_ss, decaying as
    forward Euler does ((1 - Ki K_lim T) a sample)."""
    trace = result.trace
    saturated = np.flatnonzero(trace["saturated_a"] == 1)
    if not len(saturated):
        return math.inf
    distance = abs(trace["ya_v"][saturated[0]] - y_ss)
    samples = len(trace["t_s"]) - 1 - saturated[0]
    return float(distance * (1 - gains.ki_per_s * gains.k_lim * period_s) ** samples)


def _time_constant_s(result, y_ss: float) -> float:
    """From the first saturated sample, the time until y has covered 1 - 1/e of its way to Y_ss."""
    trace = result.trace
    t, y = trace["t_s"], trace["ya_v"]
    start = int(np.flatnonzero(trace["saturated_a"] == 1)[0])
    target = y_ss - (y_ss - y[start]) / math.e
    reached = start + np.flatnonzero(y[start:] >= target)
    return float(t[reached[0]] - t[start]) if len(reached) else math.nan


def _fig6(context: StudyContext, report) -> Reproduction:
    gains, period_s = report.scenario.controller.gains, report.scenario.control_period_s
    y_ss = closed.tracking_steady_state_v(gains, ERROR_V)
    tau_s = closed.tracking_time_constant_s(gains)
    discrete_s = closed.tracking_discrete_time_constant_s(gains, period_s)
    comparisons = [*_y_ss_comparisons(report), Comparison(
        "pi_tracking_float time constant (eq (7): 1 / (Ki K_lim))", "s",
        _time_constant_s(report["pi_tracking_float"], y_ss), tau_s, abs(discrete_s - tau_s) + period_s,
        "forward Euler's (1 - Ki K_lim T)^n, and the sample the 1/e point falls in")]
    return Reproduction(GHOSHAL, "Fig. 6", "PI with tracking anti-windup, K_lim = 1, e = 1.25: Y_ss of eq (9)",
                        tuple(comparisons), (_figure(
                            context, "fig6", plots.scope(report, list(report.results), "Fig. 6", y_ss_v=y_ss),
                            "y settles above the limit at Y_ss = Y_max + E / K_lim = 6.25 V (eq (9), dashed); "
                            "y' holds at +5 V; the 16-bit y stops in its dead band below."),), (report.folder,))


def _fig7(context: StudyContext, plan: Plan) -> Reproduction:
    name = "ghoshal_fig7_pr_frequency_response"
    omegas = plan.fig7_omegas or load_scenario(name).waveform.omegas_rad_s
    report = context.bench("fig7").compare(name, overrides={
        "stimulus.dwell_s": plan.fig7_dwell_s, "stimulus.omegas_rad_s": list(omegas),
        "scenario.duration_s": len(omegas) * plan.fig7_dwell_s})
    scenario = report.scenario
    gains, period_s = scenario.controller.gains, scenario.control_period_s
    amplitude_v = scenario.waveform.amplitude.initial
    comparisons = []
    for strategy, result in report.results.items():
        for row in result.raw["frequency_response"]:
            omega = row["omega_rad_s"]
            fit_v = TELEMETRY_V / 2 / amplitude_v   # a telemetry step's worth of y, as a gain
            if strategy.endswith("_float"):
                comparisons += [
                    Comparison(f"{strategy} gain at {omega:g} rad/s (eq (10))", "V/V", row["gain"],
                               row["continuous_gain"],
                               closed.pr_gain_bound(omega, gains.resonant_rad_s, period_s) * row["continuous_gain"]
                               + fit_v, "the realisation (11)-(13) resonates at w_d, just above w"),
                    Comparison(f"{strategy} phase at {omega:g} rad/s (eq (10))", "deg", row["phase_deg"],
                               row["continuous_phase_deg"], closed.pr_phase_lead_deg(omega, period_s)
                               + math.degrees(fit_v / row["gain"]),
                               "y[n] = Kp e[n] + p[n+1] is half a sample ahead: W T / 2"),
                ]
            else:
                comparisons.append(Comparison(
                    f"{strategy} gain at {omega:g} rad/s ((11)-(13), quantised w T)", "V/V", row["gain"],
                    row["discrete_gain"], None,
                    "each product is floored in 16 bits (toward minus infinity): on the 0.04 V stimulus, 131 "
                    "codes, Ki T e loses up to one of its 26 codes a sample"))
    return Reproduction(GHOSHAL, "Fig. 7", "frequency response of the PR's resonant part, Ki = 2000, w = 314 rad/s",
                        tuple(comparisons), (_figure(
                            context, "fig7", plots.bode(report),
                            "e -> y measured at each tone (points) against eq (10) and the exact response of the "
                            "realisation (11)-(13) (lines); the 16-bit controller's points on the float's."),),
                        (report.folder,),
                        "w itself is left out: the gain there is unbounded and y grows linearly (eq (14), Fig. 10).")


def _withdrawal_s(result, kp: float) -> float:
    """Method 1's withdrawal: the sample after the last one whose y differs from Kp e by more than the
    telemetry and the word's truncation could (afterwards y = Kp e: p = q = 0)."""
    trace = result.trace
    differs = np.flatnonzero(np.abs(trace["ya_v"] - kp * trace["ea_v"]) > 5 * TELEMETRY_V)
    return float(trace["t_s"][differs[-1] + 1]) if len(differs) else math.nan


def _fig10(context: StudyContext, plan: Plan) -> Reproduction:
    strategies = ["pr_method1_fixed"] + (["pr_method1_float"] if plan.every_strategy else []) + ["pr_fixed"]
    report = context.bench("fig10").compare("ghoshal_fig10_pr_method1", strategies,
                                            overrides={"scenario.duration_s": plan.fig10_s})
    scenario = report.scenario
    gains, period_s, fmt = scenario.controller.gains, scenario.control_period_s, scenario.controller.fixed_point
    amplitude_v = scenario.waveform.amplitude.initial
    crossing_s, tolerance_s = closed.pr_envelope_crossing_s(gains, amplitude_v, gains.output_limit_v, period_s,
                                                            scenario.duration_s)
    word_v = fmt.max_code * fmt.lsb_v
    wrap_s, wrap_tolerance_s = closed.pr_envelope_crossing_s(gains, amplitude_v, word_v, period_s,
                                                             scenario.duration_s)
    comparisons = []
    for strategy, result in report.results.items():
        scores = result.scores
        if strategy.startswith("pr_method1"):
            comparisons += [
                Comparison(f"{strategy} withdrawal (eq (14) reaching Y_max)", "s", _withdrawal_s(result, gains.kp),
                           crossing_s, tolerance_s,
                           "the realisation drifts from eq (14) by (|w_d - w| t + w T / 2) of its envelope"),
                Comparison(f"{strategy} y's fundamental afterwards (Kp A)", "V", float(scores.output_fundamental_v),
                           gains.kp * amplitude_v, TELEMETRY_V + fmt.lsb_v,
                           "'due to the proportional part the output from the controller will not be zero'"),
                Comparison(f"{strategy} peak y (within the limits)", "V", float(scores.peak_output_v),
                           gains.output_limit_v, TELEMETRY_V,
                           "y is withdrawn at the first sample beyond the limits and reported as Kp e"),
            ]
        else:
            comparisons.append(Comparison(f"{strategy} 1st rollover (eq (14) reaching the word)", "s",
                                          float(scores.first_rollover_s), wrap_s, wrap_tolerance_s,
                                          "the realisation drifts from eq (14) by (|w_d - w| t + w T / 2)"))
    return Reproduction(GHOSHAL, "Fig. 10", "PR with Method 1 under a sustained 0.1 pu error at w", tuple(comparisons),
                        (_figure(context, "fig10", plots.scope(report, list(report.results), "Fig. 10"),
                                 "y grows as eq (14) until it leaves +-2.5 V; Method 1 then withdraws the resonant "
                                 "part and y = Kp e remains; the plain 16-bit PR rolls over."),), (report.folder,),
                        "Fig. 10's input is not printed: Fig. 12's 0.1 pu (docs/decisions.md).")


def _excess_fundamental_v(result, scenario) -> float:
    """The fundamental of y - y' (y' = y clipped to the limits, eq (3)) over the scored window."""
    trace = result.trace
    t, y = trace["t_s"], trace["ya_v"]
    limit = scenario.controller.gains.output_limit_v
    window = analysis_window(t, scenario.waveform.omega_rad_s, scenario.scoring.window_cycles, None)
    excess = y[window] - np.clip(y[window], -limit, limit)
    return float(abs(harmonic_phasors(t[window], excess, scenario.waveform.omega_rad_s, 1)[0]))


def _fig12(context: StudyContext, plan: Plan) -> Reproduction:
    strategies = ["pr_method2_fixed", "pr_method2_float"] + (["pr_fixed"] if plan.every_strategy else [])
    report = context.bench("fig12").compare("ghoshal_fig12_pr_method2", strategies, overrides={
        "scenario.duration_s": plan.fig12_s, "scoring.window_cycles": plan.fig12_cycles})
    scenario = report.scenario
    gains = scenario.controller.gains
    amplitude_v = scenario.waveform.amplitude.initial
    comparisons = []
    for strategy in ("pr_method2_fixed", "pr_method2_float"):
        result = report[strategy]
        comparisons += [
            Comparison(f"{strategy} fundamental of y - y' (E / K_lim)", "V", _excess_fundamental_v(result, scenario),
                       amplitude_v / gains.k_lim, TELEMETRY_V,
                       "bounded only if the resonant part's input has no component at w: K_lim (y - y') cancels e"),
            Comparison(f"{strategy} peak y", "V", float(result.scores.peak_output_v), None),
            Comparison(f"{strategy} THD of y", "%", float(result.scores.output_thd_pct), None),
        ]
    return Reproduction(GHOSHAL, "Fig. 12", "PR with Method 2, K_lim = 10, under a sustained 0.1 pu error at w",
                        tuple(comparisons), (_figure(
                            context, "fig12", plots.scope(report, list(report.results), "Fig. 12"),
                            "y stays bounded just past +-2.5 V and y' 'almost follows' it."),), (report.folder,))


def _fig13(context: StudyContext, plan: Plan) -> Reproduction:
    strategies = ["pr_method2_fixed", "pr_method2_float"] + (["pr_fixed"] if plan.every_strategy else [])
    report = context.bench("fig13").compare("ghoshal_fig13_current_tracking", strategies,
                                            overrides={"scenario.duration_s": plan.fig13_s})
    scenario = report.scenario
    limit = scenario.controller.gains.output_limit_v
    omega, fmt = scenario.waveform.omega_rad_s, scenario.controller.fixed_point
    comparisons = []
    for strategy, result in report.results.items():
        scores = result.scores
        w_t = None
        if strategy.endswith("_fixed"):
            a = FixedPoint(fmt)
            w_t = a.coefficient(scenario.controller.gains.resonant_rad_s * scenario.control_period_s) / (
                1 << fmt.coefficient_fraction_bits)
        ratio = closed.pr_loop_current_ratio(scenario, omega, w_t)
        # the current frames' resolution, half a step a sample, against the fundamental
        within = CURRENT_A / 2 / float(scores.reference_amplitude_a)
        cause = ("the realisation resonates at w_d = 314.013 rad/s, not at 314: the loop's gain at w is finite"
                 + ("; 16 bits: w T held as a Q16.16 coefficient, and every product floored"
                    if w_t is not None else ""))
        comparisons += [
            Comparison(f"{strategy} amplitude error (the loop in closed form)", "%",
                       float(scores.amplitude_error_pct), 100 * (abs(ratio) - 1), 100 * within, cause),
            Comparison(f"{strategy} phase error (the loop in closed form)", "deg", float(scores.phase_error_deg),
                       math.degrees(np.angle(ratio)), math.degrees(within)),
            Comparison(f"{strategy} current THD", "%", float(scores.current_thd_pct), None),
            Comparison(f"{strategy} peak y (limit {limit:g} V)", "V", float(scores.peak_output_v), None,
                       None, "never saturated: Method 2 acts like the plain PR here (the saturating variant below)"),
        ]
    return Reproduction(GHOSHAL, "Fig. 13", "PR current control of the RL load, 4 A rms at 314 rad/s",
                        tuple(comparisons), (_figure(
                            context, "fig13", plots.tracking(report, list(report.results), "Fig. 13"),
                            "The phase-a current on its 4 A rms reference over the last cycles, and y."),),
                        (report.folder,), "The paper shows the tracking and prints no error; the bench's "
                        "error is the closed loop's, with the controller's z-domain response (11)-(13) on the held "
                        "RL load with one period of command delay.")


def _fig13_saturating(context: StudyContext, plan: Plan) -> Reproduction:
    report = context.bench("fig13_saturating").compare("ghoshal_fig13_saturating",
                                                       overrides={"scenario.duration_s": plan.fig13_s})
    scenario = report.scenario
    gains = scenario.controller.gains
    ratio = closed.p_loop_current_ratio(scenario, gains.kp, scenario.waveform.omega_rad_s)
    comparisons = []
    for strategy, result in report.results.items():
        scores = result.scores
        comparisons += [
            Comparison(f"{strategy} current THD", "%", float(scores.current_thd_pct), None),
            Comparison(f"{strategy} amplitude error", "%", float(scores.amplitude_error_pct), None),
            Comparison(f"{strategy} phase error", "deg", float(scores.phase_error_deg), None),
            Comparison(f"{strategy} saturated time", "s", float(scores.saturated_time_s), None),
            Comparison(f"{strategy} rollovers", "-", float(scores.rollovers), None),
        ]
        if strategy.startswith("pr_method1"):
            reference_a = float(scores.reference_amplitude_a)
            comparisons += [
                Comparison(f"{strategy} current amplitude (the P loop, closed form)", "A",
                           float(scores.current_amplitude_a), abs(ratio) * reference_a, CURRENT_A,
                           "withdrawn, Method 1 is the proportional loop y = Kp e on the held load; within the "
                           "current frames' 0.5 mA and the 16-bit floor of Kp e (0.25 mA through |Z|)"),
                Comparison(f"{strategy} phase error (the P loop, closed form)", "deg", float(scores.phase_error_deg),
                           math.degrees(np.angle(ratio)), math.degrees(CURRENT_A / (abs(ratio) * reference_a))),
            ]
    return Reproduction(
        GHOSHAL, "Fig. 13, saturating", "Fig. 13's loop on a 360 V bus: the 4 A rms demand saturates",
        tuple(comparisons), (_figure(context, "fig13_saturating",
                                     plots.tracking(report, list(report.results), "Fig. 13 on a 360 V bus"),
                                     "The current against its reference, and y: the plain PR winds up (the 16-bit "
                                     "one rolls over), Method 1 is left with Kp e, Method 2 holds y near the "
                                     "limit."),), (report.folder,),
        "Not a figure of the paper: Fig. 13 with the DC bus lowered to 360 V, so that even a square wave at the "
        "limit (fundamental 229 V) cannot drive the 248 V the 4 A rms needs and the error persists "
        "(scenarios/ghoshal_fig13_saturating.toml).")


def _thd_grid(context: StudyContext, plan: Plan) -> Reproduction:
    bench = context.bench("thd_grid")
    grid: dict[tuple[float, float], float] = {}
    runs = []
    for limit_v in plan.grid_limits_v:
        for input_v in plan.grid_inputs_v:
            result = bench.run("ghoshal_fig12_pr_method2", "pr_method2_float", overrides={
                "stimulus.amplitude_v": input_v, "controller.output_limit_v": limit_v,
                "scenario.duration_s": plan.grid_s, "scoring.window_cycles": plan.grid_cycles})
            grid[(input_v, limit_v)] = float(result.scores.output_thd_pct)
            runs.append(result.files["folder"])
    comparisons = tuple(Comparison(f"THD of y, E = {e:g} V ({e / 5:g} pu), Y_max = {y:g} V", "%", thd)
                        for (e, y), thd in grid.items())
    rising = all(grid[(a, y)] < grid[(b, y)] for y in plan.grid_limits_v
                 for a, b in zip(plan.grid_inputs_v, plan.grid_inputs_v[1:]))
    falling = all(grid[(e, a)] > grid[(e, b)] for e in plan.grid_inputs_v
                  for a, b in zip(plan.grid_limits_v, plan.grid_limits_v[1:]))
    return Reproduction(
        GHOSHAL, "Fig. 12, THD grid", "Method 2's distortion of y against input size and output limit",
        comparisons, (_figure(context, "thd_grid", plots.thd_grid(grid),
                              "THD of y (float Method 2, Fig. 12's gains) against the input amplitude for each "
                              "output limit, and against their ratio E / Y_max."),), tuple(runs),
        "The text after Fig. 12: 'for higher input value output y becomes significantly distorted', and 'if the "
        "saturation level chosen are smaller such as 10% of rated voltage then level of distortion would "
        f"increase'. On the bench the THD {'rises' if rising else 'does NOT rise'} with the input at every limit "
        f"and {'falls' if falling else 'does NOT fall'} as the limit rises at every input; in floating point the "
        "law is homogeneous (e and the limits scaled together scale y), so the THD depends on E / Y_max alone.")


def _eq9(context: StudyContext, report) -> Reproduction:
    gains = report.scenario.controller.gains
    return Reproduction(GHOSHAL, "eq (9), K_lim = 10", "the tracking PI's Y_ss = Y_max + E / K_lim at K_lim = 10",
                        tuple(_y_ss_comparisons(report)), (_figure(
                            context, "eq9_k_lim_10", plots.scope(report, list(report.results), "eq (9), K_lim = 10",
                                                                 y_ss_v=closed.tracking_steady_state_v(gains, ERROR_V)),
                            "y under e = 1.25 with K_lim = 10: Y_ss = 5.125 V (dashed)."),), (report.folder,))


def _k_lim_sweep(context: StudyContext, tracking: dict) -> Reproduction:
    comparisons = [c for report in tracking.values() for c in _y_ss_comparisons(report)]
    points = {k_lim: {strategy: float(result.scores.final_output_v) for strategy, result in report.results.items()}
              for k_lim, report in tracking.items()}
    first = next(iter(tracking.values())).scenario
    gains, period_s, fmt = first.controller.gains, first.control_period_s, first.controller.fixed_point
    return Reproduction(
        GHOSHAL, "eq (9), K_lim sweep", "Y_ss against K_lim: eq (9), floating point and the 16-bit datapath",
        tuple(comparisons), (_figure(context, "eq9_k_lim_sweep", plots.k_lim_sweep(
            points, lambda k: closed.tracking_steady_state_v(_with_k_lim(gains, k), ERROR_V),
            lambda k: closed.tracking_dead_band_v(_with_k_lim(gains, k), period_s, fmt)),
            "Y_ss against K_lim: eq (9) (line), the 16-bit dead band below it (shaded), the bench's float and "
            "16-bit y at the end (points); below, the shortfall times K_lim: the 16-bit y stops at the band's "
            "bottom, (D + 1) codes = 0.147 V, at every K_lim (to the telemetry's 1 mV times K_lim); the float "
            "y is short only by what is left of eq (8)'s transient."),), tuple(report.folder for report in tracking.values()))


def _with_k_lim(gains, k_lim: float):
    from dataclasses import replace

    return replace(gains, k_lim=k_lim)
