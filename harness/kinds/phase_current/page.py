"""The phase-current loop on report.html (Ghoshal and John, Figs. 2-13): phase a of every strategy, its
controller output y against the output limit with each rollover of a 16-bit word marked, the phase voltage
command, and a stepped-sine run's frequency response against eq (10) and the realisation (11)-(13)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.plotting import PageFigure, PageTraces, colours, new_figure
from harness.report import run_marks

#: Rollovers marked per strategy at most (a wound-up 16-bit PR wraps every few periods: the first ones say it).
MAX_ROLLOVER_MARKS = 200


def rollover_instants(traces: PageTraces, strategy: str, span_v: float,
                      limit: int = MAX_ROLLOVER_MARKS) -> tuple[np.ndarray, np.ndarray]:
    """The times (s) and values (V) of y_a just after each wrap: a jump of more than half the word's span
    between answered samples (``harness.analysis.ac.count_rollovers``, the score's rule), the first
    ``limit`` of them."""
    times, values = [], []
    previous_t, previous_y = np.empty(0), np.empty(0)
    for chunk in traces.chunks(strategy, ["ya_v"]):
        answered = np.isfinite(chunk["ya_v"])
        t = np.concatenate([previous_t, chunk["t_s"][answered]])
        y = np.concatenate([previous_y, chunk["ya_v"][answered]])
        jumps = np.flatnonzero(np.abs(np.diff(y)) > span_v / 2) + 1
        times.append(t[jumps])
        values.append(y[jumps])
        previous_t, previous_y = t[-1:], y[-1:]
        if sum(len(part) for part in times) >= limit:
            break
    return np.concatenate(times or [np.empty(0)])[:limit], np.concatenate(values or [np.empty(0)])[:limit]


def page_figures(scenario, report: Mapping[str, Any], traces: PageTraces) -> list[PageFigure]:
    """Phase a: the current against its reference (closed loop) or the stimulus e (open loop), the output
    y against its limits with the rollovers, the phase voltage command; then the frequency response."""
    results = {name: report["results"][name] for name in traces.strategies}
    if not results:
        return []
    colour = colours(list(report["results"]))
    ends = [traces.end_s(name) for name in results]
    t_end_s = max((t for t in ends if math.isfinite(t)), default=0.0)
    t_end_s = t_end_s if t_end_s > 0 else scenario.duration_s  # no trace has a second tick
    limit_v = scenario.controller.gains.output_limit_v
    fmt = scenario.controller.fixed_point
    span_v = (1 << fmt.word_bits) * fmt.lsb_v
    figure, axes = new_figure(3, 2.8)
    first = next(iter(results))
    if scenario.open_loop:
        t, y = traces.series(first, "ea_v", 0.0, t_end_s)
        axes[0].plot(t * 1e3, y, color="black", lw=1.0, label="stimulus e")
        axes[0].set_ylabel("error e, phase a (V)")
    else:
        t, y = traces.series(first, "ia_ref_a", 0.0, t_end_s)
        axes[0].plot(t * 1e3, y, color="black", ls="--", lw=1.0, label="reference", zorder=5)
        for name in results:
            t, y = traces.series(name, "ia_a", 0.0, t_end_s)
            axes[0].plot(t * 1e3, y, color=colour[name], lw=1.0, label=name + run_marks(results[name]))
        axes[0].set_ylabel("current, phase a (A)")
    marked = []
    for name, result in results.items():
        t, y = traces.series(name, "ya_v", 0.0, t_end_s)
        axes[1].plot(t * 1e3, y, color=colour[name], lw=1.0, label=name + run_marks(results[name]))
        if result.get("rollovers"):
            times, values = rollover_instants(traces, name, span_v)
            axes[1].plot(times * 1e3, values, "x", color=colour[name], ms=7, mew=1.5)
            marked.append(f"{name} {int(result['rollovers'])}"
                          + (f" (first at {result['first_rollover_s'] * 1e3:.1f} ms)"
                             if result.get("first_rollover_s") is not None else ""))
    for sign in (1, -1):
        axes[1].axhline(sign * limit_v, color="black", ls=":", lw=1.0, label="output limit" if sign > 0 else None)
    axes[1].set_ylabel("controller output y, phase a (V)")
    for name in results:
        t, y = traces.series(name, "va_command_v", 0.0, t_end_s)
        axes[2].plot(t * 1e3, y, color=colour[name], lw=1.0, label=name + run_marks(results[name]))
    axes[2].set_ylabel("phase voltage command a (V)")
    axes[2].set_xlabel("time (ms)")
    axes[2].set_xlim(0.0, t_end_s * 1e3)
    for ax in axes[:2]:
        ax.legend(loc="upper right", fontsize=8, ncols=2)
    figures = [PageFigure(
        f"Phase a{' (' + report['paper']['figure'] + ')' if report['paper'].get('figure') else ''}",
        ("the stimulus" if scenario.open_loop else "the current against its reference")
        + f"; y, the controller's output before saturation, against its limits (+-{limit_v:g} V)"
        + (f"; rollovers of the {fmt.word_bits}-bit word (x): " + ", ".join(marked) if marked else "; no rollover")
        + "; the phase voltage command.", figure)]
    responses = {name: result["frequency_response"] for name, result in results.items()
                 if result.get("frequency_response")}
    if responses:
        figures.append(_frequency_response(responses, colour))
    return figures


def _frequency_response(responses: Mapping[str, list[Mapping[str, float]]], colour) -> PageFigure:
    """Fig. 7's Bode plot: e -> y measured at each tone, eq (10)'s continuous response and the exact one of
    the realisation (11)-(13)."""
    figure, (gain, phase) = new_figure(2, 3.0)
    reference = next(iter(responses.values()))
    omega = np.array([row["omega_rad_s"] for row in reference])
    for key, label, style in (("continuous", "eq (10)", "-"), ("discrete", "(11)-(13)", "--")):
        gain.plot(omega, [20 * math.log10(row[f"{key}_gain"]) for row in reference], style, color="black", lw=1.0,
                  label=label)
        phase.plot(omega, [row[f"{key}_phase_deg"] for row in reference], style, color="black", lw=1.0, label=label)
    for name, rows in responses.items():
        w = [row["omega_rad_s"] for row in rows]
        gain.plot(w, [row["gain_db"] for row in rows], "o", color=colour[name], label=f"{name}, measured")
        phase.plot(w, [row["phase_deg"] for row in rows], "o", color=colour[name], label=f"{name}, measured")
    gain.set_xscale("log")
    gain.set_ylabel("gain e -> y (dB)")
    phase.set_ylabel("phase e -> y (deg)")
    phase.set_xlabel("w (rad/s)")
    gain.legend(fontsize=8)
    return PageFigure("Frequency response (Fig. 7)",
                      "e -> y at each tone of the stepped sine, measured (points), against eq (10)'s continuous "
                      "response and the exact response of the realisation (11)-(13) (lines).", figure)
