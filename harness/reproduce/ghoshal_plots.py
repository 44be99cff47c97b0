"""The figures of the study ``ghoshal_figures``, drawn like Ghoshal and John's: y and y' against time for the
open-loop figures (their oscilloscope pictures, Figs. 2-12), a Bode plot for Fig. 7, the current on its
reference for Fig. 13, and the THD grid and K_lim sweep the paper describes in words and eq (9).

Matplotlib through :func:`harness.plotting.new_figure` (imported when a figure is drawn, never at import)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from harness.analysis.ac import pr_response
from harness.plotting import colours, new_figure, png_bytes


def png(figure) -> bytes:
    return png_bytes(figure)


def _saturated_output_v(report, strategy: str) -> np.ndarray:
    """y' as the controller commanded it (the phase voltage command back in the controller's unit)."""
    trace = report[strategy].trace
    return trace["va_command_v"] / report.scenario.controller.phase_voltage_v(1.0)


def scope(report, strategies: list[str], title: str, y_ss_v: float | None = None):
    """One panel per strategy: y (solid) and y' (dashed) of phase a against time, the limits dotted, and
    eq (9)'s Y_ss dashed when given."""
    figure, axes = new_figure(len(strategies), 2.6)
    limit = report.scenario.controller.gains.output_limit_v
    colour = colours(strategies)
    for ax, strategy in zip(axes, strategies):
        trace = report[strategy].trace
        t_ms = trace["t_s"] * 1e3
        ax.plot(t_ms, trace["ya_v"], color=colour[strategy], lw=1.0, label="y")
        ax.plot(t_ms, _saturated_output_v(report, strategy), color="black", lw=1.0, ls="--", label="y'")
        for sign in (1, -1):
            ax.axhline(sign * limit, color="grey", ls=":", lw=1.0)
        if y_ss_v is not None:
            ax.axhline(y_ss_v, color="tab:red", ls="--", lw=0.8, label=f"eq (9): {y_ss_v:.4g} V")
        ax.set_ylabel("V")
        ax.set_title(f"{title}: {strategy}", fontsize=9)
        ax.legend(loc="lower right", fontsize=8, ncols=3)
    axes[-1].set_xlabel("time (ms)")
    return figure


def bode(report):
    """Fig. 7: e -> y's gain and phase at each tone (points) on eq (10) and (11)-(13) (lines)."""
    scenario = report.scenario
    gains, period_s = scenario.controller.gains, scenario.control_period_s
    figure, (gain, phase) = new_figure(2, 3.0)
    omega = np.geomspace(20.0, 4000.0, 2000)
    for response, label, style in ((pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s), "eq (10)", "-"),
                                   (pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s, period_s),
                                    "(11)-(13)", "--")):
        gain.plot(omega, 20 * np.log10(np.abs(response)), style, color="black", lw=1.0, label=label)
        phase.plot(omega, np.degrees(np.angle(response)), style, color="black", lw=1.0, label=label)
    colour = colours(list(report.results))
    for (strategy, result), marker in zip(report.results.items(), ("o", "x")):
        rows = result.raw["frequency_response"]
        w = [row["omega_rad_s"] for row in rows]
        gain.plot(w, [row["gain_db"] for row in rows], marker, color=colour[strategy], label=f"{strategy}, measured")
        phase.plot(w, [row["phase_deg"] for row in rows], marker, color=colour[strategy], label=f"{strategy}, measured")
    gain.set_xscale("log")
    gain.set_ylabel("gain e -> y (dB)")
    gain.set_title("Fig. 7: the resonant part, Ki = 2000, w = 314 rad/s", fontsize=9)
    phase.set_ylabel("phase (deg)")
    phase.set_xlabel("w (rad/s)")
    gain.legend(fontsize=8)
    return figure


def tracking(report, strategies: list[str], title: str, cycles: float = 3.0):
    """Fig. 13: the phase-a current on its reference over the last ``cycles`` cycles, and y."""
    scenario = report.scenario
    period = 2 * math.pi / scenario.waveform.omega_rad_s
    figure, (current, output) = new_figure(2, 3.0)
    colour = colours(strategies)
    first = report[strategies[0]].trace
    start_s = scenario.duration_s - cycles * period
    keep = first["t_s"] >= start_s
    current.plot(first["t_s"][keep] * 1e3, first["ia_ref_a"][keep], color="black", ls="--", lw=1.2, label="reference")
    for strategy in strategies:
        trace = report[strategy].trace
        keep = trace["t_s"] >= start_s
        current.plot(trace["t_s"][keep] * 1e3, trace["ia_a"][keep], color=colour[strategy], lw=1.0, label=strategy)
        output.plot(trace["t_s"][keep] * 1e3, np.clip(trace["ya_v"][keep], -20, 20), color=colour[strategy], lw=1.0,
                    label=strategy)
    limit = scenario.controller.gains.output_limit_v
    for sign in (1, -1):
        output.axhline(sign * limit, color="grey", ls=":", lw=1.0)
    current.set_ylabel("current, phase a (A)")
    current.set_title(title, fontsize=9)
    output.set_ylabel("y, phase a (V; shown within +-20)")
    output.set_xlabel("time (ms)")
    current.legend(loc="upper right", fontsize=8, ncols=3)
    return figure


def thd_grid(grid: Mapping[tuple[float, float], float]):
    """THD of y against the input amplitude, a line per output limit; and against E / Y_max, every point."""
    figure, (by_input, by_ratio) = new_figure(2, 3.0, sharex=False)
    limits = sorted({y for _, y in grid})
    colour = colours([f"{y:g}" for y in limits])
    for y in limits:
        inputs = sorted(e for e, limit in grid if limit == y)
        thd = [grid[(e, y)] for e in inputs]
        by_input.plot(inputs, thd, "o-", color=colour[f"{y:g}"], label=f"Y_max = {y:g} V")
        by_ratio.plot([e / y for e in inputs], thd, "o", color=colour[f"{y:g}"], label=f"Y_max = {y:g} V")
    for ax in (by_input, by_ratio):
        ax.set_xscale("log")
        ax.set_ylabel("THD of y (%)")
        ax.legend(fontsize=8)
    by_input.set_title("Method 2 (K_lim = 10, Kp = 0.8, Ki = 125) under a sustained error at w", fontsize=9)
    by_input.set_xlabel("input amplitude E (V; 0.5 V = 0.1 pu, Fig. 12)")
    by_ratio.set_xlabel("E / Y_max")
    return figure


def k_lim_sweep(points: Mapping[float, Mapping[str, float]], y_ss: Callable[[float], float],
                dead_band: Callable[[float], float]):
    """eq (9) against K_lim, the 16-bit dead band below it, and the bench's last y; below, the shortfall
    times K_lim, which the dead band makes a constant (its width in volts at K_lim = 1)."""
    figure, (ax, shortfall) = new_figure(2, 3.2)
    k = np.geomspace(min(points) / 1.5, max(points) * 1.5, 200)
    line = np.array([y_ss(value) for value in k])
    band = np.array([dead_band(value) for value in k])
    ax.plot(k, line, color="black", lw=1.0, label="eq (9): Y_max + E / K_lim")
    ax.fill_between(k, line - band, line, color="grey", alpha=0.3, label="the 16-bit dead band")
    shortfall.fill_between(k, 0 * k, band * k, color="grey", alpha=0.3, label="the 16-bit dead band")
    strategies = sorted({s for row in points.values() for s in row})
    colour = colours(strategies)
    for strategy, marker in zip(strategies, ("x", "o")):
        ax.plot(list(points), [row[strategy] for row in points.values()], marker, color=colour[strategy],
                label=strategy, mfc="none")
        shortfall.plot(list(points), [(y_ss(k_lim) - row[strategy]) * k_lim for k_lim, row in points.items()],
                       marker, color=colour[strategy], label=strategy, mfc="none")
    ax.set_xscale("log")
    ax.set_ylabel("Y_ss (V)")
    ax.set_title("The tracking PI's steady state under e = 1.25 (Kp = 1.33, Ki = 20.7, Y_max = 5 V)", fontsize=9)
    shortfall.set_ylabel("(eq (9) - y) x K_lim (V)")
    shortfall.set_xlabel("K_lim")
    for axis in (ax, shortfall):
        axis.legend(fontsize=8)
    return figure
