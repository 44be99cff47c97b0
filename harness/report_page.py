"""report.html: one self-contained page of a scenario's runs, beside report.md.

The header (the scenario, its source, the mode, the bus, the controller, complete or stopped, the criteria,
links to the run's files), the kind's table, the kind's figures (:meth:`~harness.loop.kind.LoopKind.page_figures`,
each a PNG inlined as base64: nothing is fetched when the page is viewed), a realtime run's timing (tick
lateness and loop latency per strategy, the bus load; none in lockstep, where a wall-clock latency measures
only this machine), and every score with the paper's value, the deviation and the criteria
(:func:`harness.report.score_rows`, report.md's too).

Written at the start of a run (no run has finished: the page says so, and draws nothing), and again at its
end, an interrupted one's included (the traces that exist). matplotlib is imported only when a figure is drawn.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harness.loop.kind import LoopKind
from harness.plotting import PageFigure, PageTraces, colours, new_figure, png_bytes, read_csv_chunks
from harness.report import (PAGE_NAME, UNFINISHED, against_paper, criteria_verdict, number, run_marks, run_notes,
                            score_rows)

#: Histogram bins of a realtime run's tick lateness and loop latency.
TIMING_BINS = 60

STYLE = """
body { font-family: sans-serif; max-width: 1060px; margin: 1em auto; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: right; }
th:first-child, td:first-child, table.header td, table.header th { text-align: left; }
td.fail, th.fail, .fail { color: #b00; font-weight: bold; } td.pass { color: #070; }
.banner { padding: 0.5em 1em; margin: 1em 0; border: 2px solid #b00; background: #fee; }
.pending { border-color: #888; background: #eee; }
figure { margin: 1em 0; } figure img { max-width: 100%; } figcaption { font-size: 0.9em; color: #444; }
"""


def write_page(kind: LoopKind, scenario, report: Mapping[str, Any], out_dir: Path, figures: bool = True) -> Path:
    """report.html of ``report`` (report.json's content) into ``out_dir``; ``figures`` False: the page's
    tables only (no trace is read, matplotlib is not imported)."""
    drawn: list[PageFigure] = []
    traces = PageTraces(out_dir, report["results"], scenario.control_period_s) if figures else None
    if traces is not None and traces.strategies:
        drawn = list(kind.page_figures(scenario, report, traces))
        if report["mode"] != "lockstep":
            timing = timing_figure(report, out_dir)
            if timing is not None:
                drawn.append(timing)
    path = out_dir / PAGE_NAME
    path.write_text(page_html(kind, report, out_dir, drawn))
    return path


def status(report: Mapping[str, Any]) -> str:
    """The page's verdict on its runs: ``runs not finished``, ``FAULT``, ``INCOMPLETE``, or ``complete``."""
    results = report["results"]
    if not results and report.get("stopped"):
        return "runs not finished"
    if any(result.get("fault") for result in results.values()):
        return "FAULT"
    return "complete" if report["complete"] else "INCOMPLETE"


def page_html(kind: LoopKind, report: Mapping[str, Any], out_dir: Path, figures: Sequence[PageFigure]) -> str:
    scenario = report["scenario"]
    verdict = status(report)
    title = f"{scenario['name']}: {scenario['description']}" + ("" if verdict == "complete" else f" ({verdict})")
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{escape(title)}</title>"
             f"<style>{STYLE}</style></head><body>", f"<h1>{escape(title)}</h1>", _header(report, out_dir)]
    if verdict == "runs not finished":
        again = "; the bench writes this page again once they have" if report["stopped"] == UNFINISHED else ""
        parts.append(f"<p class=\"banner pending\" id=\"status\">The runs have not finished ({escape(report['stopped'])})"
                     f"{again}.</p>")
    elif verdict != "complete":
        why = [*run_notes(report), *([f"stopped: {report['stopped']}"] if report.get("stopped") else [])]
        parts.append(f"<div class=\"banner\" id=\"status\"><strong>{verdict}</strong><ul>"
                     + "".join(f"<li>{escape(line)}</li>" for line in why) + "</ul></div>")
    if report["results"]:
        parts += [f"<h2>{escape(_table_title(report))}</h2>", _kind_table(kind, report)]
        if report["paper"].get("shows"):
            parts.append(f"<p>The paper shows: {escape(report['paper']['shows'])}</p>")
        parts.append(_event_tables(kind, report))
    parts += [figure_html(figure) for figure in figures]
    if report["results"]:
        parts += ["<h2>All scores</h2>", _scores_table(report), _against_table(report), _criteria_list(report)]
    parts.append("</body></html>\n")
    return "\n".join(part for part in parts if part)


def figure_html(figure: PageFigure) -> str:
    """A figure as the page shows it: its title, the PNG inlined as base64 (nothing fetched), its caption."""
    encoded = base64.b64encode(png_bytes(figure.figure)).decode("ascii")
    return (f"<figure class=\"plot\"><h2>{escape(figure.title)}</h2><img alt=\"{escape(figure.title)}\" "
            f"src=\"data:image/png;base64,{encoded}\"><figcaption>{escape(figure.caption)}</figcaption></figure>")


def escape(text: Any) -> str:
    """``text`` for an HTML page (quotes too: it goes into attributes)."""
    return html.escape(str(text), quote=True)


def _link(name: str, out_dir: Path) -> str:
    return f"<a href=\"{escape(name)}\">{escape(name)}</a>" if (out_dir / name).exists() else f"{escape(name)} (not written)"


def _header(report: Mapping[str, Any], out_dir: Path) -> str:
    scenario = report["scenario"]
    bus = report["bus"]
    files = [name for result in report["results"].values() for name in result.get("files", {}).values()]
    rows = [
        ("scenario", f"{scenario['name']} (<code>{escape(scenario['path'])}</code>, sha256 {scenario['sha256'][:12]})"
         + ("; overridden: " + ", ".join(f"<code>{escape(k)} = {escape(repr(v))}</code>" for k, v in scenario["overrides"].items())
            if scenario.get("overrides") else "")),
        ("source", escape(scenario["source"])),
        ("mode", f"{escape(report['mode'])}, control period {scenario['control_period_s'] * 1e6:g} us, command delay "
                 f"{scenario['command_delay_periods']} period(s)"),
        ("bus", f"{escape(bus['interface'])} {escape(bus['channel'])}"),
        ("controller", escape(report["controller"])),
        ("complete", ("yes" if report["complete"] else "<span class=\"fail\">no</span>")
         + (f"; stopped: {escape(report['stopped'])}" if report.get("stopped") else "")),
        ("criteria", "none" if report.get("passed") is None else
         "all held" if report["passed"] else "<span class=\"fail\">some failed</span>"),
        ("files", ", ".join(_link(name, out_dir) for name in ["report.md", "report.json", *files, "trace.rrd"])),
    ]
    return "<table class=\"header\">" + "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows) + "</table>"


def _table_title(report: Mapping[str, Any]) -> str:
    paper = report["paper"]
    return paper.get("table") or paper.get("figure") or "Results"


def _kind_table(kind: LoopKind, report: Mapping[str, Any]) -> str:
    """The kind's table (report.md's and hil's: ``LoopKind.table_rows``), the runs' marks in its header."""
    results = report["results"]
    head = "".join(f"<th{' class=fail' if run_marks(r) else ''}>{escape(name + run_marks(r))}</th>"
                   for name, r in results.items())
    body = kind.table_rows(results, report["paper"])
    if any(result.get("criteria") for result in results.values()):
        body.append(["criteria", *(criteria_verdict(result) for result in results.values())])
    rows = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in body)
    return f"<table class=\"kind\"><tr><th></th>{head}</tr>{rows}</table>"


def _event_tables(kind: LoopKind, report: Mapping[str, Any]) -> str:
    """A table per scored event of a scenario that has several (``LoopKind.event_tables``, report.md's)."""
    tables = kind.event_tables(report)
    if not tables:
        return ""
    results = report["results"]
    head = "".join(f"<th>{escape(name + run_marks(r))}</th>" for name, r in results.items())
    parts = ["<h2>Events</h2><p>Every reference and load step, each scored over its window (up to the next "
             "event): a reference step as the table above, a load step by its speed dip, its recovery time into "
             "the recovery band and its IAE.</p>"]
    for i, (title, rows) in enumerate(tables):
        body = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in row) + "</tr>" for row in rows)
        parts.append(f"<h3>{escape(title)}</h3><table class=\"event\" id=\"event-{i + 1}\"><tr><th></th>{head}</tr>"
                     f"{body}</table>")
    return "\n".join(parts)


def _scores_table(report: Mapping[str, Any]) -> str:
    results = report["results"]
    head = "".join(f"<th>{escape(name + run_marks(r))}</th>" for name, r in results.items())
    body = "".join(f"<tr><td>{escape(row.label)}</td>" + "".join(f"<td>{number(c.ours)}</td>" for c in row.cells)
                   + "</tr>" for row in score_rows(report, defined_only=True))
    return f"<table id=\"scores\"><tr><th>score</th>{head}</tr>{body}</table>"


def _against_table(report: Mapping[str, Any]) -> str:
    """A row per score and strategy that has the paper's value or a criterion: ours, the paper's, ours -
    paper (in the score's unit and in % of the paper's), the verdict."""
    rows = []
    for row, c in against_paper(score_rows(report)):
        css = "" if c.verdict is None else " class=\"pass\"" if c.verdict else " class=\"fail\""
        rows.append(f"<tr data-score=\"{escape(row.key)}\" data-strategy=\"{escape(c.strategy)}\"><td>{escape(row.label)}</td>"
                    f"<td>{escape(c.strategy)}</td><td>{number(c.ours)}</td><td>{number(c.paper)}</td>"
                    f"<td>{number(c.deviation, '.3g', signed=True)}</td>"
                    f"<td>{number(c.deviation_pct, '.1f', signed=True)}</td>"
                    f"<td{css} title=\"{escape('; '.join(c.why))}\">{c.verdict_text}</td></tr>")
    if not rows:
        return ""
    return ("<h2>Against the paper</h2><p>ours - paper: the deviation, in the score's unit and in % of the "
            "paper's value; criteria: the scenario's [criteria] on that score.</p><table id=\"against\"><tr>"
            "<th>score</th><th>strategy</th><th>ours</th><th>paper</th><th>ours - paper</th>"
            "<th>ours - paper (%)</th><th>criteria</th></tr>" + "".join(rows) + "</table>")


def _criteria_list(report: Mapping[str, Any]) -> str:
    """Each criterion checked, strategy by strategy, with its line (what was measured against what)."""
    items = [f"<li{'' if o['passed'] else ' class=fail'}>{escape(name)}: {'held' if o['passed'] else 'FAILED'}: "
             f"{escape(o['why'])}</li>" for name, result in report["results"].items() for o in result.get("criteria") or []]
    return "<h2>Criteria</h2><ul id=\"criteria\">" + "".join(items) + "</ul>" if items else ""


def timing_figure(report: Mapping[str, Any], out_dir: Path) -> PageFigure | None:
    """A wall-clock run's timing: each strategy's tick lateness and loop latency (timing_<strategy>.csv),
    histograms in ms, and the bus load each needed (report.json's timing)."""
    results = {name: r for name, r in report["results"].items()
               if r.get("files", {}).get("timing") and (out_dir / r["files"]["timing"]).is_file()}
    if not results:
        return None
    colour = colours(list(report["results"]))
    figure, (lateness, latency, load) = new_figure(3, 2.6, sharex=False)
    for ax, key, label in ((lateness, "tick_lateness_s", "tick lateness (ms)"),
                           (latency, "loop_latency_s", "loop latency (ms)")):
        high_s = max((r["timing"].get(key, {}).get("max") or 0.0 for r in results.values()), default=0.0)
        edges_ms = np.linspace(0.0, max(high_s * 1e3, 1e-3) * 1.0001, TIMING_BINS + 1)
        for name, result in results.items():
            counts = _histogram(out_dir / result["files"]["timing"], key, edges_ms)
            ax.stairs(counts, edges_ms, color=colour[name], label=name + run_marks(result), lw=1.2)
        ax.set_yscale("symlog", linthresh=1)
        ax.set_xlabel(label)
        ax.set_ylabel("periods")
        ax.legend(fontsize=8)
    names = list(results)
    loads = [results[name]["timing"].get("bus_load_pct") or 0.0 for name in names]
    load.bar(names, loads, color=[colour[name] for name in names])
    bitrates = {r["timing"].get("bitrate_bit_s") for r in results.values()}
    load.set_ylabel("bus load (%)")
    load.axhline(100.0, color="black", ls=":", lw=1.0)
    definition = next(iter(results.values()))["timing"].get("latency_definition", "feedback -> command")
    return PageFigure("Timing (wall clock)",
                      f"Per strategy: how late each tick ran, the loop latency ({definition}), and the bus load "
                      f"with worst-case stuffing, of {', '.join(f'{b / 1e3:g}' for b in bitrates if b)} kbit/s.",
                      figure)


def _histogram(path: Path, column: str, edges_ms: np.ndarray) -> np.ndarray:
    counts = np.zeros(len(edges_ms) - 1)
    for chunk in read_csv_chunks(path, [column]):
        values = chunk[column] * 1e3
        counts += np.histogram(values[np.isfinite(values)], edges_ms)[0]
    return counts


__all__ = ["figure_html", "status", "timing_figure", "write_page", "page_html"]
