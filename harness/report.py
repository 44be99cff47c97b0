"""The reports of a scenario's runs: report.json, report.md and the comparison table.

What is scored, and how the table and the summary read, is the kind's
(:class:`~harness.loop.kind.LoopKind`); this module lays them out.
"""

from __future__ import annotations

import json
import math
import platform
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any


from harness.faults.record import account_text, fault_lines
from harness.loop.kind import LoopKind

#: 2: "kind", and the phase-current results and "paper"; 3: "stopped"; 4: each result's "faults", the seeds;
#: 5: "ecu" (the mapping of an ECU on its own protocol), timing's "latency_definition" and "ecu", the scenario's
#: "overrides" (its "file" the tables in force); 6: "criteria" and "passed" (the report's and each result's),
#: each result's "paper" (the paper's values of its scores); 7: each speed-loop result's "events" (the scores of
#: every reference and load step, harness.kinds.speed_loop.scores.score_events)
REPORT_SCHEMA_VERSION = 7


@dataclass
class StrategyRun:
    """What one strategy's run produced; ``metrics`` is empty if nothing was scored."""

    strategy: str
    complete: bool
    error: str | None
    fault: str | None
    fault_t_s: float | None
    metrics: dict[str, float]
    files: dict[str, str]
    timing: dict[str, float] = field(default_factory=dict)
    #: the scenario's [[faults]], each with what it injected and what was detected (harness.faults.record)
    faults: list[dict[str, Any]] = field(default_factory=list)
    #: the scenario's [criteria] that apply, each checked (harness.criteria.Outcome.as_dict)
    criteria: list[dict[str, Any]] = field(default_factory=list)

    @property
    def passed(self) -> bool | None:
        """Whether every criterion held; None if the scenario has none for this run."""
        return all(outcome["passed"] for outcome in self.criteria) if self.criteria else None


def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for package in ("hil-bench", "python-can", "cantools", "numpy", "rerun-sdk"):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def build_report(kind: LoopKind, scenario, runs: list[StrategyRun], *, mode: str, bus: Mapping[str, Any],
                 controller: str, stopped: str | None = None, ecu: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """report.json's content; ``stopped``: why the runs ended early, if a stop (Ctrl-C, a signal) ended them;
    ``ecu``: the mapping an ECU ran through (:meth:`harness.ecu.mapping.EcuMapping.describe`), if any."""
    return _json_safe({
        "schema_version": REPORT_SCHEMA_VERSION,
        "kind": scenario.kind,
        "complete": bool(runs) and all(r.complete for r in runs) and stopped is None,
        "passed": None if all(r.passed is None for r in runs) else all(r.passed is not False for r in runs),
        "stopped": stopped,
        "mode": mode,
        "bus": dict(bus),
        "controller": controller,
        "ecu": ecu,
        "seed": [spec.seed for spec in scenario.faults] or None,  # the faults' (the only randomness of a run)
        "scenario": {
            "name": scenario.name, "path": str(scenario.path), "sha256": scenario.sha256,
            "source": scenario.source, "description": scenario.description,
            "control_period_s": scenario.control_period_s, "duration_s": scenario.duration_s,
            "command_delay_periods": scenario.command_delay_periods, "plant_preset": scenario.plant_preset,
            "overrides": dict(scenario.overrides), "file": scenario.raw,
        },
        "criteria": [criterion.describe() for criterion in scenario.criteria],
        "versions": versions(),
        "units": dict(kind.metric_units),
        "results": {
            r.strategy: {**r.metrics, "complete": r.complete, "error": r.error, "fault": r.fault,
                         "fault_t_s": r.fault_t_s, "files": r.files, "timing": r.timing, "faults": r.faults,
                         "passed": r.passed, "criteria": r.criteria,
                         "paper": kind.paper_scores(scenario, r.strategy)}
            for r in runs
        },
        "paper": kind.paper(scenario),
    })


#: The report's "stopped" from the bench's start until its runs are written up: what a SIGKILL leaves.
UNFINISHED = "unfinished: the bench is still running, or it was killed"
#: The page beside report.md (harness.report_page), named in report.md's header.
PAGE_NAME = "report.html"


@dataclass(frozen=True)
class ScoreCell:
    """One strategy's value of one score, in the row's display unit, against the paper's and its criteria.

    ``deviation`` is ours - paper (display unit), ``deviation_pct`` that over abs(paper) in %; each None
    where either value is missing. ``verdict``: None if no criterion of the run is on this score, else
    whether all of them held; ``why``: each such criterion's line.
    """

    strategy: str
    ours: float | None
    paper: float | None
    deviation: float | None
    deviation_pct: float | None
    verdict: bool | None
    why: tuple[str, ...] = ()

    @property
    def verdict_text(self) -> str:
        """``pass``, ``FAIL``, or ``-`` where no criterion is on this score."""
        return "-" if self.verdict is None else "pass" if self.verdict else "FAIL"


@dataclass(frozen=True)
class ScoreRow:
    """A score of report.json's ``units`` as a table shows it: ``label`` (the unit in it once), ``unit``
    (the display unit: a time in ms, every other score in its own), a cell per strategy."""

    key: str
    label: str
    unit: str
    scale: float
    cells: tuple[ScoreCell, ...]


def display_unit(key: str, unit: str) -> tuple[str, str, float]:
    """A score's label, display unit and scale from its unit: times (``*_s``, in s) in ms, the rest as
    they are; the label is the key without a unit suffix its display unit contradicts."""
    if unit == "s":
        return (key[:-2] if key.endswith("_s") else key), "ms", 1e3
    return key, unit, 1.0


def finite(value: Any) -> float | None:
    """``value`` as a float if it is a finite number (not a boolean), else None: a score that is defined."""
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value) else None


def score_rows(report: Mapping[str, Any], defined_only: bool = False) -> list[ScoreRow]:
    """Every score of report.json's ``units``, a cell per strategy: ours, the paper's (each result's
    ``paper``, Espina et al. Tables II/III where the scenario gives them), the deviation, the criteria;
    ``defined_only``: the scores some strategy has a value of (a phase-current run's AC scores are
    undefined for a DC stimulus).

    The one source of report.md's and report.html's score tables."""
    rows = []
    for key, unit in report["units"].items():
        label, shown_unit, scale = display_unit(key, unit)
        cells = []
        for strategy, result in report["results"].items():
            ours, paper = finite(result.get(key)), finite((result.get("paper") or {}).get(key))
            ours = None if ours is None else ours * scale
            paper = None if paper is None else paper * scale
            deviation = ours - paper if ours is not None and paper is not None else None
            deviation_pct = 100.0 * deviation / abs(paper) if deviation is not None and paper else None
            outcomes = [o for o in result.get("criteria") or [] if o["score"] == key]
            cells.append(ScoreCell(strategy, ours, paper, deviation, deviation_pct,
                                   all(o["passed"] for o in outcomes) if outcomes else None,
                                   tuple(o["why"] for o in outcomes)))
        if defined_only and all(c.ours is None and c.paper is None and c.verdict is None for c in cells):
            continue
        rows.append(ScoreRow(key, label if shown_unit in ("", "-") else f"{label} ({shown_unit})", shown_unit,
                             scale, tuple(cells)))
    return rows


def against_paper(rows: list[ScoreRow]) -> list[tuple[ScoreRow, ScoreCell]]:
    """The cells of ``rows`` (:func:`score_rows`) that have the paper's value or a criterion, score by score:
    the rows of both reports' "against the paper" tables."""
    return [(row, c) for row in rows for c in row.cells if c.paper is not None or c.verdict is not None]


def number(value: float | None, spec: str = ".4g", signed: bool = False) -> str:
    """A table's number (``-`` if none): ``spec`` digits, with its sign if ``signed``."""
    if value is None:
        return "-"
    return format(value, ("+" if signed else "") + spec)


def run_marks(result: Mapping[str, Any]) -> str:
    """What a strategy's column header says of its run beside its name: `` (FAULT)``, `` (INCOMPLETE)``."""
    return " (FAULT)" if result.get("fault") else "" if result.get("complete") else " (INCOMPLETE)"


def run_notes(report: Mapping[str, Any]) -> list[str]:
    """A line for each strategy whose run faulted or did not complete: why (under its table)."""
    notes = []
    for strategy, result in report["results"].items():
        if result.get("fault"):
            t = result.get("fault_t_s")
            at = f" at t = {t * 1e3:.1f} ms" if t is not None else ""
            notes.append(f"{strategy} (FAULT): the plant faulted{at}: {result['fault']}; its scores are of "
                         "this faulted run, not of the strategy")
        elif not result.get("complete"):
            notes.append(f"{strategy} (INCOMPLETE): {result.get('error') or 'the run did not finish'}; its "
                         "scores are of the run so far")
    return notes


def cell(value: Any, scale: float, paper: float | None = None, spec: str = ".1f") -> str:
    """A table cell: ``value * scale`` (``-`` if it has none), the paper's value in brackets if given."""
    ours = "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value * scale, spec)
    return ours if paper is None else f"{ours} ({paper:g})"


def comparison_table(kind: LoopKind, report: Mapping[str, Any], markdown: bool = False) -> str:
    """A row per score, a column per strategy (the kind's rows); on the terminal (not ``markdown``) the
    events' rows under it, each event's title on a row of its own (``LoopKind.event_tables``)."""
    results = report["results"]
    header = ["", *((name + run_marks(result)) if markdown else name for name, result in results.items())]
    rows = kind.table_rows(results, report["paper"])
    if any(result.get("criteria") for result in results.values()):
        rows.append(["criteria", *(criteria_verdict(result) for result in results.values())])
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    # report.md and report.html give each event a table of its own (event_table_lines); here its rows follow
    # the table's, under its title on a line of its own
    events = kind.event_tables(report)
    every = [header, *rows, *(row for _, event_rows in events for row in event_rows)]
    widths = [max(len(str(r[i])) for r in every) for i in range(len(header))]

    def line(row: list[str]) -> str:
        return "  ".join(str(c).rjust(w) for c, w in zip(row, widths))

    lines = [line(row) for row in [header, *rows]]
    for title, event_rows in events:
        lines += [title, *(line(row) for row in event_rows)]
    return "\n".join(lines)


def event_table_lines(kind: LoopKind, report: Mapping[str, Any]) -> list[str]:
    """report.md's "Events": a markdown table per scored event of a scenario that has several
    (``LoopKind.event_tables``); none otherwise."""
    tables = kind.event_tables(report)
    if not tables:
        return []
    header = ["", *(name + run_marks(result) for name, result in report["results"].items())]
    lines = ["## Events", "", "Every reference and load step of the scenario, each scored over its window (up to "
             "the next event): a reference step as the table above, a load step by its speed dip (the largest "
             "deviation from the reference), its recovery time into the recovery band and its IAE.", ""]
    for title, rows in tables:
        lines += [f"### {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        lines.append("")
    return lines


def criteria_verdict(result: Mapping[str, Any]) -> str:
    """A result's criteria in a table cell: ``pass 3/3``, ``FAIL 1/3``, or ``-`` if none applies."""
    outcomes = result.get("criteria") or []
    if not outcomes:
        return "-"
    held = sum(outcome["passed"] for outcome in outcomes)
    return f"{'pass' if held == len(outcomes) else 'FAIL'} {held}/{len(outcomes)}"


def _num(value: float | None, spec: str, scale: float = 1.0) -> str:
    return "-" if value is None else format(value * scale, spec)


def _timing_lines(timing: Mapping[str, Any]) -> list[str]:
    def ms(stats: Mapping[str, Any]) -> str:
        return ", ".join(f"{k} {_num(v, '.3f', 1e3)}" for k, v in stats.items()) + " ms"

    if "wall_s" not in timing:  # the run never got as far as its loop
        return [f"- timing ({timing['mode']}): no period run"]
    lines = [f"- timing ({timing['mode']}): {timing['periods']} periods in {_num(timing['wall_s'], '.3f')} s wall"]
    wall_clock = timing["mode"] in ("realtime", "free_running")
    if wall_clock:
        lines.append(f"- tick lateness: {ms(timing['tick_lateness_s'])}; overruns {timing['overruns']}")
    if timing["mode"] != "lockstep":  # on the wall clock only: a lockstep run's latency measures this machine
        lines.append(f"- loop latency ({timing.get('latency_definition', 'feedback -> command')}): "
                     f"{ms(timing['loop_latency_s'])}")
    if timing["mode"] == "realtime":
        lines.append(f"- commands late {timing['late_commands']}, missing {timing['missing_commands']}, "
                     f"duplicate {timing['duplicate_commands']}, out of order {timing['out_of_order_commands']}")
    elif timing["mode"] == "free_running":
        lines.append(f"- periods without a command: {timing['missing_commands']}")
    if timing.get("ecu"):
        ecu = timing["ecu"]
        lines.append(f"- the ECU: {ecu['commands']} commands; its last state {ecu['state'] or '-'}, "
                     f"its last error {ecu['error'] or '-'}")
    if timing.get("frame_log_stalls"):
        lines.append(f"- frame log: the loop waited {timing['frame_log_stalls']} times for its writer (a full ring)")
    assumed = " (assumed)" if timing["bitrate_assumed"] else ""
    lines.append(f"- bus: {_num(timing['frames_per_s'], '.0f')} frames/s, "
                 f"{_num(timing['bits_per_s'], '.0f', 1e-3)} kbit/s with worst-case stuffing = "
                 f"{_num(timing['bus_load_pct'], '.0f')} % of {timing['bitrate_bit_s'] / 1e3:g} kbit/s{assumed}")
    return lines


def score_table_lines(report: Mapping[str, Any]) -> list[str]:
    """report.md's "All scores": a row per score some run has (its unit in its label, times in ms), a column
    per strategy, and a last row with each run's criteria; then, where the paper gives a value or a criterion applies,
    a row per score and strategy with the paper's value, the deviation and the verdict (:func:`score_rows`)."""
    results = report["results"]
    rows = score_rows(report, defined_only=True)
    lines = ["| score | " + " | ".join(name + run_marks(result) for name, result in results.items()) + " |",
             "|---|" + "---|" * len(results)]
    lines += [f"| {row.label} | " + " | ".join(number(c.ours) for c in row.cells) + " |" for row in rows]
    if any(result.get("criteria") for result in results.values()):
        lines.append("| criteria | " + " | ".join(criteria_verdict(result) for result in results.values()) + " |")
    against = against_paper(rows)
    if against:
        lines += ["", "Against the paper (ours - paper: the deviation, in the score's unit and in % of the "
                  "paper's value) and the scenario's criteria:", "",
                  "| score | strategy | ours | paper | ours - paper | ours - paper (%) | criteria |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {row.label} | {c.strategy} | {number(c.ours)} | {number(c.paper)} | "
                  f"{number(c.deviation, '.3g', signed=True)} | {number(c.deviation_pct, '.1f', signed=True)} | "
                  f"{'**FAIL**' if c.verdict is False else c.verdict_text} |" for row, c in against]
    return lines


def write_reports(kind: LoopKind, report: Mapping[str, Any], out_dir: Path, page_name: str | None = PAGE_NAME) -> None:
    """report.json and report.md into ``out_dir``; report.md names the page ``page_name`` beside it (None:
    none is written, :mod:`harness.report_page`)."""
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=False) + "\n")
    scenario = report["scenario"]
    notes = run_notes(report)
    lines = [
        f"# {scenario['name']}: {scenario['description']}",
        "",
        f"- source: {scenario['source']}",
        f"- scenario file: `{scenario['path']}` (sha256 {scenario['sha256'][:12]})"
        + ("; overridden: " + ", ".join(f"`{k} = {v!r}`" for k, v in scenario["overrides"].items())
           if scenario.get("overrides") else ""),
        f"- mode: {report['mode']}, control period {scenario['control_period_s'] * 1e6:g} us, "
        f"command delay {scenario['command_delay_periods']} period(s)",
        f"- bus: {report['bus']['interface']} {report['bus']['channel']}; controller: {report['controller']}",
        *([f"- ECU protocol: {report['ecu']['name']} (mapping `{report['ecu']['mapping']}`, DBC "
           f"`{report['ecu']['dbc']}`)"] if report.get("ecu") else []),
        f"- complete: {'yes' if report['complete'] else '**no**'}"
        + (f"; stopped: {report['stopped']}" if report["stopped"] else ""),
        *([f"- criteria: {'all held' if report['passed'] else '**some failed**'}"] if report.get("passed") is not None
          else []),
        *([f"- plots: [`{page_name}`]({page_name}), a page beside this one"] if page_name else []),
        "",
        *kind.summary_lines(report, comparison_table(kind, report, markdown=True)),
        *([*(f"- {note}" for note in notes), ""] if notes else []),
        *(event_table_lines(kind, report) if report["results"] else []),
        "## All scores",
        "",
        *(score_table_lines(report) if report["results"] else ["No run has finished yet."]),
        "",
    ]
    for strategy, result in report["results"].items():
        lines.append(f"### {strategy}" + ("" if result["complete"] else " (INCOMPLETE)"))
        if result["error"]:
            lines.append(f"- error: {result['error']}")
        if result["fault"]:
            lines.append(f"- **plant fault**: {result['fault']}")
        lines += kind.result_lines(result)
        for outcome in result.get("criteria") or []:
            lines.append(f"- criterion {'held' if outcome['passed'] else '**FAILED**'}: {outcome['why']}")
        lines += _timing_lines(result["timing"])
        if result.get("faults"):
            lines += fault_lines(result["faults"])
        if result["timing"].get("controller_account"):
            lines.append(f"- the controller's own account: {account_text(result['timing']['controller_account'])}")
        lines.append("- files: " + ", ".join(f"`{f}`" for f in result["files"].values()))
        lines.append("")
    (out_dir / "report.md").write_text("\n".join(lines))
