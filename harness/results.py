"""What a run gives back to Python: typed scores, the trace as numpy arrays, the timing, the fault, the files.

Built from report.json's content (the report is the record; these are views
of it) by :mod:`harness.api`. A score the run cannot give (a response that
never settled has no settling time) is :data:`undefined <Score.defined>`:
NaN underneath, so that every comparison with it is False and an
``assert result.scores.settling_time_s < 0.05`` fails rather than raising,
and shown as ``undefined``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from harness.record.trace import read_trace_csv


class Score(float):
    """One score in its unit (:attr:`unit`): a float, or undefined (:attr:`defined` False, NaN underneath)."""

    __slots__ = ("unit",)
    unit: str

    def __new__(cls, value: float | None, unit: str = "") -> Score:
        score = super().__new__(cls, math.nan if value is None else value)
        score.unit = unit
        return score

    @property
    def defined(self) -> bool:
        return not math.isnan(self)

    def __repr__(self) -> str:
        return float.__repr__(self) if self.defined else "undefined"

    __str__ = __repr__

    def __reduce__(self):
        return Score, (float(self), self.unit)


class Scores(Mapping[str, Score]):
    """A run's scores by name, each also an attribute (``scores.rise_time_s``); every score of the kind is
    there (:attr:`harness.loop.kind.LoopKind.metric_units`), undefined where the run gives none."""

    def __init__(self, values: Mapping[str, Any], units: Mapping[str, str]) -> None:
        self._scores = {name: Score(_number(values.get(name)), unit) for name, unit in units.items()}

    def __getattr__(self, name: str) -> Score:
        scores = self.__dict__.get("_scores", {})
        if name in scores:
            return scores[name]
        raise AttributeError(f"no score {name!r}; the scores: {', '.join(scores)}")

    def __getitem__(self, name: str) -> Score:
        return self._scores[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._scores)

    def __len__(self) -> int:
        return len(self._scores)

    def __dir__(self) -> list[str]:
        return [*super().__dir__(), *self._scores]

    def __repr__(self) -> str:
        return "Scores(" + ", ".join(f"{name}={score!r}" for name, score in self._scores.items()) + ")"


class TraceColumns(Mapping[str, np.ndarray]):
    """A run's trace (``trace_<strategy>.csv``: one row per control tick), a float64 array by column name
    (``trace["speed_rad_s"]``, also ``trace.speed_rad_s``); read from the file once, when first asked."""

    def __init__(self, path: Path) -> None:
        self.path = path

    @cached_property
    def _columns(self) -> dict[str, np.ndarray]:
        return read_trace_csv(self.path)

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_") or name == "path":
            raise AttributeError(name)
        try:
            return self._columns[name]
        except KeyError:
            raise AttributeError(f"no trace column {name!r}; the columns: {', '.join(self._columns)}") from None

    def __getitem__(self, name: str) -> np.ndarray:
        return self._columns[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._columns)

    def __len__(self) -> int:
        return len(self._columns)

    def __repr__(self) -> str:
        return f"TraceColumns({self.path})"


@dataclass(frozen=True)
class Fault:
    """The plant's latched fault: what tripped, and when (s from the run's start)."""

    message: str
    t_s: float | None


@dataclass(frozen=True)
class RunResult:
    """One strategy's (or one controller's) run of a scenario.

    ================  ==========================================================
    attribute         what
    ================  ==========================================================
    strategy          the reference strategy, or your controller's label
    complete          the run went to its end (else ``error`` says why)
    scores            :class:`Scores`: every score of the kind, typed, undefined
                      where the run gives none
    paper             the paper's values of the same scores (Espina et al.
                      Tables II/III), undefined where it gives none
    criteria          the scenario's ``[criteria]`` that apply, checked
                      (:class:`harness.criteria.Outcome` as dicts)
    passed            every criterion held (None: none applies)
    fault             the plant's :class:`Fault`, if it latched one
    timing            the run's timing (report.json's ``timing``)
    files             each file's path, by report.json's names (``trace``,
                      ``frames``, ``timing``, ``faults``, ...), and ``folder``
    trace             :class:`TraceColumns`
    raw               the result as report.json has it
    ================  ==========================================================
    """

    strategy: str
    complete: bool
    error: str | None
    scores: Scores
    paper: Scores
    criteria: tuple[Mapping[str, Any], ...]
    passed: bool | None
    fault: Fault | None
    timing: Mapping[str, Any]
    files: Mapping[str, Path]
    raw: Mapping[str, Any] = field(repr=False)

    @classmethod
    def from_report(cls, strategy: str, result: Mapping[str, Any], units: Mapping[str, str],
                    folder: Path) -> RunResult:
        files = {name: folder / file for name, file in result["files"].items()}
        files["folder"] = folder
        return cls(
            strategy=strategy, complete=result["complete"], error=result["error"], scores=Scores(result, units),
            paper=Scores(result.get("paper") or {}, units),
            criteria=tuple(MappingProxyType(outcome) for outcome in result.get("criteria") or []),
            passed=result.get("passed"),
            fault=Fault(result["fault"], result["fault_t_s"]) if result["fault"] else None,
            timing=MappingProxyType(result["timing"]), files=MappingProxyType(files), raw=MappingProxyType(result),
        )

    @cached_property
    def trace(self) -> TraceColumns:
        return TraceColumns(self.files["trace"])

    @property
    def failed_criteria(self) -> list[str]:
        """Each failed criterion's line: the value, the band, the margin."""
        return [outcome["why"] for outcome in self.criteria if not outcome["passed"]]


@dataclass(frozen=True)
class Report:
    """Every run of one ``compare`` (or ``run``): the results by strategy, and the report they were filed in.

    ``complete``: every run went to its end; ``passed``: every criterion of every run held (None: the
    scenario has none); ``stopped``: why the runs ended early, if a stop did; ``folder``: where
    report.json, report.md and each run's files are; ``data``: report.json's content.
    """

    scenario: Any
    results: Mapping[str, RunResult]
    complete: bool
    passed: bool | None
    stopped: str | None
    folder: Path
    data: Mapping[str, Any] = field(repr=False)

    @classmethod
    def from_report(cls, scenario: Any, report: Mapping[str, Any], folder: Path) -> Report:
        units = report["units"]
        results = {name: RunResult.from_report(name, result, units, folder)
                   for name, result in report["results"].items()}
        return cls(scenario=scenario, results=MappingProxyType(results), complete=report["complete"],
                   passed=report.get("passed"), stopped=report["stopped"], folder=folder,
                   data=MappingProxyType(report))

    def __getitem__(self, strategy: str) -> RunResult:
        return self.results[strategy]

    @property
    def faulted(self) -> list[str]:
        """The strategies whose runs latched a plant fault."""
        return [name for name, result in self.results.items() if result.fault is not None]


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None
