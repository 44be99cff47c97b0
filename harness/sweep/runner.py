"""``hil sweep``: every point of a sweep file, each strategy a lockstep run, on an executor; one table, one page.

What the output folder holds (:data:`SWEEP_FILES`):

- ``runs.jsonl``: the journal, one line a finished run, appended and synced as each run ends: what a
  killed sweep leaves, and what the next ``hil sweep`` of the same file into the same folder resumes from
  (the runs it holds are not run again; a failed run is).
- ``results.csv``: the table, every point's values and every run's scores, in the sweep's order (points,
  then strategies); written at the end, and as far as it goes when a stop ends the sweep.
- ``sweep.json``: the sweep file's sha256 and path, the base scenario and the base values of relative axes,
  the seed, the executor, the counts, and the page's summary (the spreads, :mod:`harness.sweep.page`).
- ``sweep.html`` and ``sweep.md``: the page (INCOMPLETE until every run is in).

A run's scores are the bench's (``hil run SCENARIO --set PATH=VALUE ...`` gives the same run, bit for bit,
frames and trace included: :func:`harness.bench.run_task`); its frames and trace are not kept unless the
sweep file asks (``keep_files``), which costs about a megabyte a run.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import shutil
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.bench import RunTask, check_strategies, default_strategies, run_task
from harness.errors import InputError, RunInterrupted, ScenarioError
from harness.executors import Executor
from harness.kinds import kind_of, load_scenario
from harness.lifeline import stop_signals_held, stops_raised
from harness.report import StrategyRun
from harness.schema import ScenarioHead
from harness.sweep.spec import Point, SweepError, SweepSpec

JOURNAL = "runs.jsonl"
RESULTS_CSV = "results.csv"
SWEEP_JSON = "sweep.json"
PAGE_HTML = "sweep.html"
PAGE_MD = "sweep.md"
RUNS_FOLDER = "runs"  # each run's own folder, for what it writes (kept files, a fault log, an error)
SWEEP_FILES = (JOURNAL, RESULTS_CSV, SWEEP_JSON, PAGE_HTML, PAGE_MD, RUNS_FOLDER)
#: The columns of every row before the axes and the scores.
HEAD_COLUMNS = ("point", "strategy")
STATUS_COLUMNS = ("complete", "fault", "error", "attempts")
#: The scores the page plots when the sweep file names none: Espina et al.'s Table II columns (t_r, t_p, M_p in
#: rad/s, t_s), where the kind has them, else every score of the kind.
DEFAULT_SCORES = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SweepPlan:
    """A sweep file made concrete: its base scenario, strategies, points and their runs' tasks, checked."""

    spec: SweepSpec
    base: ScenarioHead
    strategies: tuple[str, ...]
    points: tuple[Point, ...]
    base_values: Mapping[str, float]   # each relative axis's value in the base scenario
    tasks: Mapping[str, RunTask]       # by run key (:func:`run_key`), in the sweep's order
    scores: tuple[str, ...]            # the scalar scores of the kind, in its order
    units: Mapping[str, str]


@dataclass(frozen=True)
class SweepOutcome:
    """What a sweep gave: its rows (the table), how many of its runs failed, whether all are in."""

    out: Path
    rows: list[dict[str, Any]]
    failed: int
    complete: bool
    summary: dict[str, Any]


def run_key(point: Point, strategy: str) -> str:
    return f"{point.index:06d}-{strategy}"


def plan_sweep(spec: SweepSpec, out: Path) -> SweepPlan:
    """Check the sweep against its scenario (the settings, each axis path and every point's values, as the
    scenario's keys are checked: a :class:`SweepError` naming the sweep file, the axis and the scenario's
    complaint) and make its runs' tasks."""
    try:
        base = load_scenario(spec.scenario, dict(spec.settings))
    except ScenarioError as err:
        raise SweepError(f"{spec.path}: [sweep] scenario / [settings]: {err}") from None
    kind = kind_of(base)
    strategies = tuple(spec.strategies) or tuple(default_strategies(base))
    try:
        check_strategies(base, list(strategies))
    except InputError as err:
        raise SweepError(f"{spec.path}: [sweep] strategies: {err}") from None
    base_values = {axis.path: _base_value(spec, base, axis.path) for axis in spec.axes if axis.relative}
    settings = dict(spec.settings)
    for axis in spec.axes:  # each axis alone first: a bad path is named as the axis's, not as a point's
        _checked(spec, {**settings, axis.path: _absolute(axis.path, axis.values[0], base_values)},
                 f"[[axes]] {axis.path}")
    points = tuple(spec.points())
    tasks: dict[str, RunTask] = {}
    for point in points:
        overrides = {**settings, **{path: _absolute(path, value, base_values) for path, value in point.values}}
        _checked(spec, overrides, f"point {point.index} ({_describe(point)})")
        for strategy in strategies:
            key = run_key(point, strategy)
            tasks[key] = RunTask(spec.scenario, tuple(overrides.items()), strategy, out / RUNS_FOLDER / key,
                                 keep_files=spec.keep_files)
    scores = tuple(kind.metric_units)
    for name in spec.scores:
        if name not in scores:
            raise SweepError(f"{spec.path}: [sweep] scores: {name!r} is no score of a {base.kind} loop; its scores: "
                             f"{', '.join(scores)}")
    return SweepPlan(spec, base, strategies, points, base_values, tasks, scores, dict(kind.metric_units))


def _absolute(path: str, value: float, base_values: Mapping[str, float]) -> float:
    return value * base_values[path] if path in base_values else value


def _describe(point: Point) -> str:
    return ", ".join(f"{path}={value:g}" for path, value in point.values)


def _checked(spec: SweepSpec, overrides: dict[str, Any], where: str) -> None:
    try:
        load_scenario(spec.scenario, overrides)
    except ScenarioError as err:
        raise SweepError(f"{spec.path}: {where}: {err}") from None


def _base_value(spec: SweepSpec, base: ScenarioHead, path: str) -> float:
    """A relative axis's base: the scenario file's value at ``path``, else the parsed scenario's (a plant
    preset's parameter: ``plant.motor.inertia_kg_m2``)."""
    node: Any = base.raw
    for part in path.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    if node is None:
        node = base
        for part in path.split("."):
            node = getattr(node, part, None)
    if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node) or node == 0:
        _checked(spec, dict(spec.settings) | {path: 1.0}, f"[[axes]] {path}")  # a bad path says so first
        raise SweepError(f"{spec.path}: [[axes]] {path}: relative = true needs a non-zero number at this key in the "
                         f"base scenario, and it has {node!r}; give the values themselves")
    return float(node)


def read_journal(out: Path) -> dict[str, dict[str, Any]]:
    """The runs a sweep into ``out`` finished, by run key (a last line cut short by a kill is skipped)."""
    records: dict[str, dict[str, Any]] = {}
    try:
        lines = (out / JOURNAL).read_text().splitlines()
    except FileNotFoundError:
        return records
    for line in lines:
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        records[record["key"]] = record
    return records


def _record(key: str, task: RunTask, point: Point, run: StrategyRun | None, error: str | None,
            attempts: int) -> dict[str, Any]:
    """A journal line: the run's point, its status and its scalar scores."""
    metrics = run.metrics if run is not None else {}
    scores = {name: value for name, value in metrics.items()
              if isinstance(value, (int, float)) and not isinstance(value, bool)}
    return {"key": key, "point": point.index, "strategy": task.strategy, "values": dict(point.values),
            "complete": bool(run is not None and run.complete), "fault": (run.fault if run is not None else None) or "",
            "error": error or (run.error if run is not None else None) or "", "failed": run is None,
            "attempts": attempts, "scores": scores}


def prepare_folder(spec: SweepSpec, out: Path, force: bool) -> bool:
    """Make ``out`` ready; True if it holds this sweep's earlier runs to resume from. InputError (one line) if
    it is another sweep's (a different sweep file's sha256), or holds files that are not a sweep's."""
    where = f"--out {out}"
    if out.exists() and not out.is_dir():
        raise InputError(f"{where}: a file, not a folder")
    kept = [out / name for name in SWEEP_FILES if (out / name).exists()]
    if force:
        for path in kept:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        kept = []
    if kept:
        try:
            earlier = json.loads((out / SWEEP_JSON).read_text())
        except (OSError, json.JSONDecodeError):
            earlier = {}
        if earlier.get("sweep_sha256") != spec.sha256:
            raise InputError(f"{where}: holds another sweep's results ({earlier.get('sweep_file', 'unknown')}); "
                             "give a new folder, or --force to delete them")
    try:
        (out / RUNS_FOLDER).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"{where}: cannot write there: {err.strerror or err}") from err
    return bool(kept)


def _earlier_seconds(out: Path) -> float:
    """The time the earlier invocations of a resumed sweep took (sweep.json's ``seconds``)."""
    try:
        return float(json.loads((out / SWEEP_JSON).read_text())["seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


def table_rows(plan: SweepPlan, records: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The table's rows, in the sweep's order, for the runs in ``records``."""
    rows = []
    for point in plan.points:
        for strategy in plan.strategies:
            record = records.get(run_key(point, strategy))
            if record is None:
                continue
            row: dict[str, Any] = {"point": point.index, "strategy": strategy, **dict(point.values)}
            row.update({name: record[name] for name in STATUS_COLUMNS})
            row.update({name: record["scores"].get(name, math.nan) for name in plan.scores})
            rows.append(row)
    return rows


def write_table(plan: SweepPlan, rows: list[dict[str, Any]], path: Path) -> None:
    """results.csv: the rows, every float as Python's repr (it reads back bit for bit), whole or not at all."""
    columns = [*HEAD_COLUMNS, *(axis.path for axis in plan.spec.axes), *STATUS_COLUMNS, *plan.scores]
    partial = path.with_name(path.name + ".partial")
    with partial.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([repr(value) if isinstance(value, float) else value for value in
                             (row.get(column, "") for column in columns)])
    partial.replace(path)


def read_table(path: Path) -> list[dict[str, Any]]:
    """results.csv's rows, with numbers as numbers (the exact floats written)."""
    with path.open(newline="") as file:
        return [{key: _cell(key, value) for key, value in row.items()} for row in csv.DictReader(file)]


def _cell(key: str, text: str) -> Any:
    if key in ("strategy", "fault", "error"):
        return text
    if key == "complete":
        return text == "True"
    if key in ("point", "attempts"):
        return int(text)
    return float(text) if text else math.nan


def sweep(spec: SweepSpec, out: Path, executor: Executor, *, force: bool = False, progress=None) -> SweepOutcome:
    """Run the sweep into ``out`` on ``executor`` (resuming from ``out``'s journal), then write its table and
    page. A stop (Ctrl-C, SIGTERM, SIGHUP) ends the workers, writes the table and the page as far as they go
    (marked INCOMPLETE) and raises :class:`RunInterrupted`; the next invocation resumes."""
    from harness.sweep.page import write_page

    plan = plan_sweep(spec, out)
    resumed = prepare_folder(spec, out, force)
    seconds_before = _earlier_seconds(out) if resumed else 0.0
    records = {key: record for key, record in read_journal(out).items()
               if key in plan.tasks and not record["failed"]} if resumed else {}
    todo = {key: task for key, task in plan.tasks.items() if key not in records}
    points_by_key = {run_key(point, strategy): point for point in plan.points for strategy in plan.strategies}
    started = time.perf_counter()
    if records:
        log.info("%s: %d of %d runs are in %s already; %d to run", spec.name, len(records), len(plan.tasks),
                 out / JOURNAL, len(todo))
    log.info("%s: %d points x %d strategies on %s", spec.name, len(plan.points), len(plan.strategies),
             executor.describe())
    complete = False
    # what a SIGKILL leaves: sweep.json (whose sha256 lets the next invocation resume) and a page saying so
    _write_up(plan, out, records, executor, False, seconds_before, write_page)
    try:
        with stops_raised(), (out / JOURNAL).open("a") as journal, (progress or _no_progress)(
                len(plan.tasks), len(records)) as advance:
            try:
                for outcome in executor.run(run_task, todo):
                    record = _record(outcome.key, plan.tasks[outcome.key], points_by_key[outcome.key],
                                     outcome.result, outcome.error, outcome.attempts)
                    with stop_signals_held():  # a line is whole or absent
                        journal.write(json.dumps(record) + "\n")
                        journal.flush()
                        os.fsync(journal.fileno())
                    records[outcome.key] = record
                    if record["failed"]:
                        log.warning("%s: point %d, %s failed twice: %s", spec.name, record["point"],
                                    record["strategy"], record["error"])
                    advance(1)
            finally:
                executor.close()
        complete = True
    except KeyboardInterrupt as err:
        raise RunInterrupted(f"interrupted ({err or 'by the user'}); {len(records)} of {len(plan.tasks)} runs are "
                             f"in {out}: the same command resumes") from None
    finally:
        with stop_signals_held():
            result = _write_up(plan, out, records, executor, complete,
                               seconds_before + time.perf_counter() - started, write_page)
    return result


def _write_up(plan: SweepPlan, out: Path, records: Mapping[str, Mapping[str, Any]], executor: Executor,
              complete: bool, seconds: float, write_page) -> SweepOutcome:
    """The table, the page and sweep.json, as far as the runs go."""
    rows = table_rows(plan, records)
    write_table(plan, rows, out / RESULTS_CSV)
    failed = sum(1 for record in records.values() if record["failed"])
    spec = plan.spec
    status = {"complete": complete and len(records) == len(plan.tasks), "executor": executor.describe(),
              "points": len(plan.points), "runs_total": len(plan.tasks), "runs_done": len(records),
              "runs_failed": failed, "seconds": seconds, "base_values": dict(plan.base_values),
              "scores": [name for name in (spec.scores or DEFAULT_SCORES) if name in plan.scores] or list(plan.scores),
              "units": dict(plan.units), "scenario": plan.base.name, "seed": spec.seed}
    summary: dict[str, Any] = {}
    try:
        summary = write_page(spec, rows, out, status)
    except Exception as err:  # a plotting library's error: the table holds every result all the same
        log.warning("%s not written: %s: %s", out / PAGE_HTML, type(err).__name__, err)
    document = {"sweep_file": str(spec.path), "sweep_sha256": spec.sha256, "name": spec.name,
                "scenario": str(plan.base.path), "scenario_sha256": plan.base.sha256,
                "strategies": list(plan.strategies), "axes": [axis.path for axis in spec.axes],
                "sample": spec.sample, **status, "summary": summary}
    partial = out / (SWEEP_JSON + ".partial")
    partial.write_text(json.dumps(document, indent=1) + "\n")
    partial.replace(out / SWEEP_JSON)
    _remove_empty_run_folders(out / RUNS_FOLDER)
    return SweepOutcome(out, rows, failed, status["complete"], summary)


def _remove_empty_run_folders(folder: Path) -> None:
    """A run that wrote nothing (the usual case: scores only) leaves no folder behind."""
    for path in folder.iterdir():
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()


@contextmanager
def _no_progress(total: int, done: int) -> Iterator:
    yield lambda n: None


@contextmanager
def progress_counter(total: int, done: int, stream=sys.stderr) -> Iterator:
    """``hil sweep``'s progress: on a terminal a bar (tqdm: runs done, their rate, the time left); elsewhere a
    line every tenth of the runs."""
    if stream.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, initial=done, desc="sweep", unit=" runs", file=stream, dynamic_ncols=True,
                   smoothing=0.1)
        try:
            yield bar.update
        finally:
            bar.close()
        return
    started, count, step = time.perf_counter(), [done], max(total // 10, 1)

    def advance(n: int) -> None:
        count[0] += n
        if count[0] % step == 0 or count[0] == total:
            rate = (count[0] - done) / max(time.perf_counter() - started, 1e-9)
            left = (total - count[0]) / rate if rate > 0 else math.inf
            print(f"sweep: {count[0]}/{total} runs, {rate:.2f} runs/s, {left:.0f} s left", file=stream, flush=True)

    yield advance


__all__ = ["SWEEP_FILES", "SweepOutcome", "SweepPlan", "plan_sweep", "read_journal", "read_table", "sweep",
           "table_rows", "write_table"]
