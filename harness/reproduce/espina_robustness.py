"""Espina et al. Section VI: the tracking strategy (Fig. 11, eq (13)) "strongly depends on the plant
parameters", the conditioned PI (Fig. 10, eq (12)) is "more parameter independent". The paper states it
without a number; here it is measured as ``hil sweep`` measures it (docs/sweeps.md): Table II's 100 rad/s
step at no load with the rotor's inertia from half to one and a half times Table I's (the value eq (7)'s PI
was tuned for), every anti-windup strategy of Section V, and the spread (max - min) of each one's overshoot
M_p over that range, as the sweep's page computes it (:func:`harness.sweep.page.summarise`).

The study writes its sweep file into its folder and runs it there on a local process pool (every usable
core), so that the folder is a sweep's like any other: its sweep.html, results.csv and sweep.json.

=================  ======================  ==========================================================
constant           value                   source
=================  ======================  ==========================================================
FACTORS            0.5 ... 1.5, 21 points  the README's ``espina_inertia_mismatch`` map (+-50 %, 5 %
                                           steps)
QUICK_FACTORS      0.5, 1.0, 1.5           ``--quick`` (CI): the range's ends and Table I's inertia,
                                           three of the 21 points
STRATEGIES         the five of Section V   Figs. 7, 9-12; ``--quick`` keeps the two the claim names
=================  ======================  ==========================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harness.errors import HilError
from harness.reproduce.items import ESPINA, Comparison, Figure, Reproduction, StudyContext
from harness.sweep.page import OK, ranking_text, run_state

SCENARIO = "espina_table2_no_load"
INERTIA = "plant.motor.inertia_kg_m2"
#: The inertia factors (of Table I's 0.8e-3 kg.m^2): from, to, how many points, evenly spaced.
FACTORS = (0.5, 1.5, 21)
QUICK_FACTORS = (0.5, 1.0, 1.5)
#: Section V's anti-windup strategies, in the order (and so the colours) of the other Espina figures.
STRATEGIES = ("clamp", "dead_zone", "conditioned", "tracking", "tracking_gain")
#: The strategy Sec. VI says depends strongly on the plant, and the one it says depends less.
DEPENDENT, INDEPENDENT = "tracking", "conditioned"
QUICK_STRATEGIES = (INDEPENDENT, DEPENDENT)
SCORE = "overshoot"


def sweep_text(quick: bool) -> str:
    """The sweep file: Table II's scenario, the strategies, the inertia axis relative to Table I's."""
    strategies = QUICK_STRATEGIES if quick else STRATEGIES
    low, high, count = FACTORS
    values = (f"values = [{', '.join(repr(float(v)) for v in QUICK_FACTORS)}]" if quick
              else f"linear = {{ start = {low!r}, stop = {high!r}, count = {count} }}")
    return "\n".join([
        "# Espina et al. Sec. VI: tracking depends strongly on the plant parameters, the conditioned PI less",
        "# (written by hil reproduce's espina_robustness study)",
        "[sweep]",
        'name = "espina_robustness"',
        f"description = \"Table II's step with the rotor's inertia from {low:g} to {high:g} times Table I's\"",
        f'scenario = "{SCENARIO}"',
        "strategies = [" + ", ".join(f'"{s}"' for s in strategies) + "]",
        "",
        "[[axes]]",
        f'path = "{INERTIA}"',
        "label = \"inertia / Table I's\"",
        "relative = true",
        values,
        "",
    ])


def study(context: StudyContext) -> list[Reproduction]:
    from harness.executors import ProcessPool
    from harness.sweep.runner import sweep
    from harness.sweep.spec import load_sweep

    folder = context.folder("sweep")
    sweep_file = folder / "espina_robustness.toml"
    sweep_file.write_text(sweep_text(context.quick))
    outcome = sweep(load_sweep(sweep_file), folder, ProcessPool(), force=True)
    if outcome.failed:
        raise HilError(f"{outcome.failed} run(s) of the sweep failed (their errors: {folder / 'results.csv'})")
    return [_claim_item(context, outcome)]


def _claim_item(context: StudyContext, outcome) -> Reproduction:
    axis = outcome.summary["axes"][INERTIA]
    cells = {s: axis["strategies"][s][SCORE] for s in axis["strategies"]}
    strategies = [s for s in STRATEGIES if s in cells]
    spreads = {s: _number(cells[s]["spread"]) for s in strategies}
    comparisons = [Comparison(f"{s} M_p spread over the inertia", "rad/s", spreads[s], cause=_range_text(cells[s]))
                   for s in strategies]
    ratio = spreads[DEPENDENT] / spreads[INDEPENDENT] if spreads[INDEPENDENT] else math.nan
    comparisons.append(Comparison(
        f"{DEPENDENT} / {INDEPENDENT} M_p spread", "", ratio,
        cause=("above 1: the conditioned PI's overshoot depends less on the inertia, as Sec. VI says" if ratio > 1
               else "not above 1: the bench does not bear Sec. VI out for the overshoot")))
    values = sorted({row[INERTIA] for row in outcome.rows})
    tuned_kg_m2 = outcome.summary["bases"][INERTIA]["base_value"]
    figure = _draw(context.folder("figures") / "overshoot_over_inertia.png", outcome.rows, strategies, spreads,
                   tuned_kg_m2)
    relative = sorted((s for s in strategies if cells[s]["relative_spread"] is not None),
                      key=lambda s: cells[s]["relative_spread"])
    notes = (
        "Section VI concludes that tracking \"strongly depends on the plant parameters\" and that the conditioned "
        "PI is \"more parameter independent\", and gives no number for it: its simulations run Table I's plant "
        f"only. Measured here: Table II's 100 rad/s step at no load ({SCENARIO}, 0.3 s runs, eq (7)'s PI tuned for "
        f"Table I's J = {tuned_kg_m2 * 1e3:g}e-3 kg.m^2) with the plant's inertia at {len(values)} factors of J "
        f"from {values[0]:g} to {values[-1]:g}, the PI left as tuned; a strategy's M_p spread is max - min over "
        "those points, as the sweep's own page (sweep.html, its parameter dependence table) gives it. "
        f"The tracking strategy's spread is {ratio:.1f} times the conditioned PI's. Ranked by the spread, "
        f"smallest first: {ranking_text(axis['ranking'][SCORE], cells)}"
        + ("; by the spread over M_p at Table I's inertia: "
           + " < ".join(f"{s} {100 * cells[s]['relative_spread']:.0f} %" for s in relative) if relative else "")
        + ". " + _times_text(axis["strategies"]))
    return Reproduction(ESPINA, "Sec. VI", "the overshoot of Table II's step over the rotor's inertia, "
                                           f"{values[0]:g} to {values[-1]:g} x Table I's",
                        tuple(comparisons),
                        (Figure(figure, "M_p of Table II's step against the inertia factor, a line per strategy "
                                        "(the grey line: Table I's inertia, the PI's tuning)"),),
                        runs=(outcome.out,), notes=notes)


def _times_text(cells: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> str:
    """The times' spreads over the inertia, the least and the most of any strategy (ms)."""
    parts = []
    for score, name in (("rise_time_s", "rise"), ("settling_time_s", "settling")):
        spreads = [c[score]["spread"] for c in cells.values() if score in c and c[score]["spread"] is not None]
        if spreads:
            parts.append(f"{name} time {min(spreads) * 1e3:.0f} to {max(spreads) * 1e3:.0f} ms")
    if not parts:
        return ""
    return ("The times spread alike for every strategy (" + ", ".join(parts) + "): the step is torque-limited, "
            "J dw/dt = e_sat (eq (1)), so they scale with the inertia whatever the anti-windup.")


def _number(value: float | None) -> float:
    return math.nan if value is None else float(value)


def _range_text(cell: Mapping[str, Any]) -> str:
    """What the spread is over: its ends, the value at Table I's inertia, the points without a value."""
    if cell["spread"] is None:
        return f"no run of the {cell['points']} counts (each faulted, failed or was incomplete)"
    text = f"{cell['min']:.2f} to {cell['max']:.2f} rad/s"
    if cell["reference_value"] is not None:
        text += f"; {cell['reference_value']:.2f} at Table I's inertia"
    if cell["missing"]:
        text += f"; {cell['missing']} of {cell['points']} points without a value (faulted or incomplete)"
    return text + "; the paper prints no number"


def _draw(path: Path, rows: Sequence[Mapping[str, Any]], strategies: Sequence[str],
          spreads: Mapping[str, float], tuned_kg_m2: float) -> Path:
    from harness.plotting import colours, new_figure, png_bytes

    palette = colours(STRATEGIES)
    figure, (ax,) = new_figure(1, height_in=3.8)
    for strategy in strategies:
        mine = sorted((row for row in rows if row["strategy"] == strategy), key=lambda row: row[INERTIA])
        x = np.array([row[INERTIA] for row in mine])
        y = np.array([row[SCORE] if run_state(row) == OK else np.nan for row in mine])
        ax.plot(x, y, marker="o", markersize=4, color=palette[strategy],
                label=f"{strategy} (spread {spreads[strategy]:.2f} rad/s)")
    ax.axvline(1.0, color="grey", linewidth=1)
    ax.set_title("Table II's step, eq (7)'s PI tuned for Table I's inertia; the plant's inertia varied", fontsize=9)
    ax.set_xlabel(f"rotor inertia / Table I's {tuned_kg_m2 * 1e3:g}e-3 kg.m^2")
    ax.set_ylabel("M_p (rad/s)")
    ax.legend(fontsize=8)
    path.write_bytes(png_bytes(figure))
    return path
