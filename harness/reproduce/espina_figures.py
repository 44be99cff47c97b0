"""Espina et al.'s figures of the speed loop that Tables II/III do not cover: Fig. 5 (the current limitation's
windup against the ideal loop), Fig. 8 (the ideal loop against the AW PI-limited), Fig. 13 (Table II's runs,
zoomed), Figs. 14-16 (the speed reversal, its load removal and its reversal zoomed) and Fig. 17 (a load
impact of 2.5 x rated torque).

The paper prints no number for these figures: each Comparison's ``paper`` is None and its Reproduction's notes
say what the figure shows. Every run is a bundled scenario (``scenarios/espina_fig*.toml``, Table II's for Fig.
13), each event scored over its own window (``harness.kinds.speed_loop.scores.score_events``, through the
runs' reports). ``context.quick`` shortens the runs and keeps three strategies of the five.

Measured here (``hil reproduce --study espina_figures``, 2 cores shared with other work, load 4-6): the full
study 28 s of wall time (48 s on a busier machine), the quick one (``--quick``) 19 s (58 s with four test files
running beside it); the figures' numbers are in docs/design.md, "Espina et al.'s figures".
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harness.kinds import kind_of
from harness.reproduce.items import ESPINA, Comparison, Figure, Reproduction, StudyContext

#: The anti-windup strategies of Figs. 13-17; the quick study's three (the best, the middle, the PI-limited).
AW_STRATEGIES = ("clamp", "dead_zone", "conditioned", "tracking", "tracking_gain")
QUICK_STRATEGIES = ("clamp", "conditioned", "tracking")
#: Fig. 17's load impact (N.m) and the drive's limit the preset has: no strategy can reject it.
IMPACT_NM = 1.6
PRESET_LIMIT_NM = 1.6


def study(context: StudyContext) -> list[Reproduction]:
    quick = context.quick
    strategies = list(QUICK_STRATEGIES if quick else AW_STRATEGIES)
    bench = context.bench("runs")
    limited = bench.compare("espina_fig5_current_limit", overrides={"scenario.duration_s": 0.2} if quick else None)
    ideal = bench.compare("espina_fig8_ideal", overrides={"scenario.duration_s": 0.1} if quick else None)
    table2 = bench.compare("espina_table2_no_load", overrides={"scenario.duration_s": 0.08} if quick else None)
    # quick: the reversal at 0.32 s (the load removal is back within 0.5 rad/s in 5.6 ms), 0.55 s in all
    reversal = bench.compare("espina_fig14_speed_reversal", strategies, overrides={
        "reference.steps": [{"time_s": 0.0, "speed_rad_s": 314.16}, {"time_s": 0.32, "speed_rad_s": -104.72}],
        "scenario.duration_s": 0.55} if quick else None)
    # `none` is not among Fig. 14's strategies: its overspeed trip, measured (the run ends at the trip's tick)
    runaway = bench.compare("espina_fig14_speed_reversal", ["none"], overrides={
        "scenario.duration_s": 0.36, "reference.steps": [{"time_s": 0.0, "speed_rad_s": 314.16}]})
    impact = bench.compare("espina_fig17_load_impact", strategies,
                           overrides={"scenario.duration_s": 0.25} if quick else None)
    at_preset = bench.compare("espina_fig17_load_impact", strategies[1:2] if quick else strategies, overrides={
        "plant.limits.torque_limit_nm": PRESET_LIMIT_NM, "controller.torque_limit_nm": PRESET_LIMIT_NM,
        **({"scenario.duration_s": 0.25} if quick else {})})
    folder = context.folder("figures")
    return [
        fig5(folder, limited, ideal),
        fig8(folder, limited, ideal),
        fig13(folder, table2),
        fig14(folder, reversal, runaway),
        fig15(folder, reversal),
        fig16(folder, reversal, table2),
        fig17(folder, impact, at_preset),
    ]


# --- the figures' parts -----------------------------------------------------------------------------------


def _events(report, strategy: str) -> list[dict[str, Any]]:
    return report.data["results"][strategy]["events"]


def _value(value: Any) -> float:
    return math.nan if value is None else float(value)


#: The ideal loop's line (its run is strategy `none`'s, whose colour is the limited PI's).
IDEAL_COLOUR = "tab:cyan"


def _draw(path: Path, panels: Sequence[tuple[str, Sequence[tuple], tuple[float, float] | None,
                                            tuple[float, float] | None]]) -> Path:
    """A PNG of stacked panels of speed against time: each (title, lines (label, report run, style[, colour]),
    time window (s), speed window), a line each run's speed in its strategy's colour (the page's) unless the
    line gives its own, the reference dashed."""
    from harness.plotting import colours, new_figure, png_bytes

    figure, axes = new_figure(len(panels), 3.2, sharex=False)
    palette = colours(list(AW_STRATEGIES) + ["none"])
    for ax, (title, lines, window_s, window) in zip(axes, panels):
        for i, (label, run, style, *colour) in enumerate(lines):
            t, speed = run.trace.t_s, run.trace.speed_rad_s
            keep = slice(None) if window_s is None else (t >= window_s[0]) & (t <= window_s[1])
            if i == 0:
                ax.plot(t[keep] * 1e3, run.trace.speed_ref_rad_s[keep], color="black", ls="--", lw=1.0,
                        label="reference")
            ax.plot(t[keep] * 1e3, speed[keep], style, color=colour[0] if colour else palette.get(run.strategy, "grey"),
                    lw=1.3, label=label)
        if window is not None:
            ax.set_ylim(*window)
        ax.set_title(title)
        ax.set_ylabel("speed (rad/s)")
        ax.set_xlabel("time (ms)")
        ax.legend(fontsize=8, loc="best", ncols=2)
    path.write_bytes(png_bytes(figure))
    return path


def _spread(values: Sequence[float]) -> float:
    return max(values) - min(values)


def _ranked(values: Mapping[str, float]) -> list[str]:
    return sorted(values, key=lambda name: values[name])


def _same_order(a: Mapping[str, float], b: Mapping[str, float]) -> tuple[int, int]:
    """(pairs of the strategies both have that ``a`` and ``b`` order alike, all such pairs)."""
    names = [name for name in a if name in b]
    pairs = list(itertools.combinations(names, 2))
    alike = sum((a[x] - a[y]) * (b[x] - b[y]) > 0 for x, y in pairs)
    return alike, len(pairs)


# --- Figs. 5 and 8 ----------------------------------------------------------------------------------------


def fig5(folder: Path, limited, ideal) -> Reproduction:
    none, linear = limited["none"], ideal["none"]
    png = _draw(folder / "fig5.png", [("Fig. 5: the PI limited to 1.6 N.m (none) against the ideal loop",
                                       [("limited PI (none)", none, "-"), ("ideal", linear, "-", IDEAL_COLOUR)], None,
                                       None)])
    return Reproduction(
        ESPINA, "Fig. 5", "the effect of the current limitation (the PI's output limited, no anti-windup)",
        (Comparison("none M_p", "rad/s", float(none.scores.overshoot)),
         Comparison("ideal M_p", "rad/s", float(linear.scores.overshoot)),
         Comparison("none t_s (0.5 %)", "ms", float(none.scores.settling_time_s) * 1e3,
                    cause="" if none.scores.settling_time_s.defined else "it has not settled by the run's end"),
         Comparison("ideal t_s (0.5 %)", "ms", float(linear.scores.settling_time_s) * 1e3),
         Comparison("none peak integrator", "N.m", float(none.scores.peak_integrator_nm),
                    cause="the integrator winds up while the output is held at the 1.6 N.m limit")),
        (Figure(png, "speed against time: the PI limited at 1.6 N.m winds up and rings about 100 rad/s; the "
                     "ideal loop (no limit in reach) is the second order of eqs (8)-(10)"),),
        (limited.folder, ideal.folder),
        "The paper prints no number: Fig. 5 shows the limited PI's response overshooting far past the reference "
        "and oscillating, against the ideal response. The ideal loop is espina_fig8_ideal (every limit of the "
        "drive out of reach: its torque command reaches 17.4 N.m).")


def fig8(folder: Path, limited, ideal) -> Reproduction:
    clamp, linear = limited["clamp"], ideal["none"]
    png = _draw(folder / "fig8.png", [("Fig. 8: the ideal loop and the AW PI-limited (clamp)",
                                       [("ideal", linear, "-", IDEAL_COLOUR), ("AW PI-limited (clamp)", clamp, "-")],
                                       (0, 0.1),
                                       None)])
    slower = float(clamp.scores.rise_time_s - linear.scores.rise_time_s) * 1e3
    less = float(linear.scores.overshoot - clamp.scores.overshoot)
    return Reproduction(
        ESPINA, "Fig. 8", "the ideal and the AW PI-limited speed responses",
        (Comparison("clamp t_r", "ms", float(clamp.scores.rise_time_s) * 1e3),
         Comparison("ideal t_r", "ms", float(linear.scores.rise_time_s) * 1e3,
                    cause="eq (8)'s continuous second order (zeta 0.626, w_n 392 rad/s) rises 0-100 % in 7.4 ms"),
         Comparison("clamp t_r - ideal t_r", "ms", slower,
                    cause="the torque limit: 100 rad/s at (1.6 N.m) / J = 2000 rad/s^2 takes 50 ms"),
         Comparison("clamp M_p", "rad/s", float(clamp.scores.overshoot)),
         Comparison("ideal M_p", "rad/s", float(linear.scores.overshoot),
                    cause="eq (8)'s second order overshoots 8.0 rad/s"),
         Comparison("ideal M_p - clamp M_p", "rad/s", less)),
        (Figure(png, "the first 100 ms: the PI-limited is slower than the ideal loop, and overshoots less"),),
        (limited.folder, ideal.folder),
        "The paper prints no number; its text: the AW slows the response down against the ideal one, and the "
        f"overshoot is reduced. On the bench: {slower:.1f} ms slower, {less:.1f} rad/s less overshoot.")


# --- Fig. 13 -------------------------------------------------------------------------------------------


def fig13(folder: Path, table2) -> Reproduction:
    runs = {name: table2[name] for name in table2.results if name in AW_STRATEGIES}
    scenario = _scenario(table2)
    zoom = kind_of(scenario).zoom(scenario, {name: table2.data["results"][name] for name in runs})
    png = _draw(folder / "fig13.png", [("Fig. 13: Table II's step, zoomed on the overshoots",
                                        [(name, run, "-") for name, run in runs.items()], zoom.time_s, zoom.value)])
    paper = table2.data["paper"]["results"]
    cause = ("the bench's Table II run (the Tables II/III study's); the dead zone's limit and G of eq (14) are not "
             "printed, the bench's readings are docs/decisions.md's")
    comparisons = tuple(Comparison(f"{name} M_p", "rad/s", float(run.scores.overshoot),
                                   paper.get(name, {}).get("overshoot_rad_s"), 0.5 if name in paper else None,
                                   cause if name in paper else "") for name, run in runs.items())
    ours = {name: float(run.scores.overshoot) for name, run in runs.items() if name in paper}
    alike, pairs = _same_order(ours, {name: paper[name]["overshoot_rad_s"] for name in ours})
    return Reproduction(
        ESPINA, "Fig. 13", "Table II's runs zoomed as Fig. 13 (the overshoots)",
        comparisons + (Comparison("pairs of strategies ranked by M_p as Table II", f"of {pairs}", alike),),
        (Figure(png, f"{zoom.time_s[0] * 1e3:.0f} to {zoom.time_s[1] * 1e3:.0f} ms, the rerun compare view's and "
                     "report.html's zoom (harness.kinds.speed_loop.views.zoom)"),),
        (table2.folder,),
        "Fig. 13 shows the overshoots of the strategies, whose values Table II prints (M_p, 0.5 rad/s accepted as "
        "in the Tables II/III study); ranked by overshoot on the bench: " + " < ".join(_ranked(ours)) + ".")


def _scenario(report):
    from harness.api import load_scenario

    data = report.data["scenario"]
    return load_scenario(data["path"], data["overrides"] or None)


# --- Figs. 14-16 ---------------------------------------------------------------------------------------


def fig14(folder: Path, reversal, runaway) -> Reproduction:
    runs = dict(reversal.results)
    removed_s, reversed_s = (event["time_s"] for event in _events(reversal, next(iter(runs)))[1:3])
    png = _draw(folder / "fig14.png", [(f"Fig. 14: the speed reversal (load removed at {removed_s:g} s, reversal "
                                        f"at {reversed_s:g} s)", [(name, run, "-") for name, run in runs.items()],
                                        None, None)])
    none = runaway["none"]
    comparisons = []
    for name, run in runs.items():
        first = _events(reversal, name)[0]
        comparisons.append(Comparison(f"{name} t_r to 314.16 rad/s", "ms", _value(first["rise_time_s"]) * 1e3,
                                      cause="0.96 N.m of accelerating torque (1.6 - 0.64), voltage-limited above "
                                            "about 274 rad/s"))
    first = next(iter(runs.values()))
    comparisons += [
        Comparison("voltage-limited time", "ms", float(first.scores.voltage_limited_time_s) * 1e3,
                   cause="back-EMF 58 V at 314 rad/s plus the full iq's R and wL drops pass the 84.9 V limit"),
        Comparison("highest speed of the AW strategies", "rad/s",
                   max(float(run.scores.peak_value) for run in runs.values()),
                   cause="under the 377 rad/s overspeed trip (1.2 x rated)"),
        Comparison("none: overspeed trip at", "ms", (none.fault.t_s if none.fault else math.nan) * 1e3,
                   cause="its integrator, wound up over the rise, overshoots past 377 rad/s"),
    ]
    return Reproduction(
        ESPINA, "Fig. 14", "the speed reversal: 0 -> 314.16 rad/s at full load, load removed, -104.72 rad/s",
        tuple(comparisons),
        (Figure(png, "every anti-windup strategy over the whole run (espina_fig14_speed_reversal)"),),
        (reversal.folder, runaway.folder),
        f"The paper prints no number, nor the reversal's instant: the bench reverses at {reversed_s:g} s, once the "
        "load removal's response is back within 0.5 rad/s. `none` is not drawn: it trips the drive's overspeed "
        f"protection ({none.fault.message if none.fault else 'no trip'}).")


def fig15(folder: Path, reversal) -> Reproduction:
    runs = dict(reversal.results)
    removal = {name: _events(reversal, name)[1] for name in runs}
    png = _draw(folder / "fig15.png", [("Fig. 15: the positive step's overshoot and the load removal",
                                        [(name, run, "-") for name, run in runs.items()], (0.26, 0.33),
                                        (311.0, 317.5))])
    dips = {name: _value(event["dip_rad_s"]) for name, event in removal.items()}
    recoveries = {name: _value(event["recovery_time_s"]) * 1e3 for name, event in removal.items()}
    saturated_ms = {}
    for name, run in runs.items():
        t = run.trace.t_s
        event = removal[name]
        window = (t >= event["time_s"]) & (t < event["end_s"])
        saturated_ms[name] = float(np.sum(run.trace.saturated[window] == 1)) * (t[1] - t[0]) * 1e3
    comparisons = [Comparison(f"{name} load-removal excursion", "rad/s", dips[name]) for name in runs]
    comparisons += [
        Comparison("spread of the excursions across strategies", "rad/s", _spread(list(dips.values())),
                   cause="each strategy meets the removal from the tail of its own step's settling"),
        Comparison("spread of the recovery times (into 0.5 rad/s)", "ms", _spread(list(recoveries.values()))),
        Comparison("time saturated after the load removal, most of any strategy", "ms", max(saturated_ms.values()),
                   cause="the removal's transient never takes the command to the torque limit: the loop is linear"),
    ]
    return Reproduction(
        ESPINA, "Fig. 15", "Fig. 14 zoomed on the positive step and the load removal",
        tuple(comparisons),
        (Figure(png, "260 to 330 ms: the positive step's overshoots (left), the load removal at 300 ms (right)"),),
        (reversal.folder,),
        "The paper prints no number: all the responses to the load change are linear and equal, the saturation "
        "not turning on. On the bench the excursions agree within the spread above and no strategy saturates.")


def fig16(folder: Path, reversal, table2) -> Reproduction:
    runs = dict(reversal.results)
    events = {name: _events(reversal, name)[2] for name in runs}
    start = events[next(iter(runs))]["time_s"]
    slowest_s = max(_value(event["settling_time_s"]) for event in events.values())
    rise_s = min(_value(event["rise_time_s"]) for event in events.values())
    png = _draw(folder / "fig16.png", [("Fig. 16: the reversal to -104.72 rad/s, zoomed",
                                        [(name, run, "-") for name, run in runs.items()],
                                        (start + rise_s - 0.1 * slowest_s, start + 1.1 * slowest_s),
                                        (-112.0, -95.0))])
    overshoots = {name: _value(event["overshoot"]) for name, event in events.items()}
    fig13_overshoots = {name: float(table2[name].scores.overshoot) for name in runs if name in table2.results}
    alike, pairs = _same_order(overshoots, fig13_overshoots)
    comparisons = [Comparison(f"{name} M_p of the reversal", "rad/s", overshoots[name]) for name in runs]
    comparisons += [Comparison(f"{name} t_s of the reversal", "ms", _value(events[name]["settling_time_s"]) * 1e3)
                    for name in runs]
    comparisons.append(Comparison("pairs of strategies ranked by M_p as in Fig. 13", f"of {pairs}", alike))
    return Reproduction(
        ESPINA, "Fig. 16", "Fig. 14 zoomed on the reversal",
        tuple(comparisons),
        (Figure(png, "the reversal's arrival at -104.72 rad/s: every strategy's overshoot below it"),),
        (reversal.folder, table2.folder),
        "The paper prints no number: the reversal shows the same tendency as Fig. 13. Ranked by overshoot, the "
        "reversal: " + " < ".join(_ranked(overshoots)) + "; Fig. 13 (Table II's step): "
        + " < ".join(_ranked(fig13_overshoots)) + ".")


# --- Fig. 17 -------------------------------------------------------------------------------------------


def fig17(folder: Path, impact, at_preset) -> Reproduction:
    runs = dict(impact.results)
    events = {name: _events(impact, name)[1] for name in runs}
    load_at_s = events[next(iter(runs))]["time_s"]
    stuck = dict(at_preset.results)
    lines = [(name, run, "-") for name, run in runs.items()]
    lines += [(f"{name}, limit {PRESET_LIMIT_NM:g} N.m", run, ":") for name, run in stuck.items()]
    png = _draw(folder / "fig17.png", [("Fig. 17: a 1.6 N.m load impact at 100 rad/s (limit 1.64 N.m; dotted: "
                                        "1.6 N.m)", lines, (load_at_s - 0.01, impact.data["scenario"]["duration_s"]),
                                       None)])
    comparisons = []
    for name, run in runs.items():
        t = run.trace.t_s
        after = t >= load_at_s + _value(events[name]["dip_time_s"])
        comparisons += [
            Comparison(f"{name} dip", "rad/s", _value(events[name]["dip_rad_s"]),
                       cause="the linear loop's dip (2.5 x the rated load's), the torque limit reached after it"),
            Comparison(f"{name} recovery into 0.5 rad/s", "ms", _value(events[name]["recovery_time_s"]) * 1e3,
                       cause="0.04 N.m of margin above the load to win the speed back"),
            Comparison(f"{name} overshoot after the recovery", "rad/s",
                       float(np.max(run.trace.speed_rad_s[after]) - 100.0),
                       cause="what is left of the integrator's windup while the command was held at the limit"),
        ]
    for name, run in stuck.items():
        comparisons.append(Comparison(f"{name} at {PRESET_LIMIT_NM:g} N.m: speed lost at the end", "rad/s",
                                      100.0 - float(run.trace.speed_rad_s[-1]),
                                      cause="the drive cannot apply more than the load: it never recovers (its "
                                            "recovery time is undefined), friction slows it further"))
    ours = {name: comparison.bench for name, comparison in zip(runs, comparisons[2::3])}
    return Reproduction(
        ESPINA, "Fig. 17", "a load impact of 2.5 x the rated torque",
        tuple(comparisons),
        (Figure(png, "from just before the impact: every strategy at the 1.64 N.m limit, and dotted at the "
                     "preset's 1.6 N.m, which never recovers"),),
        (impact.folder, at_preset.folder),
        "The paper prints no number, nor the speed or the instant of the impact: the bench applies it at "
        "100 rad/s, 0.15 s after Table II's step. With the drive's limit at exactly the load (1.6 N.m, the "
        "preset's) no strategy can reject it; the scenario's 1.64 N.m is the limit Table III's rise times imply "
        "(harness/reproduce/espina_fits.py). Ranked by the overshoot after the recovery: "
        + " < ".join(_ranked(ours)) + ".")
