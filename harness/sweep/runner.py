"""``hil sweep``: every point of a sweep file, each strategy a lockstep run, on an executor; one table, one page.

What the output folder holds (named in :mod:`harness.sweep.files`):

- ``runs.jsonl``: the journal, one line a finished run, appended and synced as each run ends: what a
  killed sweep leaves, and what the next ``hil sweep`` of the same file into the same folder resumes from
  (the runs it holds are not run again; a failed run is).
- ``results.csv``: the table, every point's values and every run's scores, in the sweep's order (points,
  then strategies); written at the end, and as far as it goes when a stop ends the sweep.
- ``sweep.json``: the sweep file's sha256 and path, the base scenario's and its sha256 (a resume checks both),
  the axes' base values, the seed, the executor, the counts, and the page's summary (the spreads,
  :mod:`harness.sweep.page`).
- ``sweep.html`` and ``sweep.md``: the page (INCOMPLETE until every run is in).

A run's scores are the bench's (``hil run SCENARIO --set PATH=VALUE ...`` gives the same run, bit for bit,
frames and trace included: :func:`harness.bench.run_task`); its frames and trace are not kept unless the
sweep file asks (``keep_files``), which costs about a megabyte a run.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import shutil
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.bench import RunTask, check_strategies, default_strategies, run_task
from harness.errors import InputError, RunInterrupted, ScenarioError
from harness.executors import Executor
from harness.kinds import kind_of, load_scenario
from harness.lifeline import stop_signals_held, stops_raised
from harness.out_folder import write_whole
from harness.report import StrategyRun
from harness.schema import ScenarioHead
from harness.sweep.files import JOURNAL, PAGE_HTML, RESULTS_CSV, RUNS_FOLDER, SWEEP_FILES, SWEEP_JSON
from harness.sweep.page import write_page
from harness.sweep.spec import Point, SweepError, SweepSpec

#: The columns of every row before the axes and the scores.
HEAD_COLUMNS = ("point", "strategy")
STATUS_COLUMNS = ("complete", "fault", "error", "attempts")
#: The scores the page plots when the sweep file names none: Espina et al.'s Table II columns (t_r, t_p, M_p in
#: rad/s, t_s), where the kind has them (:func:`_plotted_scores`).
DEFAULT_SCORES = ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SweepPlan:
    """A sweep file made concrete: its base scenario, strategies, points and their runs' tasks, checked."""

    spec: SweepSpec
    base: ScenarioHead
    strategies: tuple[str, ...]
    points: tuple[Point, ...]
    base_values: Mapping[str, float]   # each axis's value in the base scenario, where it has one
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
    base_values = {axis.path: _base_value(spec, base, axis.path, axis.relative) for axis in spec.axes}
    relative = {axis.path: base_values[axis.path] for axis in spec.axes if axis.relative}
    settings = dict(spec.settings)
    points = tuple(spec.points())
    first = dict(points[0].values)
    # Each axis's values one at a time (a random axis: its least and greatest draw), the other axes at the first
    # point's: a bad path or value is named before any run; a combination the scenario refuses fails its runs.
    for axis in spec.axes:
        drawn = [point.value(axis.path) for point in points]
        for value in (sorted(set(drawn)) if spec.sample == "grid" else (min(drawn), max(drawn))):
            overrides = {**settings, **_absolute({**first, axis.path: value}, relative)}
            where = f"[[axes]] {axis.path}" if value == first[axis.path] else f"[[axes]] {axis.path} = {value:g}"
            _checked(spec, overrides, where)
    folder = (out / RUNS_FOLDER).resolve()  # a Dask worker's own folder otherwise (docs/sweeps.md)
    tasks: dict[str, RunTask] = {}
    for point in points:
        overrides = tuple({**settings, **_absolute(dict(point.values), relative)}.items())
        for strategy in strategies:
            key = run_key(point, strategy)
            tasks[key] = RunTask(spec.scenario, overrides, strategy, folder / key, keep_files=spec.keep_files)
    scores = tuple(kind.metric_units)
    for name in spec.scores:
        if name not in scores:
            raise SweepError(f"{spec.path}: [sweep] scores: {name!r} is no score of a {base.kind} loop; its scores: "
                             f"{', '.join(scores)}")
    return SweepPlan(spec, base, strategies, points, base_values, tasks, scores, dict(kind.metric_units))


def _absolute(values: Mapping[str, float], relative: Mapping[str, float]) -> dict[str, float]:
    """A point's values as the scenario's: a relative axis's factor times its base value."""
    return {path: value * relative[path] if path in relative else value for path, value in values.items()}


def _checked(spec: SweepSpec, overrides: dict[str, Any], where: str) -> None:
    try:
        load_scenario(spec.scenario, overrides)
    except ScenarioError as err:
        raise SweepError(f"{spec.path}: {where}: {err}") from None


def _base_value(spec: SweepSpec, base: ScenarioHead, path: str, relative: bool) -> float | None:
    """An axis's value in the base scenario: the scenario file's at ``path``, else the parsed scenario's (a
    plant preset's parameter: ``plant.motor.inertia_kg_m2``); None if it has no number there, which a
    relative axis may not be (a SweepError)."""
    node: Any = base.raw
    for part in path.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    if node is None:
        node = base
        for part in path.split("."):
            node = getattr(node, part, None)
    if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node):
        node = None
    if relative and not node:
        _checked(spec, dict(spec.settings) | {path: 1.0}, f"[[axes]] {path}")  # a bad path says so first
        raise SweepError(f"{spec.path}: [[axes]] {path}: relative = true needs a non-zero number at this key in the "
                         f"base scenario, and it has {node!r}; give the values themselves")
    return None if node is None else float(node)


def read_journal(out: Path) -> dict[str, dict[str, Any]]:
    """The runs a sweep into ``out`` finished, by run key (a last line cut short by a kill is skipped)."""
    records: dict[str, dict[str, Any]] = {}
    try:
        lines = _lines(out / JOURNAL)
    except FileNotFoundError:
        return records
    for line in lines:
        try:
            record = json.loads(line)
            records[record["key"]] = record
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    return records


def _lines(path: Path) -> list[str]:
    """The whole lines of ``path`` (a last one without its newline is one a kill cut short: not one)."""
    text = path.read_text()
    return text.splitlines() if text.endswith("\n") else text.splitlines()[:-1]


def _open_journal(path: Path):
    """The journal, to append to: a last line a kill cut short is cut off first (the next line would join it)."""
    journal = path.open("a+b")
    size = journal.seek(0, os.SEEK_END)
    if size:
        journal.seek(size - 1)
        if journal.read(1) != b"\n":  # only then is the whole journal read, to find its last whole line
            journal.seek(0)
            journal.truncate(journal.read().rfind(b"\n") + 1)
    return journal


def _record(key: str, task: RunTask, point: Point, run: StrategyRun | None, error: str | None,
            attempts: int) -> dict[str, Any]:
    """A journal line: the run's point, its status and its scalar scores."""
    metrics = run.metrics if run is not None else {}
    scores = {name: float(value) for name, value in metrics.items()  # numpy's too, as Python's floats
              if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))}
    return {"key": key, "point": point.index, "strategy": task.strategy, "values": dict(point.values),
            "complete": bool(run is not None and run.complete), "fault": (run.fault if run is not None else None) or "",
            "error": error or (run.error if run is not None else None) or "", "failed": run is None,
            "attempts": attempts, "scores": scores}


def prepare_folder(plan: SweepPlan, out: Path, force: bool) -> bool:
    """Make ``out`` ready; True if it holds this sweep's earlier runs to resume from. InputError (one line) if
    it holds another sweep's (another sweep file's sha256, or its base scenario's since: a mixed table), or a
    sweep's files without sweep.json, unless ``force`` (they are deleted)."""
    where = f"--out {out}"
    if out.exists() and not out.is_dir():
        raise InputError(f"{where}: a file, not a folder")
    kept = [out / name for name in SWEEP_FILES if (out / name).exists()]
    earlier = _earlier(out)
    if kept == [out / RUNS_FOLDER] and not any(kept[0].iterdir()):
        kept = []  # a sweep killed as it started: nothing of it to resume, nothing of anyone's to delete
    if kept and not force and not earlier:
        raise InputError(f"{where}: holds a sweep's files but no {SWEEP_JSON} (another program's, or a sweep's whose "
                         f"{SWEEP_JSON} is lost); give a new folder, or --force to delete them")
    if kept and not force:
        same = (earlier.get("sweep_sha256"), earlier.get("scenario_sha256")) == (plan.spec.sha256, plan.base.sha256)
        if not same:
            what = ("its base scenario has changed since" if earlier.get("sweep_sha256") == plan.spec.sha256
                    else f"another sweep's results ({earlier.get('sweep_file', 'unknown')})")
            raise InputError(f"{where}: holds {what}; give a new folder, or --force to delete them")
    if force:
        for path in kept:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        kept = []
    try:
        (out / RUNS_FOLDER).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"{where}: cannot write there: {err.strerror or err}") from err
    return bool(kept)


def _earlier(out: Path) -> dict[str, Any]:
    """sweep.json of an earlier invocation into ``out`` (empty if none)."""
    try:
        document = json.loads((out / SWEEP_JSON).read_text())
    except (OSError, ValueError):
        return {}
    return document if isinstance(document, dict) else {}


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
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(columns)
    for row in rows:
        writer.writerow([float.__repr__(value) if isinstance(value, float) else value for value in
                         (row.get(column, "") for column in columns)])
    write_whole(path, text.getvalue())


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
    page; the executor is closed at the end, whatever happens. A stop (Ctrl-C, SIGTERM, SIGHUP) ends the
    workers, writes the table and the page as far as they go (marked INCOMPLETE) and raises
    :class:`RunInterrupted`; the next invocation resumes. ``progress(total, done)``: a context manager that
    gives a function to call with each run done (:func:`harness.view.progress.count_bar`)."""
    with executor:
        if spec.keep_files and not executor.children_allowed:
            raise SweepError(f"{spec.path}: [sweep] keep_files: each run's frame log is written by a process of its "
                             f"own, which {executor.name}'s workers may not start; run it on the pool, or give "
                             "hil run a point's settings")
        plan = plan_sweep(spec, out)
        resumed = prepare_folder(plan, out, force)
        seconds_before = float(_earlier(out).get("seconds", 0.0)) if resumed else 0.0
        records = {key: record for key, record in read_journal(out).items()
                   if key in plan.tasks and not record["failed"]} if resumed else {}
        todo = {key: task for key, task in plan.tasks.items() if key not in records}
        points_by_key = {run_key(point, strategy): point for point in plan.points for strategy in plan.strategies}
        if records:
            log.info("%s: %d of %d runs are in %s already; %d to run", spec.name, len(records), len(plan.tasks),
                     out / JOURNAL, len(todo))
        log.info("%s: %d points x %d strategies on %s", spec.name, len(plan.points), len(plan.strategies),
                 executor.describe())
        started = time.perf_counter()
        complete = False
        with stop_signals_held():  # what a SIGKILL leaves: sweep.json (the next invocation resumes) and the page
            _write_up(plan, out, records, executor, False, seconds_before)
        try:
            with stops_raised(), _open_journal(out / JOURNAL) as journal, (progress or _no_progress)(
                    len(plan.tasks), len(records)) as advance:
                for outcome in executor.run(run_task, todo):
                    with stop_signals_held():  # a line is whole or absent, and in the table if in the journal
                        record = _record(outcome.key, plan.tasks[outcome.key], points_by_key[outcome.key],
                                         outcome.result, outcome.error, outcome.attempts)
                        journal.write(json.dumps(record).encode() + b"\n")
                        journal.flush()
                        os.fsync(journal.fileno())
                        records[outcome.key] = record
                    if record["failed"]:
                        log.warning("%s: point %d, %s failed twice: %s", spec.name, record["point"],
                                    record["strategy"], record["error"])
                    advance(1)
            complete = True
        except KeyboardInterrupt as err:
            raise RunInterrupted(f"interrupted ({err or 'by the user'}); {len(records)} of {len(plan.tasks)} runs "
                                 f"are in {out}: the same command resumes") from None
        finally:
            with stop_signals_held():
                executor.close()  # the workers end before the write-up (a stop: they are abandoned)
                result = _write_up(plan, out, records, executor, complete,
                                   seconds_before + time.perf_counter() - started)
        return result


def _write_up(plan: SweepPlan, out: Path, records: Mapping[str, Mapping[str, Any]], executor: Executor,
              complete: bool, seconds: float) -> SweepOutcome:
    """sweep.json, the table and the page, as far as the runs go (sweep.json first: it is what a resumed sweep
    is recognised by)."""
    rows = table_rows(plan, records)
    failed = sum(1 for record in records.values() if record["failed"])
    spec = plan.spec
    status = {"complete": complete and len(records) == len(plan.tasks), "executor": executor.describe(),
              "points": len(plan.points), "runs_total": len(plan.tasks), "runs_done": len(records),
              "runs_failed": failed, "seconds": seconds,
              "base_values": {path: value for path, value in plan.base_values.items() if value is not None},
              "scores": _plotted_scores(plan, rows),
              "units": dict(plan.units), "scenario": plan.base.name, "seed": spec.seed}
    document = {"sweep_file": str(spec.path), "sweep_sha256": spec.sha256, "name": spec.name,
                "scenario": str(plan.base.path), "scenario_sha256": plan.base.sha256,
                "strategies": list(plan.strategies), "axes": [axis.path for axis in spec.axes],
                "sample": spec.sample, **status}
    write_whole(out / SWEEP_JSON, json.dumps(document, indent=1) + "\n")
    write_table(plan, rows, out / RESULTS_CSV)
    summary: dict[str, Any] = {}
    try:
        summary = write_page(spec, rows, out, status)
    except Exception as err:  # a plotting library's error: the table holds every result all the same
        log.warning("%s not written: %s: %s", out / PAGE_HTML, type(err).__name__, err)
    if summary:
        write_whole(out / SWEEP_JSON, json.dumps({**document, "summary": summary}, indent=1) + "\n")
    _remove_empty_run_folders(out / RUNS_FOLDER)
    return SweepOutcome(out, rows, failed, status["complete"], summary)


def _plotted_scores(plan: SweepPlan, rows: list[dict[str, Any]]) -> list[str]:
    """What the page plots: the sweep file's scores; else Table II's (a speed loop's); else every score of the
    kind that some run has (a phase-current loop's step scores are undefined on a sine, and the other way)."""
    if plan.spec.scores:
        return list(plan.spec.scores)
    table = [name for name in DEFAULT_SCORES if name in plan.scores]
    if table:
        return table
    scored = [name for name in plan.scores if any(math.isfinite(row.get(name, math.nan)) for row in rows)]
    return scored or list(plan.scores)


def _remove_empty_run_folders(folder: Path) -> None:
    """A run that wrote nothing (the usual case: scores only) leaves no folder behind."""
    for path in folder.iterdir():
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()


@contextmanager
def _no_progress(total: int, done: int) -> Iterator:
    yield lambda n: None


__all__ = ["SweepOutcome", "SweepPlan", "plan_sweep", "read_journal", "read_table", "sweep", "table_rows",
           "write_table"]
