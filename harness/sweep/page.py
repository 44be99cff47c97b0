"""sweep.html and sweep.md: the page of a robustness sweep (``hil sweep``), written from its results table.

The headline is "Parameter dependence": for each axis, each strategy's spread (max - min) of each plotted
score over that axis, ranked smallest first, and one generated sentence on what those spreads say of Espina
et al.'s reading of two of their strategies: tracking (Fig. 11, eq (13)) "strongly depends on the plant
parameters", the conditioned PI (Fig. 10, eq (12)) is "more parameter independent".

What is measured, and how (:func:`summarise`; the same numbers go to sweep.json):

- A run counts if it completed, did not fault and has no error; a score counts where it is finite (a run
  that never settled has no settling time). A failed, faulted or incomplete run, a NaN score and a point not
  run yet are "missing": drawn (hollow markers, hatched cells) and counted, never in a spread.
- Over an axis of a grid: the points where every other axis is at its value nearest its base (factor 1 for a
  relative axis, the base scenario's value for an absolute one). Over an axis of a random sample: every point
  (the other axes vary too), with the least-squares slope of the score against that axis.
- The whole sample: every point.
- The relative spread: the spread divided by the magnitude of the score at the point nearest the base (the
  distance to the base in units of each axis's span: a grid's point with every axis at its base-nearest
  value), where that run counts and its score is not zero.
- The ranking: by spread, smallest first; a strategy missing a value at some point of the slice ranks after
  every strategy that has them all (its spread is over fewer points).

The figures (matplotlib through :mod:`harness.plotting`, Agg, PNGs inlined: nothing is fetched): each score
over each axis, a line per strategy (a scatter for a random sample); for a grid of two axes or more, a heat
map per score, a panel per strategy, over the first two axes (the others at their base).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.plotting import PageFigure, colours, new_figure
from harness.report import display_unit, finite, number
from harness.report_page import STYLE, escape, figure_html
from harness.out_folder import write_whole
from harness.sweep.files import PAGE_HTML, PAGE_MD, RESULTS_CSV, SWEEP_JSON
from harness.sweep.spec import Axis, Point, SweepSpec


#: Espina et al.'s claim the headline reads: the strategy said to depend strongly on the plant parameters,
#: and the one said to be more independent of them, with the paper's words.
DEPENDENT = ("tracking", "strongly depends on the plant parameters")
INDEPENDENT = ("conditioned", "more parameter independent")

#: A run's state in the table (a point not run yet has none).
OK, FAILED, FAULTED, INCOMPLETE = "ok", "failed", "faulted", "incomplete"
#: Rows of the "Runs without scores" table shown at most (the rest counted).
LISTED_RUNS = 100
#: Axis ticks labelled at most on a heat map.
HEAT_TICKS = 8


def run_state(row: Mapping[str, Any]) -> str:
    """``failed`` (an error: no scores), ``faulted`` (the plant faulted), ``incomplete``, or ``ok``."""
    if row.get("error"):
        return FAILED
    if row.get("fault"):
        return FAULTED
    return OK if row.get("complete") else INCOMPLETE


@dataclass(frozen=True)
class Base:
    """Where an axis's base is, in the axis's values as given: ``target`` (1 for a relative axis, the base
    scenario's value for an absolute one, the middle value if that is not known: ``note`` says so), the axis
    value nearest it, and the base scenario's value (``base_value``, None if not given)."""

    target: float
    nearest: float
    base_value: float | None
    note: str = ""


def axis_bases(spec: SweepSpec, base_values: Mapping[str, Any]) -> dict[str, Base]:
    """Each axis's :class:`Base`, by path, from the base scenario's values (``status["base_values"]``); of
    equally near values, the first."""
    bases = {}
    for axis in spec.axes:
        base_value = finite(base_values.get(axis.path))
        note = ""
        if axis.relative:
            target = 1.0
        elif base_value is not None:
            target = base_value
        else:
            target = sorted(axis.values)[len(axis.values) // 2]
            note = "the base value is not known: the middle value stands for it"
        nearest = min(axis.values, key=lambda v: abs(v - target))
        bases[axis.path] = Base(target, nearest, base_value, note)
    return bases


class Results:
    """The results table by (point, strategy): each run's state and its scores that count; the sweep's
    points and its axes' bases (:func:`axis_bases`)."""

    def __init__(self, spec: SweepSpec, rows: Sequence[Mapping[str, Any]], base_values: Mapping[str, Any]) -> None:
        self.points = spec.points()
        self.bases = axis_bases(spec, base_values)
        self.rows = {(int(row["point"]), str(row["strategy"])): row for row in rows}
        self.strategies = list(dict.fromkeys([*spec.strategies, *(str(row["strategy"]) for row in rows)]))

    def state(self, point: int, strategy: str) -> str | None:
        row = self.rows.get((point, strategy))
        return None if row is None else run_state(row)

    def value(self, point: int, strategy: str, score: str) -> float | None:
        """The score of a run that counts (complete, no fault, no error) where it is finite, else None."""
        row = self.rows.get((point, strategy))
        return finite(row.get(score)) if row is not None and run_state(row) == OK else None

    def shown(self, point: int, strategy: str, score: str) -> float | None:
        """The score wherever it is finite, a faulted or incomplete run's too (drawn hollow)."""
        row = self.rows.get((point, strategy))
        return None if row is None else finite(row.get(score))


def reference_point(spec: SweepSpec, points: Sequence[Point], bases: Mapping[str, Base]) -> Point | None:
    """The point nearest the base: every axis's distance to its base target in units of the axis's span."""
    if not points:
        return None

    def distance(point: Point) -> float:
        return sum(((point.value(a.path) - bases[a.path].target) / ((a.high - a.low) or 1.0)) ** 2
                   for a in spec.axes)

    return min(points, key=distance)


def axis_slice(spec: SweepSpec, points: Sequence[Point], bases: Mapping[str, Base], axis: Axis) -> list[Point]:
    """The points "over" ``axis``: a grid's with every other axis at its base-nearest value; a random
    sample's, all of them."""
    if spec.sample != "grid":
        return list(points)
    others = [other.path for other in spec.axes if other.path != axis.path]
    return [p for p in points if all(p.value(path) == bases[path].nearest for path in others)]


def spread_stats(results: Results, points: Sequence[Point], strategy: str, score: str, reference: Point | None,
                 slope_of: str | None = None) -> dict[str, Any]:
    """min, max, spread, relative_spread over ``points`` of the values that count; ``n`` of ``points``
    (``missing`` the rest); the reference value; ``slope_of``: the least-squares slope against that axis."""
    xs, ys = [], []
    for point in points:
        value = results.value(point.index, strategy, score)
        if value is not None:
            ys.append(value)
            xs.append(point.value(slope_of) if slope_of else 0.0)
    ref = results.value(reference.index, strategy, score) if reference is not None else None
    stats: dict[str, Any] = {"n": len(ys), "points": len(points), "missing": len(points) - len(ys),
                             "min": None, "max": None, "spread": None, "relative_spread": None,
                             "reference_value": ref}
    if ys:
        low, high = min(ys), max(ys)
        stats.update(min=low, max=high, spread=high - low,
                     relative_spread=(high - low) / abs(ref) if ref else None)
    if slope_of is not None:
        stats["slope"] = float(np.polyfit(xs, ys, 1)[0]) if len(set(xs)) >= 2 else None
    return stats


def _rank_key(cell: Mapping[str, Any]) -> tuple[bool, float]:
    return cell["missing"] > 0, cell["spread"]


def ranking(cells: Mapping[str, Mapping[str, Any]]) -> tuple[list[str], dict[str, int]]:
    """The strategies that have a spread, smallest first (one missing a value after all that have them all),
    and each one's rank: 1 + how many rank strictly before it (equal spreads, equal ranks)."""
    ranked = sorted((name for name, cell in cells.items() if cell["spread"] is not None),
                    key=lambda name: _rank_key(cells[name]))
    keys = [_rank_key(cells[name]) for name in ranked]
    return ranked, {name: keys.index(key) + 1 for name, key in zip(ranked, keys)}


def ranking_text(ranked: Sequence[str], cells: Mapping[str, Mapping[str, Any]]) -> str:
    """``a < b = c``: the ranking, equal spreads joined by ``=``."""
    text = ranked[0] if ranked else "-"
    for before, name in zip(ranked, ranked[1:]):
        text += (" = " if _rank_key(cells[before]) == _rank_key(cells[name]) else " < ") + name
    return text


def summarise(spec: SweepSpec, results: Results, status: Mapping[str, Any]) -> dict[str, Any]:
    """What sweep.json keeps of the page (JSON-able, None where there is no value): per axis and over the
    whole sample, per strategy and plotted score, the spread statistics (:func:`spread_stats`) and the
    rankings (``ranking``: the order, ``ranks``: each strategy's rank); the bases, the reference point, the
    runs' states, the claim's sentences."""
    bases = results.bases
    scores = list(status.get("scores") or [])
    units = dict(status.get("units") or {})
    reference = reference_point(spec, results.points, bases)
    grid = spec.sample == "grid"

    def block(points: Sequence[Point], slope_of: str | None, where: str) -> dict[str, Any]:
        cells = {s: {score: spread_stats(results, points, s, score, reference, slope_of) for score in scores}
                 for s in results.strategies}
        ordered = {score: ranking({s: cells[s][score] for s in results.strategies}) for score in scores}
        ranks = {score: ordered[score][1] for score in scores}
        return {"strategies": cells, "ranking": {score: ordered[score][0] for score in scores}, "ranks": ranks,
                "claim": claim_sentence(where, cells, ranks, scores, units)}

    axes = {}
    for axis in spec.axes:
        points = axis_slice(spec, results.points, bases, axis)
        held = {a.path: bases[a.path].nearest for a in spec.axes if a.path != axis.path} if grid else {}
        over = (f"{axis.title} from {_span(axis, points)}"
                + (f", the other axes at their base ({_held_text(held)})" if held else "")) if grid else \
            f"{axis.title}: every point of the random sample ({len(points)}; the other axes vary too)"
        axes[axis.path] = {"over": over, "held": held, **block(points, None if grid else axis.path, "Over " + over)}
    whole = block(results.points, None, f"Over the whole sample ({len(results.points)} points)")
    states = [run_state(row) for row in results.rows.values()]
    return {
        "sample": spec.sample, "seed": spec.seed, "strategies": results.strategies, "scores": scores,
        "units": {score: units.get(score, "") for score in scores},
        "bases": {axis.path: {"relative": axis.relative, "base_value": bases[axis.path].base_value,
                              "target": bases[axis.path].target, "nearest": bases[axis.path].nearest,
                              **({"note": bases[axis.path].note} if bases[axis.path].note else {})}
                  for axis in spec.axes},
        "reference_point": None if reference is None else {"index": reference.index, "values": dict(reference.values)},
        "runs": {"points": status.get("points", len(results.points)), "total": status.get("runs_total"),
                 "done": status.get("runs_done"), "failed": status.get("runs_failed"),
                 "rows": len(states), **{state: states.count(state) for state in (OK, FAILED, FAULTED, INCOMPLETE)}},
        "axes": axes,
        "whole_sample": whole,
    }


def _span(axis: Axis, points: Sequence[Point]) -> str:
    values = sorted({p.value(axis.path) for p in points})
    return f"{values[0]:g} to {values[-1]:g} ({len(values)} values)" if values else "no point"


def _held_text(held: Mapping[str, float]) -> str:
    return ", ".join(f"{path} = {value:g}" for path, value in held.items())


def _label(score: str, units: Mapping[str, str]) -> tuple[str, str, float]:
    """A score's label, display unit and scale (times in ms: :func:`harness.report.display_unit`)."""
    return display_unit(score, units.get(score, ""))


def _heading(score: str, units: Mapping[str, str]) -> str:
    """A score's name with its display unit: ``settling_time (ms)``."""
    label, unit, _ = _label(score, units)
    return label if unit in ("", "-") else f"{label} ({unit})"


def _amount(score: str, value: float | None, units: Mapping[str, str], spec: str = ".3g") -> str:
    """A value of a score in its display unit, the unit after it: ``20 ms``."""
    _, unit, scale = _label(score, units)
    return "-" if value is None else f"{number(value * scale, spec)}{'' if unit in ('', '-') else ' ' + unit}"


def _axis_label(axis: Axis, base: Base) -> str:
    """An axis's name on a plot; a relative axis's with the base value its factors multiply."""
    return axis.title + (f"; base = {base.base_value:g}" if axis.relative and base.base_value is not None else "")


def _slope_unit(axis: Axis) -> str:
    return "per unit factor" if axis.relative else f"per unit of {axis.path}"


def claim_sentence(where: str, cells: Mapping[str, Mapping[str, Mapping[str, Any]]],
                   ranks: Mapping[str, Mapping[str, int]], scores: Sequence[str], units: Mapping[str, str]
                   ) -> str | None:
    """One sentence on Espina et al.'s claim (:data:`DEPENDENT`, :data:`INDEPENDENT`) from the spreads: in
    how many scores the "independent" strategy's spread is the smaller, the numbers, and both ranks; None
    if the sweep does not run both strategies."""
    dependent, independent = DEPENDENT[0], INDEPENDENT[0]
    if dependent not in cells or independent not in cells:
        return None
    compared = [score for score in scores
                if cells[independent][score]["spread"] is not None and cells[dependent][score]["spread"] is not None]
    if not compared:
        return (f"{where}, {independent} and {dependent} have no score with a spread in both (no run of one of "
                "them counts): the spreads say nothing of the claim yet.")
    smaller = sum(cells[independent][s]["spread"] < cells[dependent][s]["spread"] for s in compared)
    equal = sum(cells[independent][s]["spread"] == cells[dependent][s]["spread"] for s in compared)

    def pair(score: str) -> str:
        label, _, scale = _label(score, units)
        a, b = (cells[name][score] for name in (independent, dependent))
        gaps = [f"{name}: {c['missing']} of {c['points']} without a value"
                for name, c in ((independent, a), (dependent, b)) if c["missing"]]
        return (f"{label} {number(a['spread'] * scale, '.3g')} vs {_amount(score, b['spread'], units)}"
                + (f" ({'; '.join(gaps)})" if gaps else ""))

    def rank(name: str) -> str:
        return ", ".join(str(ranks[s][name]) for s in compared)

    ranked = sorted({len(ranks[s]) for s in compared})

    tie = f", equal in {equal}" if equal else ""
    return (f"{where}, the spread of {independent} is smaller than that of {dependent} in {smaller} of "
            f"{len(compared)} scores{tie} ({'; '.join(pair(s) for s in compared)}; {independent} vs {dependent}), "
            f"and {independent} ranks {rank(independent)} against {dependent}'s {rank(dependent)} among the "
            f"{' or '.join(map(str, ranked))} strategies with a spread (1 = the smallest; score by score, in that "
            "order).")


@dataclass(frozen=True)
class Table:
    """A table of the page and of sweep.md: ``head`` and ``rows`` of cell texts."""

    id: str
    head: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def html(self) -> str:
        head = "".join(f"<th>{escape(c)}</th>" for c in self.head)
        body = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in self.rows)
        return f"<table id=\"{escape(self.id)}\"><tr>{head}</tr>{body}</table>"

    def markdown(self) -> list[str]:
        def line(cells: Sequence[str]) -> str:
            return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

        return [line(self.head), "|" + "---|" * len(self.head), *(line(row) for row in self.rows)]


def dependence_table(table_id: str, block: Mapping[str, Any], scores: Sequence[str], units: Mapping[str, str],
                     slopes_per: str | None = None) -> Table:
    """The headline's table: a row per strategy, a column per score; each cell the spread (its unit), the
    relative spread in % and the rank (#1 the smallest), a missing count; a last row with the ranking.
    ``slopes_per``: a random sample's axis unit, the slope after the spread."""
    head = ("strategy", *(_heading(score, units) for score in scores))
    rows = []
    for strategy, cells in block["strategies"].items():
        row = [strategy]
        for score in scores:
            c = cells[score]
            _, _, scale = _label(score, units)
            if c["spread"] is None:
                row.append(f"- [{c['missing']} missing]" if c["missing"] else "-")
                continue
            text = number(c["spread"] * scale, ".3g")
            if c["relative_spread"] is not None:
                text += f" ({100 * c['relative_spread']:.1f} %)"
            text += f" #{block['ranks'][score][strategy]}"
            if slopes_per is not None and c.get("slope") is not None:
                text += f"; slope {_amount(score, c['slope'], units)} {slopes_per}"
            if c["missing"]:
                text += f" [{c['missing']} missing]"
            row.append(text)
        rows.append(tuple(row))
    rows.append(("ranking", *(ranking_text(block["ranking"][score], {s: c[score] for s, c in
                                                                      block["strategies"].items()})
                              for score in scores)))
    return Table(table_id, head, tuple(rows))


def detail_table(table_id: str, block: Mapping[str, Any], scores: Sequence[str], units: Mapping[str, str],
                 slopes_per: str = "") -> Table:
    """Every number of a block: a row per strategy and score (a random sample's: the slope ``slopes_per``)."""
    slope = any("slope" in cells[score] for cells in block["strategies"].values() for score in scores)
    head = ("strategy", "score", "min", "max", "spread", "relative spread (%)", "at the base point", "values",
            *(("slope",) if slope else ()))
    rows = []
    for strategy, cells in block["strategies"].items():
        for score in scores:
            c = cells[score]
            rel = "-" if c["relative_spread"] is None else f"{100 * c['relative_spread']:.2f}"
            rows.append((strategy, _label(score, units)[0], _amount(score, c["min"], units, ".4g"),
                         _amount(score, c["max"], units, ".4g"), _amount(score, c["spread"], units, ".4g"), rel,
                         _amount(score, c["reference_value"], units, ".4g"), f"{c['n']} of {c['points']}",
                         *((_amount(score, c.get("slope"), units, ".4g") + " " + slopes_per,) if slope else ())))
    return Table(table_id, head, tuple(rows))


def runs_table(spec: SweepSpec, results: Results) -> tuple[Table, int]:
    """The runs that failed, faulted or did not complete (at most :data:`LISTED_RUNS`), and how many there are."""
    marked = [(key, row) for key, row in results.rows.items() if run_state(row) != OK]
    rows = tuple((str(point), strategy, *(number(finite(row.get(a.path)), "g") for a in spec.axes), run_state(row),
                  str(row.get("error") or row.get("fault") or ""), str(row.get("attempts", "")))
                 for (point, strategy), row in marked[:LISTED_RUNS])
    head = ("point", "strategy", *(a.path for a in spec.axes), "state", "why", "attempts")
    return Table("runs", head, rows), len(marked)


def _values_text(spec: SweepSpec, axis: Axis) -> str:
    if spec.sample == "random":
        how = {"values": "uniformly among", "log": "log-uniformly over", "linear": "uniformly over"}[axis.spacing]
        return (f"{how} {', '.join(f'{v:g}' for v in axis.values)}" if axis.spacing == "values"
                else f"{how} [{axis.low:g}, {axis.high:g}]")
    shown = [f"{v:g}" for v in axis.values]
    if len(shown) > 9:
        shown = [*shown[:4], "...", *shown[-4:]]
    return f"{', '.join(shown)} ({len(axis.values)} values, {axis.spacing})"


def header_rows(spec: SweepSpec, results: Results, status: Mapping[str, Any], summary: Mapping[str, Any]
                ) -> list[tuple[str, str]]:
    """The header's (label, text) rows, the page's and sweep.md's."""
    runs = summary["runs"]
    axes = []
    for axis in spec.axes:
        base = summary["bases"][axis.path]
        base_text = "base value not given" if base["base_value"] is None else f"base value {base['base_value']:g}"
        axes.append(f"{axis.path}{' (' + axis.label + ')' if axis.label else ''}: "
                    f"{'relative (factors of the base value)' if axis.relative else 'absolute'}, "
                    f"{_values_text(spec, axis)}; {base_text}; nearest the base: {base['nearest']:g}"
                    + (f" ({base['note']})" if base.get("note") else ""))
    sample = (f"random: {spec.sample_points} points, seed {spec.seed}" if spec.sample == "random"
              else f"grid: {len(results.points)} points")
    marked = ", ".join(f"{runs[state]} {state}" for state in (FAILED, FAULTED, INCOMPLETE))
    seconds = finite(status.get("seconds"))
    return [
        ("sweep", f"{spec.name}: {spec.description}" if spec.description else spec.name),
        ("sweep file", f"{spec.path} (sha256 {spec.sha256[:12]})"),
        ("base scenario", str(status.get("scenario") or spec.scenario)),
        ("settings", ", ".join(f"{k} = {v!r}" for k, v in spec.settings) or "none"),
        ("strategies", ", ".join(results.strategies) or "none yet"),
        *((f"axis {i + 1}", text) for i, text in enumerate(axes)),
        ("sample", sample),
        ("executor", str(status.get("executor", "-"))),
        ("complete", "yes" if status.get("complete") else "INCOMPLETE: interrupted, or still running"),
        ("runs", f"{runs['done']} of {runs['total']} done, {runs['failed']} failed; in the table: {marked}"),
        ("time", "-" if seconds is None else f"{seconds:.1f} s"),
    ]


def title_of(spec: SweepSpec, status: Mapping[str, Any]) -> str:
    return f"Sweep {spec.name}" + (f": {spec.description}" if spec.description else "") \
        + ("" if status.get("complete") else " (INCOMPLETE)")


def write_page(spec: SweepSpec, rows: list[dict], out: Path, status: Mapping[str, Any]) -> dict:
    """sweep.html (self-contained) and sweep.md into ``out`` from the results table's ``rows`` (one per
    point and strategy, in the table's order; a part of them for a page written while the sweep runs);
    returns the summary (:func:`summarise`) for sweep.json."""
    results = Results(spec, rows, status.get("base_values") or {})
    summary = summarise(spec, results, status)
    scores, units = summary["scores"], summary["units"]
    sections = []
    for i, axis in enumerate(spec.axes):
        block = summary["axes"][axis.path]
        per = None if spec.sample == "grid" else _slope_unit(axis)
        sections.append(Section(f"Over {axis.title}", block["over"],
                                dependence_table(f"dependence-{i + 1}", block, scores, units, per), block["claim"],
                                detail_table(f"detail-{i + 1}", block, scores, units, per or "")))
    if len(spec.axes) > 1 and spec.sample == "grid":
        whole = summary["whole_sample"]
        sections.append(Section("Over the whole sample", f"every point ({len(results.points)})",
                                dependence_table("dependence-all", whole, scores, units), whole["claim"],
                                detail_table("detail-all", whole, scores, units)))
    runs, marked = runs_table(spec, results)
    header = header_rows(spec, results, status, summary)
    drawn = figures(spec, results, summary) if any(
        results.shown(p, s, score) is not None for (p, s) in results.rows for score in scores) else []
    out.mkdir(parents=True, exist_ok=True)
    write_whole(out / PAGE_HTML, _page_html(spec, status, header, sections, runs, marked, drawn))
    write_whole(out / PAGE_MD, _page_markdown(spec, status, header, sections, runs, marked))
    return summary


INTRO = ("The spread of a score is its max - min over the runs that count (complete, no fault, no error, the score "
         "finite), in the score's unit; in brackets, that spread in % of the value at the point nearest the base; "
         "#1 is the smallest spread. A strategy missing a value at some point (a failed, faulted or incomplete run, "
         "a score not defined: never settled, a point not run yet) ranks after every strategy that has them all.")
CLAIM_INTRO = f"Espina et al. say tracking \"{DEPENDENT[1]}\" and the conditioned PI is \"{INDEPENDENT[1]}\"."


def _intro(sections: Sequence[Section]) -> str:
    """The headline's words; Espina et al.'s claim where a section speaks of it (both its strategies ran)."""
    return INTRO + (" " + CLAIM_INTRO if any(section.claim for section in sections) else "")


@dataclass(frozen=True)
class Section:
    """What the headline shows of an axis (or of the whole sample), and its detail table further down."""

    title: str
    over: str
    table: Table
    claim: str | None
    detail: Table


def _page_html(spec: SweepSpec, status: Mapping[str, Any], header: Sequence[tuple[str, str]],
               sections: Sequence[Section], runs: Table, marked: int, drawn: Sequence[PageFigure]) -> str:
    title = title_of(spec, status)
    files = ", ".join(f"<a href=\"{name}\">{name}</a>" for name in (RESULTS_CSV, SWEEP_JSON, PAGE_MD))
    head_rows = "".join(f"<tr><th>{escape(k)}</th><td{' class=fail' if v.startswith('INCOMPLETE') else ''}>{escape(v)}</td>"
                        "</tr>" for k, v in header) + f"<tr><th>files</th><td>{files}</td></tr>"
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{escape(title)}</title>"
             f"<style>{STYLE}</style></head><body>", f"<h1>{escape(title)}</h1>",
             f"<table class=\"header\" id=\"header\">{head_rows}</table>"]
    if not status.get("complete"):
        parts.append(f"<p class=\"banner\" id=\"status\"><strong>INCOMPLETE</strong>: {status.get('runs_done')} of "
                     f"{status.get('runs_total')} runs done; this page is of the runs so far.</p>")
    parts += ["<h2 id=\"parameter-dependence\">Parameter dependence</h2>", f"<p>{escape(_intro(sections))}</p>"]
    for section in sections:
        parts += [f"<h3>{escape(section.title)}</h3><p>{escape(section.over)}</p>", section.table.html()]
        if section.claim:
            parts.append(f"<p class=\"claim\">{escape(section.claim)}</p>")
    parts += [figure_html(figure) for figure in drawn]
    parts.append("<h2>Spreads in detail</h2>")
    for section in sections:
        parts += [f"<h3>{escape(section.title)}</h3>", section.detail.html()]
    if marked:
        parts += [f"<h2>Runs without scores that count</h2><p>{marked} run(s) failed, faulted or did not complete"
                  + (f"; the first {LISTED_RUNS} listed" if marked > LISTED_RUNS else "") + ".</p>", runs.html()]
    parts.append("</body></html>\n")
    return "\n".join(parts)


def _page_markdown(spec: SweepSpec, status: Mapping[str, Any], header: Sequence[tuple[str, str]],
                   sections: Sequence[Section], runs: Table, marked: int) -> str:
    lines = [f"# {title_of(spec, status)}", "", *(f"- {k}: {v}" for k, v in header),
             f"- files: [`{PAGE_HTML}`]({PAGE_HTML}) (the figures), [`{RESULTS_CSV}`]({RESULTS_CSV}), "
             f"[`{SWEEP_JSON}`]({SWEEP_JSON})", "", "## Parameter dependence", "", _intro(sections), ""]
    for section in sections:
        lines += [f"### {section.title}", "", section.over, "", *section.table.markdown(), "",
                  *([section.claim, ""] if section.claim else [])]
    lines += ["## Spreads in detail", ""]
    for section in sections:
        lines += [f"### {section.title}", "", *section.detail.markdown(), ""]
    if marked:
        lines += ["## Runs without scores that count", "", f"{marked} run(s) failed, faulted or did not complete.",
                  "", *runs.markdown(), ""]
    return "\n".join(lines)


def figures(spec: SweepSpec, results: Results, summary: Mapping[str, Any]) -> list[PageFigure]:
    """Each score over each axis; a grid of two axes or more: a heat map per score over the first two."""
    drawn = [axis_figure(spec, results, summary, axis) for axis in spec.axes]
    if spec.sample == "grid" and len(spec.axes) >= 2:
        drawn += [heat_map_figure(spec, results, summary, score) for score in summary["scores"]]
    return drawn


def axis_figure(spec: SweepSpec, results: Results, summary: Mapping[str, Any], axis: Axis) -> PageFigure:
    """A panel per score over ``axis``: a line per strategy through the values that count (a scatter for a
    random sample), hollow markers at a faulted or incomplete run's value, an x at the foot of the panel for
    a run without the score (failed, or the score undefined)."""
    scores, units = summary["scores"], summary["units"]
    colour = colours(results.strategies)
    grid = spec.sample == "grid"
    base_value = results.bases[axis.path].base_value
    points = sorted(axis_slice(spec, results.points, results.bases, axis), key=lambda p: p.value(axis.path))
    xs = [p.value(axis.path) for p in points]
    figure, panels = new_figure(len(scores), 2.3)
    for score, ax in zip(scores, panels):
        _, _, scale = _label(score, units)
        for strategy in results.strategies:
            counted = [results.value(p.index, strategy, score) for p in points]
            ys = [np.nan if v is None else v * scale for v in counted]
            if grid:
                ax.plot(xs, ys, "-o", color=colour[strategy], ms=3.5, lw=1.3, label=strategy)
            else:
                ax.scatter(xs, ys, s=12, color=colour[strategy], label=strategy)
            hollow = [(x, v * scale) for p, x, c in zip(points, xs, counted) if c is None
                      for v in [results.shown(p.index, strategy, score)] if v is not None]
            if hollow:
                ax.scatter(*zip(*hollow), s=30, facecolors="none", edgecolors=colour[strategy], lw=1.2)
            none = [x for p, x, c in zip(points, xs, counted) if c is None and results.state(p.index, strategy)
                    is not None and results.shown(p.index, strategy, score) is None]
            if none:
                ax.scatter(none, [0.03] * len(none), marker="x", s=28, color=colour[strategy],
                           transform=ax.get_xaxis_transform(), clip_on=False)
        ax.set_ylabel(_heading(score, units), fontsize=9)
    panels[0].legend(fontsize=8, ncol=min(len(results.strategies), 6), loc="best")
    absolute = base_value if axis.relative and base_value else None
    panels[-1].set_xlabel(_axis_label(axis, results.bases[axis.path]))
    if absolute is not None:
        top = panels[0].secondary_xaxis("top", functions=(lambda f: f * absolute, lambda a: a / absolute))
        top.set_xlabel(axis.path, fontsize=8)
        top.tick_params(labelsize=8)
    over = summary["axes"][axis.path]["over"]
    return PageFigure(f"The scores over {axis.title}",
                      f"{over}. " + ("A line per strategy through the runs that count; " if grid else
                                     "A dot per run that counts; ")
                      + "hollow: a faulted or incomplete run's value (not in the spreads); x at a panel's foot: "
                        "a run without the score (failed, or the score undefined: never settled).", figure)


def heat_map_figure(spec: SweepSpec, results: Results, summary: Mapping[str, Any], score: str) -> PageFigure:
    """``score`` over the first two axes of a grid (the others at their base), a panel per strategy on one
    colour scale; hatched: a run that failed, faulted or did not complete; grey: no value."""
    from matplotlib.patches import Rectangle

    units = summary["units"]
    label, _, scale = _label(score, units)
    x_axis, y_axis = spec.axes[0], spec.axes[1]
    held = {a.path: results.bases[a.path].nearest for a in spec.axes[2:]}
    cells = {(p.value(x_axis.path), p.value(y_axis.path)): p for p in results.points
             if all(p.value(path) == value for path, value in held.items())}
    strategies = results.strategies
    columns = min(3, len(strategies))
    figure, panels = new_figure(math.ceil(len(strategies) / columns), 3.0, sharex=False, columns=columns)
    grids = {}
    for strategy in strategies:
        z = np.full((len(y_axis.values), len(x_axis.values)), np.nan)
        for j, y in enumerate(y_axis.values):
            for i, x in enumerate(x_axis.values):
                value = results.value(cells[(x, y)].index, strategy, score)
                z[j, i] = np.nan if value is None else value * scale
        grids[strategy] = z
    finite = np.concatenate([z[np.isfinite(z)] for z in grids.values()])
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    mesh = None
    for strategy, ax in zip(strategies, panels):
        ax.grid(False)
        ax.set_facecolor("#d8d8d8")
        mesh = ax.pcolormesh(np.ma.masked_invalid(grids[strategy]), vmin=low, vmax=high if high > low else low + 1,
                             cmap="viridis")
        for j, y in enumerate(y_axis.values):
            for i, x in enumerate(x_axis.values):
                if results.state(cells[(x, y)].index, strategy) not in (None, OK):
                    ax.add_patch(Rectangle((i, j), 1, 1, fill=False, hatch="///", edgecolor="#b00", lw=0))
        _heat_ticks(ax.set_xticks, ax.set_xticklabels, x_axis.values)
        _heat_ticks(ax.set_yticks, ax.set_yticklabels, y_axis.values)
        ax.set_title(strategy, fontsize=9)
        ax.set_xlabel(x_axis.title, fontsize=8)
        ax.set_ylabel(y_axis.title, fontsize=8)
        ax.label_outer()
    for ax in panels[len(strategies):]:
        ax.set_visible(False)
    figure.colorbar(mesh, ax=panels, label=_heading(score, units))
    others = f"; {_held_text(held)}" if held else ""
    bases = "".join(f"; {_axis_label(a, results.bases[a.path])}" for a in (x_axis, y_axis) if a.relative)
    return PageFigure(f"Heat map: {label} over {x_axis.title} and {y_axis.title}",
                      f"A panel per strategy on one colour scale{bases}{others}; hatched: a run that failed, faulted or did "
                      "not complete; grey: no value that counts (failed, faulted, undefined, or not run yet).", figure)


def _heat_ticks(set_ticks, set_labels, values: Sequence[float]) -> None:
    step = max(1, math.ceil(len(values) / HEAT_TICKS))
    chosen = list(range(0, len(values), step))
    set_ticks([i + 0.5 for i in chosen])
    set_labels([f"{values[i]:.3g}" for i in chosen], fontsize=7)


__all__ = ["Results", "axis_bases", "ranking", "ranking_text", "run_state", "summarise",
           "write_page"]
