"""The speed loop on report.html: the step response of every strategy overlaid, zoomed on the transient as
Espina et al.'s Fig. 13 is, and the whole run with the torque command and the integrator."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from harness.kinds.speed_loop.views import mark_values, zoom
from harness.plotting import PageFigure, PageTraces, colours, new_figure, padded
from harness.report import run_marks

#: Score markers drawn at each strategy's instants (views.MARKS), and their symbols.
MARKERS = {"scores/rise": ("rise", "o"), "scores/peak": ("peak", "^"), "scores/settling": ("settling", "s")}


def settles(result: Mapping[str, Any]) -> bool:
    settling = result.get("settling_time_s")
    return settling is not None and math.isfinite(settling)


def page_figures(scenario, report: Mapping[str, Any], traces: PageTraces) -> list[PageFigure]:
    """Fig. 13's zoom (:func:`harness.kinds.speed_loop.views.zoom`, the rerun compare's too), then the whole
    run: speed, torque command against the torque limit, the speed PI's integrator."""
    results = {name: report["results"][name] for name in traces.strategies}
    if not results:
        return []
    colour = colours(list(report["results"]))
    ends = {name: traces.end_s(name) for name in results}
    t_end_s = max((t for t in ends.values() if math.isfinite(t)), default=0.0)
    t_end_s = t_end_s if t_end_s > 0 else scenario.duration_s  # no trace has a second tick
    marks = {name: mark_values(scenario, _nan_for_none(result), ends[name] if math.isfinite(ends[name])
                                     else t_end_s) for name, result in results.items()}
    window = zoom(scenario, {name: _nan_for_none(result) for name, result in results.items()})
    (t_from_s, t_to_s), (low, high) = window.time_s, window.value
    scaled_by = [name for name, result in results.items() if settles(result)]
    off_scale = [name for name, result in results.items()
                 if result.get("peak_value") is not None and not low <= result["peak_value"] <= high]

    figure, axes = new_figure(1, 4.6, sharex=False)
    ax = axes[0]
    _speed(ax, traces, results, colour, marks, t_from_s, t_to_s)
    ax.set_xlim(t_from_s * 1e3, t_to_s * 1e3)
    ax.set_ylim(low, high)
    ax.set_ylabel("speed (rad/s)")
    ax.set_xlabel("time (ms)")
    ax.set_title("the transient: every strategy's step response, the reference and the settling band")
    for i, name in enumerate(off_scale):
        result = results[name]
        ax.annotate(f"{name}: peak {result['peak_value']:.1f} rad/s at {result['peak_time_s'] * 1e3:.1f} ms "
                    "(off scale, above)", xy=(0.01, 0.97 - 0.07 * i), xycoords="axes fraction", ha="left",
                    va="top", color=colour[name], fontsize=9)
    _legend(ax, with_markers=True)
    zoomed = PageFigure(
        "Step response, zoomed (Fig. 13)",
        f"{t_from_s * 1e3:.1f} to {t_to_s * 1e3:.1f} ms, as the rerun recording's compare view zooms; the speed "
        f"axis is set by the strategies that settle ({', '.join(scaled_by) or 'none of them: the paper'})"
        + (f"; off scale: {', '.join(off_scale)}" if off_scale else "")
        + ". Markers: rise (o), peak (^) and settling (s) instants of each strategy's scores.", figure)

    figure, axes = new_figure(3, 2.8)
    t_from_s = min(0.0, scenario.step_time_s)
    _speed(axes[0], traces, results, colour, marks, t_from_s, t_end_s, markers=False)
    axes[0].set_ylabel("speed (rad/s)")
    axes[0].set_title("the whole run")
    for name in results:
        t, y = traces.series(name, "torque_command_nm", t_from_s, t_end_s)
        axes[1].plot(t * 1e3, y, color=colour[name], lw=1.0, label=name + run_marks(results[name]))
    limit = scenario.controller.torque_limit_nm
    for sign in (1, -1):
        axes[1].axhline(sign * limit, color="black", ls=":", lw=1.0, label="torque limit" if sign > 0 else None)
    axes[1].set_ylabel("torque command (N.m)")
    integrator_off = _integrator(axes[2], traces, results, colour, scaled_by, t_from_s, t_end_s)
    axes[2].set_ylabel("integrator (N.m)")
    axes[2].set_xlabel("time (ms)")
    axes[2].set_xlim(t_from_s * 1e3, t_end_s * 1e3)
    _legend(axes[0])
    axes[1].legend(handles=axes[1].get_legend_handles_labels()[0][-1:], loc="lower right", fontsize=8)
    whole = PageFigure(
        "The whole run: speed, torque command, integrator",
        f"0 to {t_end_s * 1e3:.0f} ms, unzoomed; the torque command against the torque limit "
        f"(+-{limit:g} N.m); the speed PI's integrator"
        + (f", its axis set by {', '.join(scaled_by)} (off scale: {', '.join(integrator_off)})"
           if integrator_off else "") + ".", figure)
    return [zoomed, whole]


def _nan_for_none(result: Mapping[str, Any]) -> dict[str, Any]:
    """A result of report.json (null where a score is undefined) as the scores were (NaN)."""
    return {key: math.nan if value is None else value for key, value in result.items()}


def _speed(ax, traces: PageTraces, results, colour, marks, t_from_s: float, t_to_s: float,
           markers: bool = True) -> None:
    first = next(iter(results))
    t, y = traces.series(first, "speed_ref_rad_s", t_from_s, t_to_s)
    ax.plot(t * 1e3, y, color="black", ls="--", lw=1.0, label="reference", zorder=5)
    for name in results:
        t, y = traces.series(name, "speed_rad_s", t_from_s, t_to_s)
        ax.plot(t * 1e3, y, color=colour[name], lw=1.3, label=name + run_marks(results[name]))
    bands = set()
    for name, values in marks.items():
        upper, lower = values.get("scores/settling_band/upper"), values.get("scores/settling_band/lower")
        if upper is not None and settles(results[name]):
            bands.add((float(lower[1][0]), float(upper[1][0])))
        if not markers:
            continue
        for path, (_, symbol) in MARKERS.items():
            if path in values:
                instants, speeds = values[path]
                ax.plot(instants * 1e3, speeds, symbol, color=colour[name], ms=6, mec="black", mew=0.5)
    for i, (low, high) in enumerate(sorted(bands)):
        ax.axhspan(low, high, color="grey", alpha=0.18, lw=0, label="settling band" if i == 0 else None)


def _integrator(ax, traces: PageTraces, results, colour, scaled_by: Sequence[str], t_from_s: float,
                t_to_s: float) -> list[str]:
    """Each strategy's integrator; the axis set by the strategies that settle; those beyond it, returned."""
    extremes = {}
    for name in results:
        t, y = traces.series(name, "integrator_nm", t_from_s, t_to_s)
        ax.plot(t * 1e3, y, color=colour[name], lw=1.0, label=name + run_marks(results[name]))
        finite = y[np.isfinite(y)]
        extremes[name] = (float(finite.min()), float(finite.max())) if len(finite) else None
    scale = [extremes[name] for name in scaled_by if extremes.get(name)]
    if not scale:
        return []
    low, high = padded(min(e[0] for e in scale), max(e[1] for e in scale), 0.1)
    ax.set_ylim(low, high)
    off = [name for name, e in extremes.items() if e and (e[0] < low or e[1] > high)]
    for i, name in enumerate(off):
        ax.annotate(f"{name}: up to {max(abs(extremes[name][0]), abs(extremes[name][1])):.1f} N.m (off scale)",
                    xy=(0.99, 0.85 - 0.1 * i), xycoords="axes fraction", ha="right", color=colour[name], fontsize=9)
    return off


def _legend(ax, with_markers: bool = False) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if with_markers:
        from matplotlib.lines import Line2D

        for label, symbol in MARKERS.values():
            handles.append(Line2D([], [], ls="", marker=symbol, color="white", mec="black", label=label))
            labels.append(label)
    ax.legend(handles, labels, loc="lower right", fontsize=8, ncols=2)
