"""Pass/fail criteria: a tolerance band on a score, checked after a run.

A scenario file's ``[criteria]`` table gives them (``docs/api.md``, "Criteria"):

.. code-block:: toml

    [criteria]                                   # every strategy's run
    overshoot_pct = { max = 5.0 }
    settling_time_s = { max = 0.1 }

    [criteria.conditioned]                       # this strategy's only
    rise_time_s = { paper = true, tolerance_pct = 10 }   # within 10 % of the paper's t_r
    steady_state_error = { target = 0.0, tolerance = 0.05 }

A band is ``min`` and/or ``max`` (inclusive), or ``target`` with ``tolerance``
(absolute, in the score's unit) or ``tolerance_pct`` (of the target), or
``paper = true`` with a tolerance: the target is then the paper's value for
that strategy (Espina et al. Tables II/III, from the scenario's ``[paper]``).
An undefined score (a response that never settled has no settling time)
fails every band, and so does a paper-relative band where the paper gives no
value. The pytest plugin's assertions (:mod:`harness.assertions`) use the
same bands, and the same words when one fails.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from harness.errors import ScenarioError

BAND_KEYS = ("min", "max", "target", "tolerance", "tolerance_pct", "paper")


@dataclass(frozen=True)
class Band:
    """A closed interval ``[low, high]`` a score must lie in; either end may be infinite.

    Made directly, or with :meth:`around` (a target and a tolerance), or from a criterion's table
    (:func:`parse_band`). ``target`` is kept for the message (None for a plain min/max band).
    """

    low: float = -math.inf
    high: float = math.inf
    target: float | None = None

    def __post_init__(self) -> None:
        for name in ("low", "high"):
            if math.isnan(getattr(self, name)):
                raise ValueError(f"a band's {name} is NaN")
        if self.low > self.high:
            raise ValueError(f"a band's low end {self.low:g} is above its high end {self.high:g}")

    @classmethod
    def around(cls, target: float, tolerance: float | None = None, tolerance_pct: float | None = None) -> Band:
        """``target`` +- ``tolerance`` (absolute) or +- ``tolerance_pct`` % of ``abs(target)``."""
        if (tolerance is None) == (tolerance_pct is None):
            raise ValueError("a band around a target takes one of tolerance and tolerance_pct")
        width = tolerance if tolerance is not None else abs(target) * tolerance_pct / 100.0
        if not (math.isfinite(width) and width >= 0):
            raise ValueError(f"a tolerance must be a finite number >= 0, got {width!r}")
        return cls(target - width, target + width, target)

    def margin(self, value: float) -> float:
        """How far ``value`` is inside the band (> 0), on its edge (0) or outside it (< 0); NaN if undefined."""
        if math.isnan(value):
            return math.nan
        return min(value - self.low, self.high - value)

    def holds(self, value: float) -> bool:
        return self.low <= value <= self.high  # False for NaN

    def text(self, unit: str = "") -> str:
        """``[0.01, 0.02] s`` or ``<= 5 %``, with the target if it has one."""
        unit = f" {unit}" if unit and unit != "-" else ""
        if self.low == -math.inf and self.high == math.inf:
            return "any value"
        if self.low == -math.inf:
            return f"<= {self.high:.6g}{unit}"
        if self.high == math.inf:
            return f">= {self.low:.6g}{unit}"
        around = f" ({self.target:.6g} +- {(self.high - self.low) / 2:.3g})" if self.target is not None else ""
        return f"[{self.low:.6g}, {self.high:.6g}]{unit}{around}"


@dataclass(frozen=True)
class Criterion:
    """A band on one score, for one strategy (or every one, ``strategy`` None).

    ``paper``: the band is made around the paper's value of the score for the run's strategy, with
    ``tolerance`` or ``tolerance_pct`` (``band`` is then unused until :meth:`band_for`).
    """

    score: str
    band: Band
    strategy: str | None = None
    paper: bool = False
    tolerance: float | None = None
    tolerance_pct: float | None = None

    def band_for(self, paper_value: float) -> Band | None:
        """The band a run is checked against (None: a paper-relative band, and the paper has no value)."""
        if not self.paper:
            return self.band
        if math.isnan(paper_value) or (paper_value == 0 and self.tolerance_pct is not None):
            return None  # no value, or a percentage of zero
        return Band.around(paper_value, self.tolerance, self.tolerance_pct)

    def describe(self) -> dict[str, Any]:
        """The criterion as report.json shows it."""
        found = {"score": self.score, "strategy": self.strategy}
        if self.paper:
            return {**found, "paper": True, "tolerance": self.tolerance, "tolerance_pct": self.tolerance_pct}
        return {**found, "min": _finite_or_none(self.band.low), "max": _finite_or_none(self.band.high),
                "target": self.band.target}


@dataclass(frozen=True)
class Outcome:
    """A criterion (or an assertion) checked against a run: the value measured, the band, the margin."""

    score: str
    value: float
    unit: str
    band: Band | None
    passed: bool
    margin: float
    why: str  # one line: what was measured against what

    def as_dict(self) -> dict[str, Any]:
        return {"score": self.score, "value": _finite_or_none(self.value), "unit": self.unit,
                "low": None if self.band is None else _finite_or_none(self.band.low),
                "high": None if self.band is None else _finite_or_none(self.band.high),
                "passed": self.passed, "margin": _finite_or_none(self.margin), "why": self.why}


def check_band(score: str, value: float, band: Band | None, unit: str = "", *, against: str = "") -> Outcome:
    """``value`` of ``score`` against ``band`` (None: no band could be made; ``against`` says why); the
    outcome's ``why`` is the line a failure prints: the value, the band and the margin."""
    unit_text = f" {unit}" if unit and unit != "-" else ""
    shown = "undefined" if math.isnan(value) else f"{value:.6g}{unit_text}"
    if band is None:
        return Outcome(score, value, unit, None, False, math.nan, f"{score} = {shown}: no band ({against})")
    margin = band.margin(value)
    passed = band.holds(value)
    source = f" ({against})" if against else ""
    if math.isnan(value):
        verdict = "undefined, so outside every band"
    elif passed:
        verdict = f"inside by {margin:.3g}{unit_text}"
    else:
        verdict = f"outside by {-margin:.3g}{unit_text}"
    return Outcome(score, value, unit, band, passed, margin, f"{score} = {shown}, band {band.text(unit)}{source}: "
                                                              f"{verdict}")


def check(criteria: tuple[Criterion, ...], strategy: str, scores: Mapping[str, float],
          paper: Mapping[str, float], units: Mapping[str, str], complete: bool = True) -> list[Outcome]:
    """Every criterion that applies to ``strategy``'s run, checked against its ``scores`` (NaN: undefined)
    and the paper's values (``paper``, the same keys; missing or NaN where it gives none). A run that did not
    go to its end (``complete`` False) fails too, whatever its scores so far: one more outcome says so."""
    outcomes = []
    for criterion in criteria:
        if criterion.strategy not in (None, strategy):
            continue
        paper_value = float(paper.get(criterion.score, math.nan))
        band = criterion.band_for(paper_value)
        against = ""
        if criterion.paper:
            against = "around the paper's value"
            if band is None:
                against = ("the paper gives no value for this strategy" if math.isnan(paper_value)
                           else "the paper's value is 0: a percentage of it is no band")
        value = scores.get(criterion.score)
        outcomes.append(check_band(criterion.score, math.nan if value is None else float(value), band,
                                   units.get(criterion.score, ""), against=against))
    if outcomes and not complete:
        outcomes.insert(0, Outcome("complete", math.nan, "", None, False, math.nan,
                                   "the run did not go to its end: its scores are not the scenario's"))
    return outcomes


def parse_criteria(table: Any, metrics: Mapping[str, str], fail: Callable[[str, str], ScenarioError]) -> tuple[Criterion, ...]:
    """A scenario's ``[criteria]`` table: ``score = { band }`` for every strategy, ``[criteria.STRATEGY]``
    tables of the same for one (any label: a reference strategy, or the name of your own controller).
    ``metrics``: the kind's scores and their units; ``fail(where, message)``: the parser's one-line error."""
    if table is None:
        return ()
    if not isinstance(table, dict):
        raise fail("[criteria]", "expected a table of score = { min, max, target, tolerance, ... } entries")
    criteria: list[Criterion] = []
    for key, value in table.items():
        if key in metrics:
            criteria.append(parse_band(key, value, None, fail))
        elif isinstance(value, dict) and all(isinstance(v, dict) for v in value.values()):
            for score, band in value.items():
                if score not in metrics:
                    raise fail(f"[criteria.{key}] {score}", f"unknown score; allowed: {', '.join(metrics)}")
                criteria.append(parse_band(score, band, key, fail))
        else:
            raise fail(f"[criteria] {key}", f"unknown score (or a strategy's table of bands); scores: "
                       f"{', '.join(metrics)}")
    return tuple(criteria)


def parse_band(score: str, spec: Any, strategy: str | None, fail: Callable[[str, str], ScenarioError]) -> Criterion:
    """One ``score = { ... }`` entry of ``[criteria]`` (:data:`BAND_KEYS`)."""
    where = f"[criteria{'.' + strategy if strategy else ''}] {score}"
    if not isinstance(spec, dict):
        raise fail(where, f"expected a band {{ min = ..., max = ... }}, got {spec!r}")
    unknown = [k for k in spec if k not in BAND_KEYS]
    if unknown:
        raise fail(f"{where} {unknown[0]}", f"unknown key; allowed: {', '.join(BAND_KEYS)}")
    for key, value in spec.items():
        if key == "paper":
            if not isinstance(value, bool):
                raise fail(f"{where} paper", f"expected true or false, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise fail(f"{where} {key}", f"expected a finite number, got {value!r}")
        elif key in ("tolerance", "tolerance_pct") and value < 0:
            raise fail(f"{where} {key}", f"expected a number >= 0, got {value!r}")
    bounds = [k for k in ("min", "max") if k in spec]
    around = [k for k in ("target", "paper") if spec.get(k, False) is not False]
    tolerances = [k for k in ("tolerance", "tolerance_pct") if k in spec]
    if bounds and (around or tolerances):
        raise fail(where, "give min/max, or a target (or paper = true) with a tolerance, not both")
    if not bounds and len(around) != 1:
        raise fail(where, "expected min and/or max, or one of target and paper = true with a tolerance")
    if around and len(tolerances) != 1:
        raise fail(where, "a target (or paper = true) takes one of tolerance and tolerance_pct")
    tolerance, tolerance_pct = spec.get("tolerance"), spec.get("tolerance_pct")
    try:
        if around == ["paper"]:
            return Criterion(score, Band(), strategy, True, tolerance, tolerance_pct)
        if around:
            if tolerance_pct is not None and spec["target"] == 0:
                raise fail(f"{where} tolerance_pct", "a percentage of a zero target is a zero-width band: give "
                           "tolerance (absolute) instead")
            return Criterion(score, Band.around(float(spec["target"]), tolerance, tolerance_pct), strategy)
        return Criterion(score, Band(float(spec.get("min", -math.inf)), float(spec.get("max", math.inf))), strategy)
    except ValueError as err:
        raise fail(where, str(err)) from err


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
