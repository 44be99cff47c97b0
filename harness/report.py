"""Scores of a run and the reports: report.json, report.md, the Table II layout."""

from __future__ import annotations

import json
import math
import platform
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from harness.phase_scoring import PHASE_METRIC_UNITS
from harness.scenario import Scenario
from harness.scoring import peak_abs, score_step, time_where

REPORT_SCHEMA_VERSION = 2  # 2: "kind", and the phase-current results and "paper"

#: The rows of Espina et al. Tables II/III: (label, report key, scale to the paper's unit, paper key).
TABLE_ROWS = (
    ("t_r (ms)", "rise_time_s", 1e3, "rise_time_ms"),
    ("t_p (ms)", "peak_time_s", 1e3, "peak_time_ms"),
    ("M_p (rad/s)", "overshoot", 1.0, "overshoot_rad_s"),
    ("t_s (ms)", "settling_time_s", 1e3, "settling_time_ms"),
)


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


#: Every strategy's result has all of these keys (null when a score cannot be had), and their units.
METRIC_UNITS = {
    "rise_time_s": "s", "peak_time_s": "s", "peak_value": "rad/s", "overshoot": "rad/s", "overshoot_pct": "%",
    "settling_time_s": "s", "steady_state_error": "rad/s", "iae": "rad", "final_value": "rad/s",
    "start_value": "rad/s", "peak_torque_nm": "N.m", "torque_limited_time_s": "s",
    "voltage_limited_time_s": "s", "saturated_time_s": "s", "peak_integrator_nm": "N.m",
}


def score_trace(scenario: Scenario, columns: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The run's scores from its trace (Tables II/III plus what a bench reports); NaN where undefined."""
    scores = dict.fromkeys(METRIC_UNITS, math.nan)
    t_s = columns["t_s"]
    in_window = t_s >= scenario.step_time_s
    if in_window.sum() < 2:
        return scores
    scores.update(score_step(
        t_s, columns["speed_rad_s"], step_time_s=scenario.step_time_s, start_value=scenario.step_start_rad_s,
        target_value=scenario.step_target_rad_s, reference=columns["speed_ref_rad_s"], settings=scenario.scoring,
        final_value=scenario.step_target_rad_s if scenario.final_value_is_target else None,
    ).as_dict())

    def peak_of(column: np.ndarray) -> float:
        finite = column[np.isfinite(column)]
        return peak_abs(finite) if finite.size else math.nan

    saturated = columns["saturated"][in_window]
    scores.update(
        peak_torque_nm=peak_of(columns["torque_nm"]),
        torque_limited_time_s=time_where(t_s[in_window], columns["torque_limited"][in_window] == 1),
        voltage_limited_time_s=float(np.nansum(columns["voltage_limited_s"][in_window])),
        saturated_time_s=math.nan if np.isnan(saturated).all() else time_where(t_s[in_window], saturated == 1),
        peak_integrator_nm=peak_of(columns["integrator_nm"]),
    )
    return scores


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


#: The rows of a phase-current comparison: (label, report key, scale, format).
PHASE_TABLE_ROWS = (
    ("peak y (V)", "peak_output_v", 1.0, ".3f"),
    ("final y (V)", "final_output_v", 1.0, ".3f"),
    ("rollovers", "rollovers", 1.0, ".0f"),
    ("1st rollover (ms)", "first_rollover_s", 1e3, ".1f"),
    ("saturated (ms)", "saturated_time_s", 1e3, ".1f"),
    ("sat. exit (ms)", "saturation_exit_s", 1e3, ".1f"),
    ("sat. end (ms)", "saturation_end_s", 1e3, ".1f"),
    ("y fundamental (V)", "output_fundamental_v", 1.0, ".3f"),
    ("y THD (%)", "output_thd_pct", 1.0, ".2f"),
    ("i amplitude (A)", "current_amplitude_a", 1.0, ".3f"),
    ("amplitude err (%)", "amplitude_error_pct", 1.0, ".2f"),
    ("phase err (deg)", "phase_error_deg", 1.0, ".2f"),
    ("i THD (%)", "current_thd_pct", 1.0, ".2f"),
)


def _paper(scenario) -> dict[str, Any]:
    if scenario.kind == "speed_loop":
        return {"table": scenario.paper_table, "results": scenario.paper_results}
    return {"figure": scenario.paper_figure, "shows": scenario.paper_shows}


def build_report(scenario, runs: list[StrategyRun], *, mode: str, bus: Mapping[str, Any],
                 controller: str) -> dict[str, Any]:
    """report.json's content; ``scenario`` is a speed-loop or a phase-current one."""
    return _json_safe({
        "schema_version": REPORT_SCHEMA_VERSION,
        "kind": scenario.kind,
        "complete": bool(runs) and all(r.complete for r in runs),
        "mode": mode,
        "bus": dict(bus),
        "controller": controller,
        "seed": None,  # no randomness in lockstep runs of these scenarios
        "scenario": {
            "name": scenario.name, "path": str(scenario.path), "sha256": scenario.sha256,
            "source": scenario.source, "description": scenario.description,
            "control_period_s": scenario.control_period_s, "duration_s": scenario.duration_s,
            "command_delay_periods": scenario.command_delay_periods, "plant_preset": scenario.plant_preset,
            "file": scenario.raw,
        },
        "versions": versions(),
        "units": METRIC_UNITS if scenario.kind == "speed_loop" else PHASE_METRIC_UNITS,
        "results": {
            r.strategy: {**r.metrics, "complete": r.complete, "error": r.error, "fault": r.fault,
                         "fault_t_s": r.fault_t_s, "files": r.files, "timing": r.timing}
            for r in runs
        },
        "paper": _paper(scenario),
    })


def _cell(value: Any, scale: float, paper: float | None, spec: str = ".1f") -> str:
    ours = "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value * scale, spec)
    return ours if paper is None else f"{ours} ({paper:g})"


def comparison_table(report: Mapping[str, Any], markdown: bool = False) -> str:
    """A row per score, a column per strategy. Speed loop: Tables II/III's layout, the paper's value in
    brackets. Phase current: the rows of PHASE_TABLE_ROWS that any strategy has a value for."""
    results = report["results"]
    strategies = list(results)
    header = ["", *strategies]
    if report.get("kind", "speed_loop") == "speed_loop":
        paper = report["paper"]["results"]
        rows = [[label, *(_cell(results[s].get(key), scale, paper.get(s, {}).get(paper_key)) for s in strategies)]
                for label, key, scale, paper_key in TABLE_ROWS]
    else:
        rows = [[label, *(_phase_cell(results[s], key, scale, spec) for s in strategies)]
                for label, key, scale, spec in PHASE_TABLE_ROWS
                if any(results[s].get(key) is not None for s in strategies)]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    return "\n".join("  ".join(str(c).rjust(w) for c, w in zip(r, widths)) for r in [header, *rows])


def _phase_cell(result: Mapping[str, Any], key: str, scale: float, spec: str) -> str:
    """A phase-current score; a peak the telemetry frame clipped is only a lower bound (">=")."""
    cell = _cell(result.get(key), scale, None, spec)
    clipped = key == "peak_output_v" and (result.get("telemetry_clipped_time_s") or 0) > 0
    return f">={cell}" if clipped else cell


def _num(value: float | None, spec: str, scale: float = 1.0) -> str:
    return "-" if value is None else format(value * scale, spec)


def _timing_lines(timing: Mapping[str, Any]) -> list[str]:
    def ms(stats: Mapping[str, Any]) -> str:
        return ", ".join(f"{k} {_num(v, '.3f', 1e3)}" for k, v in stats.items()) + " ms"

    if "wall_s" not in timing:  # the run never got as far as its loop
        return [f"- timing ({timing['mode']}): no period run"]
    lines = [f"- timing ({timing['mode']}): {timing['periods']} periods in {_num(timing['wall_s'], '.3f')} s wall"]
    if timing["mode"] == "realtime":
        lines.append(f"- tick lateness: {ms(timing['tick_lateness_s'])}; overruns {timing['overruns']}")
    lines.append(f"- loop latency (feedback -> command): {ms(timing['loop_latency_s'])}")
    if timing["mode"] == "realtime":
        lines.append(f"- commands late {timing['late_commands']}, missing {timing['missing_commands']}, "
                     f"duplicate {timing['duplicate_commands']}, out of order {timing['out_of_order_commands']}")
    assumed = " (assumed)" if timing["bitrate_assumed"] else ""
    lines.append(f"- bus: {_num(timing['frames_per_s'], '.0f')} frames/s, "
                 f"{_num(timing['bits_per_s'], '.0f', 1e-3)} kbit/s with worst-case stuffing = "
                 f"{_num(timing['bus_load_pct'], '.0f')} % of {timing['bitrate_bit_s'] / 1e3:g} kbit/s{assumed}")
    return lines


def _summary_lines(report: Mapping[str, Any]) -> list[str]:
    if report.get("kind", "speed_loop") == "speed_loop":
        return [
            f"## Step response, ours ({report['paper']['table'] or 'paper'} in brackets)",
            "",
            comparison_table(report, markdown=True),
            "",
            "M_p is the absolute overshoot in rad/s; t_r runs between the crossings of the scenario's rise "
            "limits (from the step itself when the lower limit is 0); t_s is the last exit from the settling band.",
            "",
        ]
    paper = report["paper"]
    return [
        f"## {paper['figure'] or 'Results'}",
        "",
        *([f"The paper shows: {paper['shows']}", ""] if paper["shows"] else []),
        comparison_table(report, markdown=True),
        "",
        "Phase a; y is the controller's output before saturation, in its own unit (its telemetry; '>=' where "
        "y reached the telemetry frame's range). Sat. exit: from the scenario's event until y is first inside "
        "its limits; sat. end: until its last saturated period ends.",
        "",
    ]


def _frequency_response_lines(rows: list[Mapping[str, float]]) -> list[str]:
    lines = ["", "| w (rad/s) | gain | phase (deg) | eq (10) gain | eq (10) phase | (11)-(13) gain | (11)-(13) phase |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['omega_rad_s']:g} | {r['gain']:.4g} | {r['phase_deg']:.2f} | {r['continuous_gain']:.4g} | "
                     f"{r['continuous_phase_deg']:.2f} | {r['discrete_gain']:.4g} | {r['discrete_phase_deg']:.2f} |")
    return lines + [""]


def write_reports(report: Mapping[str, Any], out_dir: Path) -> None:
    (out_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=False) + "\n")
    scenario = report["scenario"]
    lines = [
        f"# {scenario['name']}: {scenario['description']}",
        "",
        f"- source: {scenario['source']}",
        f"- scenario file: `{scenario['path']}` (sha256 {scenario['sha256'][:12]})",
        f"- mode: {report['mode']}, control period {scenario['control_period_s'] * 1e6:g} us, "
        f"command delay {scenario['command_delay_periods']} period(s)",
        f"- bus: {report['bus']['interface']} {report['bus']['channel']}; controller: {report['controller']}",
        f"- complete: {'yes' if report['complete'] else '**no**'}",
        "",
        *_summary_lines(report),
        "## All scores",
        "",
    ]
    for strategy, result in report["results"].items():
        lines.append(f"### {strategy}" + ("" if result["complete"] else " (INCOMPLETE)"))
        if result["error"]:
            lines.append(f"- error: {result['error']}")
        if result["fault"]:
            lines.append(f"- **plant fault**: {result['fault']}")
        units = report["units"]
        for key, value in result.items():
            if key in units:
                shown = "-" if value is None else f"{value:.6g} {units[key]}"
                lines.append(f"- {key}: {shown}")
        if "frequency_response" in result:
            lines += _frequency_response_lines(result["frequency_response"])
        lines += _timing_lines(result["timing"])
        lines.append("- files: " + ", ".join(f"`{f}`" for f in result["files"].values()))
        lines.append("")
    (out_dir / "report.md").write_text("\n".join(lines))
