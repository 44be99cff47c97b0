"""Espina et al. Figs. 3 and 6 in the full-FOC mode (the controller runs the speed PI and both current PIs of
Fig. 1, and sends the dq voltage), and the bus load that mode's rate needs on a real CAN bus.

* Fig. 3, the current loop alone (``espina_fig3_current_step``: a 2 A q-axis step, rotor locked): its rise
  and overshoot against eq (5)'s design (zeta = 0.707, wn = sqrt(Ki / Lq)), against the continuous closed
  loop of eqs (4)-(5), and against the same loop sampled as the bench runs it (the delay's share);
* Fig. 6, the converter voltage limitation (``espina_fig6_voltage_windup``: Table II's step at 40 V in): each
  strategy's overshoot against the same step at the normal 120 V, and with the speed PI told of the voltage
  saturation (``controller.speed_sees_voltage_limit``);
* Fig. 1's cascade on a bus: frames a period x bits a frame x the rate, against 1 Mbit/s and 500 kbit/s.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.reproduce.items import ESPINA, Comparison, Figure, Reproduction, StudyContext

FIG3 = "espina_fig3_current_step"
FIG6 = "espina_fig6_voltage_windup"
INPUT_V = "plant.converter.input_line_voltage_rms_v"
NORMAL_INPUT_V = 120.0  # plant.params.ConverterParameters' default: Tables II and III
AWARE = ("conditioned", "tracking", "tracking_gain")  # the strategies that use the saturation
QUICK_DURATION_S = 0.1  # past every anti-windup strategy's settling at 40 V (67 ms), not past `none`'s
#: The full-FOC loop's frames a period (FocFeedback, FocTelemetry, VoltageCommand: docs/protocol.md) and their
#: worst-case length, 8 data bytes and an 11-bit id (harness.record.timing.classic_frame_bits)
FRAMES_PER_PERIOD = 3
BITS_PER_FRAME = 135


def study(context: StudyContext) -> list[Reproduction]:
    return [fig3(context), *fig6(context)]


# -- Fig. 3 ---------------------------------------------------------------------------------------------

def step_scores(t_s: np.ndarray, y: np.ndarray, final: float) -> tuple[float, float]:
    """(10-90 % rise time in s, overshoot in % of ``final``), crossings interpolated."""
    def crossing(level: float) -> float:
        k = int(np.argmax(y >= level * final))
        return float(t_s[k - 1] + (level * final - y[k - 1]) / (y[k] - y[k - 1]) * (t_s[k] - t_s[k - 1]))
    return crossing(0.9) - crossing(0.1), 100.0 * (float(np.max(y)) / final - 1.0)


def closed_forms(plant, t_s: np.ndarray) -> dict[str, np.ndarray]:
    """Unit step responses: eq (5)'s design (a pure second order, zeta = 0.707 at wn = sqrt(Ki / Lq)), and the
    continuous closed loop of eq (4) under eq (5)'s PI, (Kp s + Ki) / (L s^2 + (R + Kp) s + Ki)."""
    r, lq = plant.motor.stator_resistance_ohm, plant.motor.q_inductance_h
    kp, ki = plant.current_loop.kp_v_per_a, plant.current_loop.ki_v_per_a_s
    wn, zeta = math.sqrt(ki / lq), 0.707
    wd = wn * math.sqrt(1 - zeta**2)
    design = 1 - np.exp(-zeta * wn * t_s) * (np.cos(wd * t_s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t_s))
    sigma = (r + kp) / (2 * lq)
    wd = math.sqrt(ki / lq - sigma**2)
    loop = 1 - np.exp(-sigma * t_s) * (np.cos(wd * t_s) + (sigma - kp / lq) / wd * np.sin(wd * t_s))
    return {"design": design, "continuous": loop}


def sampled(plant, period_s: float, ticks: int) -> np.ndarray:
    """The unit step of eq (4) under eq (5)'s PI as the bench runs it: exact zero-order-hold discretisation,
    forward-Euler PI, the command applied one period late."""
    r, lq = plant.motor.stator_resistance_ohm, plant.motor.q_inductance_h
    kp, ki = plant.current_loop.kp_v_per_a, plant.current_loop.ki_v_per_a_s
    a = math.exp(-r * period_s / lq)
    i = x = held = 0.0
    out = np.empty(ticks)
    for k in range(ticks):
        out[k] = i
        e = 1.0 - i
        v = kp * e + x
        x += ki * period_s * e
        i = a * i + (1 - a) / r * held
        held = v
    return out


def fig3(context: StudyContext) -> Reproduction:
    report = context.bench("fig3").compare(FIG3, ["conditioned"])
    result = report.results["conditioned"]
    scenario = report.scenario
    step_a = scenario.step_target_rad_s
    trace = result.trace
    t_s = trace["t_s"] - scenario.step_time_s
    after = t_s >= 0
    fine_t = np.linspace(0.0, float(t_s[-1]), 20001)
    forms = closed_forms(scenario.plant, fine_t)
    period_s = scenario.control_period_s
    discrete = sampled(scenario.plant, period_s, int(after.sum()))
    ours = (result.scores["current_rise_time_s"], result.scores["current_overshoot_pct"])
    design = step_scores(fine_t, forms["design"], 1.0)
    continuous = step_scores(fine_t, forms["continuous"], 1.0)
    sampled_scores = step_scores(t_s[after], discrete, 1.0)
    gains = scenario.plant.current_loop
    zero_cause = (f"eq (5)'s PI puts a zero at Ki/Kp = {gains.ki_v_per_a_s / gains.kp_v_per_a:.0f} rad/s in the "
                  "closed loop of eq (4), which a pure second order has not; with it the continuous loop "
                  f"rises in {continuous[0] * 1e3:.2f} ms and overshoots {continuous[1]:.1f} %")
    delay_cause = (f"the rest is the sampling: {1 / period_s / 1e3:g} kHz with the command one period late and "
                   f"held (1.5 periods, {1.5 * period_s * 1e6:.0f} us); the same loop sampled so, in closed form, "
                   f"rises in {sampled_scores[0] * 1e3:.2f} ms and overshoots {sampled_scores[1]:.1f} %")
    comparisons = (
        Comparison("t_r iq 10-90 % (paper: eq (5)'s design, zeta = 0.707)", "ms", ours[0] * 1e3, design[0] * 1e3,
                   None, f"{zero_cause}; {delay_cause}"),
        Comparison("M_p iq (paper: eq (5)'s design, zeta = 0.707)", "%", ours[1], design[1], None,
                   f"{zero_cause}; {delay_cause}"),
        Comparison("t_r iq (paper column: eqs (4)-(5) closed loop, continuous)", "ms", ours[0] * 1e3,
                   continuous[0] * 1e3, None, delay_cause),
        Comparison("M_p iq (paper column: eqs (4)-(5) closed loop, continuous)", "%", ours[1], continuous[1], None,
                   delay_cause),
        Comparison("t_r iq (paper column: the closed form sampled as the bench)", "ms", ours[0] * 1e3,
                   sampled_scores[0] * 1e3, period_s * 1e3,
                   "within a period: the crossings of a sampled response"),
        Comparison("M_p iq (paper column: the closed form sampled as the bench)", "%", ours[1], sampled_scores[1],
                   0.5, "the feedback's 0.01 A LSB is 0.5 % of the 2 A step"),
    )
    figure = _draw_fig3(context.folder("fig3") / "fig3_current_step.png", t_s, trace, step_a, fine_t, forms,
                        t_s[after], discrete)
    return Reproduction(
        ESPINA, "Fig. 3", "the current control loop: a 2 A q-axis step, rotor locked (full FOC)", comparisons,
        (Figure(figure, "iq after the step: the bench, eq (5)'s zeta = 0.707 design, the continuous closed loop of "
                        "eqs (4)-(5), and that loop sampled as the bench runs it; below, the q voltage"),),
        (report.folder,),
        notes=("The paper prints no number for Fig. 3; its design conditions are zeta = 0.707 and wn = sqrt(Ki/Lq) "
               "= 1532 rad/s (Section II). The controller under test runs the q and d current PIs at "
               f"{1 / period_s / 1e3:g} kHz and sends the dq voltage; the rotor is locked, so eqs (1)-(2) are "
               "eq (4). The 'paper' column of the last four rows is a closed form, not the paper."),
    )


def _draw_fig3(path: Path, t_s, trace, step_a, fine_t, forms, sampled_t, discrete) -> Path:
    from harness.plotting import new_figure, png_bytes

    figure, (top, bottom) = new_figure(2, 3.0)
    ms = 1e3
    shown = t_s >= -0.5e-3
    top.plot(t_s[shown] * ms, trace["iq_a"][shown], label="bench (full FOC, 20 kHz)", lw=1.6)
    top.plot(fine_t * ms, step_a * forms["design"], "--", label="eq (5) design, zeta = 0.707")
    top.plot(fine_t * ms, step_a * forms["continuous"], ":", label="eqs (4)-(5), continuous", lw=1.6)
    top.plot(sampled_t * ms, step_a * discrete, ".", ms=3, label="eqs (4)-(5), sampled as the bench")
    top.set_ylabel("iq (A)")
    top.set_title("Fig. 3: current control loop, q-axis step")
    top.legend(loc="lower right", fontsize=8)
    bottom.plot(t_s[shown] * ms, trace["vq_v"][shown], label="vq applied")
    bottom.set_ylabel("vq (V)")
    bottom.set_xlabel("time after the step (ms)")
    bottom.set_xlim(-0.5, 6.0)
    path.write_bytes(png_bytes(figure))
    return path


# -- Fig. 6 ---------------------------------------------------------------------------------------------

def fig6(context: StudyContext) -> list[Reproduction]:
    bench = context.bench("fig6")
    short = {"scenario.duration_s": QUICK_DURATION_S} if context.quick else {}
    low = bench.compare(FIG6, overrides=short or None, folder=bench.out / "input_40v")
    normal = bench.compare(FIG6, overrides={**short, INPUT_V: NORMAL_INPUT_V}, folder=bench.out / "input_120v")
    aware = bench.compare(FIG6, list(AWARE), overrides={**short, "controller.speed_sees_voltage_limit": True},
                          folder=bench.out / "input_40v_aware")
    low_v = low.scenario.plant.converter.input_line_voltage_rms_v
    limit_v = low.scenario.plant.converter.voltage_limit_v
    comparisons = []
    for name, result in low.results.items():
        ours, theirs = float(result.scores["overshoot"]), float(normal.results[name].scores["overshoot"])
        saturated_ms = float(result.scores["voltage_saturated_time_s"]) * 1e3
        comparisons.append(Comparison(
            f"{name} M_p at {low_v:g} V (paper column: the same step at {NORMAL_INPUT_V:g} V)", "rad/s", ours, theirs,
            None, _cause(name, ours, theirs, saturated_ms, limit_v, low.scenario,
                         (float(result.scores["saturated_time_s"]) * 1e3,
                          float(normal.results[name].scores["saturated_time_s"]) * 1e3))))
    for name, result in aware.results.items():
        ours, theirs = float(result.scores["overshoot"]), float(low.results[name].scores["overshoot"])
        comparisons.append(Comparison(
            f"{name} M_p at {low_v:g} V, told of the voltage saturation (paper column: not told)", "rad/s", ours,
            theirs, None, "fed k_t iq, the torque the q current makes, as its saturated output while the current "
            "PIs are at the voltage limit, it stops integrating an error it cannot act on"))
    figure = _draw_fig6(context.folder("fig6") / "fig6_voltage_windup.png", low, normal, aware, low_v, limit_v)
    measured = low.results["conditioned"]
    load = {"frames_per_period": FRAMES_PER_PERIOD, "bits_per_frame": BITS_PER_FRAME,
            "rate_hz": 1 / low.scenario.control_period_s, "bits_per_s": float(measured.scores["bus_bits_per_s"]),
            "load_pct_at_1000_kbit_s": float(measured.scores["bus_load_at_1000_kbit_s_pct"]),
            "load_pct_at_500_kbit_s": float(measured.scores["bus_load_at_500_kbit_s_pct"])}
    highest_hz = 1e6 / (load["frames_per_period"] * load["bits_per_frame"])
    ticks = round(0.02 * highest_hz)
    at_highest = step_scores(np.arange(ticks) / highest_hz, sampled(low.scenario.plant, 1 / highest_hz, ticks), 1.0)
    bus = Reproduction(
        ESPINA, "Fig. 1's cascade on a bus", "the full-FOC loop's frames at the current loop's rate", (
            Comparison("bus load at 1 Mbit/s", "%", load["load_pct_at_1000_kbit_s"], None, None,
                       f"{load['frames_per_period']} frames a period (FocFeedback, FocTelemetry, VoltageCommand) x "
                       f"{load['bits_per_frame']} bits (8 bytes, worst-case stuffing) x {load['rate_hz']:g} Hz"),
            Comparison("bus load at 500 kbit/s", "%", load["load_pct_at_500_kbit_s"]),
            Comparison("bits/s counted by the bench (a whole run, the 10 ms frames too)", "kbit/s",
                       measured.timing["bits_per_s"] / 1e3, load["bits_per_s"] / 1e3, None,
                       "the reference and PlantStatus every 10 ms add 27 kbit/s; PlantStatus on each change of the "
                       "converter's VoltageLimited flag (it toggles at the limit) and the run's ends the rest"),
            Comparison("highest current-loop rate 1 Mbit/s carries (3 frames a period)", "kHz", highest_hz / 1e3),
            Comparison("M_p iq of eq (5)'s loop sampled at that rate (closed form, 20 ms)", "%", at_highest[1], None,
                       None, f"1.5 periods of delay ({1.5e6 / highest_hz:.0f} us) against 1/wn = 653 us: unstable"),
        ), runs=(low.folder,),
        notes=(f"Fig. 1's current loop closed over classic CAN needs {load['bits_per_s'] / 1e6:.1f} Mbit/s at "
               f"{load['rate_hz'] / 1e3:g} kHz, {load['load_pct_at_1000_kbit_s'] / 100:.1f}x what 1 Mbit/s carries; "
               f"at the {highest_hz / 1e3:.2f} kHz that fits, eq (5)'s gains are unstable. On a real bus the current "
               "loop stays in the drive (the speed-loop kind), or the bus is CAN FD."),
    )
    return [Reproduction(
        ESPINA, "Fig. 6", f"the D.C. (converter) voltage limitation: Table II's step with {low_v:g} V in", tuple(
            comparisons),
        (Figure(figure, f"speed after the 100 rad/s step at {low_v:g} V in (|v_dq| <= {limit_v:.1f} V), whole and "
                        f"zoomed on the overshoots, and at {NORMAL_INPUT_V:g} V, every strategy; below, |v_dq*| "
                        f"against the limit at {low_v:g} V"),),
        (low.folder, normal.folder, aware.folder),
        notes=(f"{low_v:g} V in: |v_dq| <= {limit_v:.1f} V. Full acceleration (iq = 5.8 A) needs more from 55 rad/s "
               "on, so the voltage saturates over the second half of the rise, while 100 rad/s at no load needs "
               "18.4 V and still settles. The speed PI's output is limited by the torque limit only (Fig. 1 as "
               "drawn); the strategies that use the saturation can be told of the current loop's as an option "
               "(controller.speed_sees_voltage_limit). The paper prints no number for Fig. 6: the 'paper' column "
               f"is the bench's own step at {NORMAL_INPUT_V:g} V."
               + (f" Quick: {QUICK_DURATION_S:g} s runs (no anti-windup does not settle in them)." if context.quick
                  else "")),
    ), bus]


def _cause(name: str, ours: float, theirs: float, saturated_ms: float, limit_v: float, scenario,
           torque_saturated_ms: tuple[float, float]) -> str:
    base_speed = limit_v / (scenario.plant.motor.magnet_flux_wb * scenario.plant.motor.pole_pairs)
    if name == "none":
        return (f"the integrator runs away at both inputs; at the lower one the speed cannot pass the base speed, "
                f"limit / (lambda P) = {base_speed:.0f} rad/s, so the overshoot is capped there")
    if name in ("clamp", "dead_zone"):
        return ("the integrator is held at its own limit whatever saturates: the voltage limit slows the rise "
                f"({saturated_ms:.0f} ms at the limit) but leaves the overshoot as it was")
    if ours > theirs:
        return (f"the speed PI, saturated by the torque limit only, integrates while the q current is held by the "
                f"voltage limit ({saturated_ms:.0f} ms): windup the torque-limit reading cannot see")
    low_ms, normal_ms = torque_saturated_ms
    return (f"less, though the voltage is at its limit for {saturated_ms:.0f} ms: its output is at the torque limit "
            f"{low_ms:.1f} ms against {normal_ms:.1f} ms, and its tracking term (G = 0.5) bleeds the integrator "
            "over that longer time; this reading is not checked further")


def _draw_fig6(path: Path, low, normal, aware, low_v: float, limit_v: float) -> Path:
    from harness.plotting import new_figure, png_bytes
    from harness.view.series import STRATEGY_COLOURS

    figure, (whole, zoom_low, zoom_normal, voltage) = new_figure(4, 2.6, sharex=False)
    ms = 1e3
    colours = {name: tuple(c / 255 for c in STRATEGY_COLOURS[i % len(STRATEGY_COLOURS)])
               for i, name in enumerate(low.results)}
    for name, result in low.results.items():
        trace, other = result.trace, normal.results[name].trace
        whole.plot(trace["t_s"] * ms, trace["speed_rad_s"], color=colours[name], label=name)
        zoom_low.plot(trace["t_s"] * ms, trace["speed_rad_s"], color=colours[name], label=name)
        zoom_normal.plot(other["t_s"] * ms, other["speed_rad_s"], color=colours[name], label=name)
        voltage.plot(trace["t_s"] * ms, np.hypot(trace["vd_command_v"], trace["vq_command_v"]), color=colours[name],
                     lw=0.8)
    for name, result in aware.results.items():
        trace = result.trace
        zoom_low.plot(trace["t_s"] * ms, trace["speed_rad_s"], "--", color=colours[name], lw=1.0,
                      label=f"{name}, told of the voltage limit")
    whole.set_title(f"Fig. 6: {low_v:g} V in, |v_dq| <= {limit_v:.1f} V")
    zoom_low.set_title(f"{low_v:g} V in, zoomed (dashed: told of the voltage saturation)")
    zoom_normal.set_title(f"{NORMAL_INPUT_V:g} V in (Table II), zoomed")
    for ax in (whole, zoom_low, zoom_normal):
        ax.set_ylabel("speed (rad/s)")
        ax.axhline(100.0, color="grey", lw=0.6)
    for ax, (t0, t1) in ((zoom_low, (54, 80)), (zoom_normal, (46, 72))):
        ax.set_xlim(t0, t1)
        ax.set_ylim(97.0, 106.0)
    zoom_low.legend(loc="upper right", fontsize=6, ncol=3)
    whole.legend(loc="lower right", fontsize=7, ncol=3)
    voltage.axhline(limit_v, color="k", lw=0.8, ls=":")
    voltage.set_ylabel("|v_dq*| (V)")
    voltage.set_xlabel("time (ms)")
    path.write_bytes(png_bytes(figure))
    return path
