"""The speed loop on report.html: the step response of every strategy overlaid, zoomed on the transient as
Espina et al.'s Fig. 13 is, and the whole run with the torque command and the integrator."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness.kinds.speed_loop.views import mark_values
from harness.plotting import PageFigure, PageTraces, colours, new_figure, padded
from harness.report import run_marks

#: The zoom's time axis: from this share of the slowest settling time before the step to this share after
#: it (Fig. 13 shows the step and a little past the last strategy's settling).
ZOOM_BEFORE = 0.05
ZOOM_AFTER = 1.25
#: Score markers drawn at each strategy's instants (views.MARKS), and their symbols.
MARKERS = {"scores/rise": ("rise", "o"), "scores/peak": ("peak", "^"), "scores/settling": ("settling", "s")}


@dataclass(frozen=True)
class Zoom:
    """Fig. 13's window: times in s, speeds in rad/s; ``scaled_by`` the strategies that settle (their
    peaks and bands set the speed axis), ``off_scale`` those whose peak is above it (``none``'s windup)."""

    t_from_s: float
    t_to_s: float
    speed_low_rad_s: float
    speed_high_rad_s: float
    scaled_by: tuple[str, ...]
    off_scale: tuple[str, ...]


def settles(result: Mapping[str, Any]) -> bool:
    settling = result.get("settling_time_s")
    return settling is not None and math.isfinite(settling)


def band_rad_s(scenario, result: Mapping[str, Any]) -> float | None:
    """The settling band's half width around a result's final value (the scenario's scoring), or None."""
    final = result.get("final_value")
    if final is None or not math.isfinite(final):
        return None
    scoring = scenario.scoring
    basis = abs(final if scoring.settling_band_basis == "final_value" else final - scenario.step_start_rad_s)
    return scoring.settling_band * basis


def zoom(scenario, results: Mapping[str, Mapping[str, Any]], t_end_s: float) -> Zoom:
    """The transient's window (Fig. 13): from a little before the step to after the slowest settling, the
    speed axis from the step's start to the highest peak and band of the strategies that settle. With none
    settling, the whole run and every peak."""
    step_s = scenario.step_time_s
    settled = [name for name, result in results.items() if settles(result)]
    scaling = settled or list(results)
    slowest_s = max((results[name]["settling_time_s"] for name in settled), default=t_end_s - step_s)
    t_from_s = step_s - ZOOM_BEFORE * slowest_s
    t_to_s = min(step_s + ZOOM_AFTER * slowest_s, t_end_s) if settled else t_end_s
    lows, highs = [scenario.step_start_rad_s], [scenario.step_start_rad_s]
    for name in scaling:
        result = results[name]
        for key in ("peak_value", "final_value", "start_value"):
            value = result.get(key)
            if value is not None and math.isfinite(value):
                lows.append(value)
                highs.append(value)
        band = band_rad_s(scenario, result)
        if band is not None:
            lows.append(result["final_value"] - band)
            highs.append(result["final_value"] + band)
    low, high = padded(min(lows), max(highs), 0.04)
    off = tuple(name for name, result in results.items()
                if result.get("peak_value") is not None and not low <= result["peak_value"] <= high)
    return Zoom(t_from_s, t_to_s, low, high, tuple(scaling), off)


def overshoot_zoom(scenario, results: Mapping[str, Mapping[str, Any]], window: Zoom) -> Zoom | None:
    """A closer look at the overshoots of the strategies that settle: from the first rise instant to the
    window's end, the speed axis from the band's lower edge to the highest of their peaks."""
    settled = [name for name in window.scaled_by if settles(results[name])]
    if not settled:
        return None
    step_s = scenario.step_time_s
    rise = [results[name]["rise_time_s"] for name in settled if results[name].get("rise_time_s") is not None]
    t_from_s = step_s + 0.9 * min(rise) if rise else window.t_from_s
    finals = [results[name]["final_value"] for name in settled]
    bands = [band_rad_s(scenario, results[name]) or 0.0 for name in settled]
    peaks = [results[name].get("peak_value") or final for name, final in zip(settled, finals)]
    low = min(final - max(band, 0.5 * (peak - final)) for final, band, peak in zip(finals, bands, peaks))
    high = max(max(peaks), max(final + band for final, band in zip(finals, bands)))
    low, high = padded(low, high, 0.1)
    return Zoom(t_from_s, window.t_to_s, low, high, tuple(settled), ())


def page_figures(scenario, report: Mapping[str, Any], traces: PageTraces) -> list[PageFigure]:
    """Fig. 13's zoom (and a closer one on the overshoots), then the whole run: speed, torque command
    against the torque limit, the speed PI's integrator."""
    results = {name: report["results"][name] for name in traces.strategies}
    if not results:
        return []
    colour = colours(list(report["results"]))
    ends = {name: traces.end_s(name) for name in results}
    t_end_s = max((t for t in ends.values() if math.isfinite(t)), default=0.0)
    t_end_s = t_end_s if t_end_s > 0 else scenario.duration_s  # no trace has a second tick
    marks = {name: mark_values(scenario, _nan_for_none(result), ends[name] if math.isfinite(ends[name])
                                     else t_end_s) for name, result in results.items()}
    window = zoom(scenario, results, t_end_s)
    closer = overshoot_zoom(scenario, results, window)

    figure, axes = new_figure(2 if closer else 1, 4.2, sharex=False)
    panels = [(axes[0], window, "transient")] + ([(axes[1], closer, "overshoots")] if closer else [])
    for ax, view, _ in panels:
        _speed(ax, traces, results, colour, marks, view.t_from_s, view.t_to_s)
        ax.set_xlim(view.t_from_s * 1e3, view.t_to_s * 1e3)
        ax.set_ylim(view.speed_low_rad_s, view.speed_high_rad_s)
        ax.set_ylabel("speed (rad/s)")
    axes[-1].set_xlabel("time (ms)")
    axes[0].set_title("the transient: every strategy's step response, the reference and the settling band")
    if closer:
        axes[1].set_title("the overshoots of the strategies that settle")
    for i, name in enumerate(window.off_scale):
        result = results[name]
        axes[0].annotate(f"{name}: peak {result['peak_value']:.1f} rad/s at {result['peak_time_s'] * 1e3:.1f} ms "
                         "(off scale, above)", xy=(0.01, 0.85 - 0.07 * i), xycoords="axes fraction", ha="left",
                         va="top", color=colour[name], fontsize=9)
    _legend(axes[0], with_markers=True)
    zoomed = PageFigure(
        "Step response, zoomed (Fig. 13)",
        f"{window.t_from_s * 1e3:.1f} to {window.t_to_s * 1e3:.1f} ms; the speed axis is set by the strategies "
        f"that settle ({', '.join(window.scaled_by)})"
        + (f"; off scale: {', '.join(window.off_scale)}" if window.off_scale else "")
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
    integrator_off = _integrator(axes[2], traces, results, colour, window.scaled_by, t_from_s, t_end_s)
    axes[2].set_ylabel("integrator (N.m)")
    axes[2].set_xlabel("time (ms)")
    axes[2].set_xlim(t_from_s * 1e3, t_end_s * 1e3)
    _legend(axes[0])
    axes[1].legend(handles=axes[1].get_legend_handles_labels()[0][-1:], loc="lower right", fontsize=8)
    whole = PageFigure(
        "The whole run: speed, torque command, integrator",
        f"0 to {t_end_s * 1e3:.0f} ms, unzoomed; the torque command against the torque limit "
        f"(+-{limit:g} N.m); the speed PI's integrator"
        + (f", its axis set by {', '.join(window.scaled_by)} (off scale: {', '.join(integrator_off)})"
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
