"""Assertions on a run's scores (or on raw arrays) whose failure says what was measured against what.

Importable without pytest; the pytest plugin (:mod:`harness.pytest_plugin`) re-exports them.

.. code-block:: python

    from harness.assertions import assert_step, Band

    result = bench.run("espina_table2_no_load", "tracking")
    assert_step(result, overshoot_pct=2.0,                          # a number: at most 2 %
                settling_time_s=Band(0.05, 0.06),                   # a Band: inside it
                paper_tolerance_pct=2.0)                            # each paper value, +- 2 %

Each check is :func:`harness.criteria.check_band`, so a failed assertion
prints the line a failed ``[criteria]`` entry prints: the value, the band,
the margin (``overshoot_pct = 1.65143 %, band <= 1 %: outside by 0.651 %``).
Every failed check is one line of one :class:`AssertionError`; an undefined
score (a response that never settled has no settling time) fails, saying it
is undefined.

A limit is a :class:`~harness.criteria.Band` or a number. A number means "at
most" for the step scores (times, overshoot, IAE); for the signed scores
(``steady_state_error``, ``amplitude_error_pct``, ``phase_error_deg``) it
means "within +- that number".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Union

import numpy as np
from numpy.typing import ArrayLike

from harness.analysis.ac import tracking
from harness.analysis.step import StepScores, StepScoreSettings, score_step
from harness.criteria import Band, Outcome, check_band

__all__ = [
    "Band", "Limit", "assert_ac", "assert_step", "assert_step_response", "check_limits", "paper_values",
    "step_info",
]

#: A Band, or a number (at most; within +- for a signed score).
Limit = Union[Band, float, int]

#: The scores whose sign means something: a number x is the band [-x, x].
SIGNED_SCORES = frozenset({"steady_state_error", "amplitude_error_pct", "phase_error_deg"})

#: The step scores' units; "signal" is the signal's own unit.
STEP_UNITS = {"rise_time_s": "s", "peak_time_s": "s", "overshoot": "signal", "overshoot_pct": "%",
              "settling_time_s": "s", "steady_state_error": "signal", "iae": "signal*s"}


def _band(score: str, limit: Limit) -> Band:
    """A limit as a Band: a Band as it is, a number as "at most" (signed scores: "within +-")."""
    if isinstance(limit, Band):
        return limit
    if isinstance(limit, bool) or not isinstance(limit, (int, float)) or math.isnan(limit):
        raise TypeError(f"{score}: expected a Band or a number, got {limit!r}")
    if score in SIGNED_SCORES:
        return Band(-abs(float(limit)), abs(float(limit)))
    return Band(high=float(limit))


def check_limits(values: Mapping[str, float], limits: Mapping[str, Limit | None],
                 units: Mapping[str, str] | None = None, *, paper: Mapping[str, float] | None = None,
                 paper_tolerance_pct: float | Mapping[str, float] | None = None,
                 strategy: str = "") -> list[Outcome]:
    """Every limit given (None: unchecked) against ``values`` (a missing value is undefined), then the paper's
    values: ``paper_tolerance_pct`` a number checks every score ``paper`` gives (undefined ones left out)
    within that % of it; a mapping checks the scores it names, each within its own %."""
    units = units or {}
    outcomes = []
    for score, limit in limits.items():
        if limit is None:
            continue
        outcomes.append(check_band(score, float(values.get(score, math.nan)), _band(score, limit),
                                   units.get(score, "")))
    if paper_tolerance_pct is None:
        return outcomes
    paper = paper or {}
    if isinstance(paper_tolerance_pct, Mapping):
        tolerances = dict(paper_tolerance_pct)
    else:
        tolerances = {score: paper_tolerance_pct for score, value in paper.items() if not math.isnan(value)}
        if not tolerances:
            who = f" for {strategy!r}" if strategy else ""
            outcomes.append(Outcome("paper", math.nan, "", None, False, math.nan,
                                    f"paper_tolerance_pct: the paper gives no value{who} (pass paper=paper_values("
                                    "scenario, STRATEGY) to hold a run to another strategy's row)"))
            return outcomes
    for score, tolerance_pct in tolerances.items():
        paper_value = float(paper.get(score, math.nan))
        value = float(values.get(score, math.nan))
        if math.isnan(paper_value):
            outcomes.append(check_band(score, value, None, units.get(score, ""),
                                       against="the paper gives no value for this strategy"))
        else:
            outcomes.append(check_band(score, value, Band.around(paper_value, tolerance_pct=tolerance_pct),
                                       units.get(score, ""), against="around the paper's value"))
    return outcomes


def _raise_failed(outcomes: list[Outcome], what: str, extra: list[str] = ()) -> None:
    """One AssertionError: a heading, then one line per failed check (and per ``extra`` problem)."""
    failed = [*extra, *(outcome.why for outcome in outcomes if not outcome.passed)]
    if failed:
        heading = f"{what}: {len(failed)} of {len(outcomes) + len(extra)} checks failed"
        raise AssertionError("\n".join([heading, *(f"  {line}" for line in failed)]))


def _one_result(result: Any) -> Any:
    """A RunResult, or a Report of one run (its result)."""
    results = getattr(result, "results", None)
    if results is not None and not hasattr(result, "scores"):
        if len(results) != 1:
            raise TypeError(f"a report of {len(results)} runs: pass one of its results (report[strategy])")
        return next(iter(results.values()))
    return result


def assert_step(result: Any, *, rise_time_s: Limit | None = None, peak_time_s: Limit | None = None,
                overshoot: Limit | None = None, overshoot_pct: Limit | None = None,
                settling_time_s: Limit | None = None, steady_state_error: Limit | None = None,
                iae: Limit | None = None, paper_tolerance_pct: float | Mapping[str, float] | None = None,
                paper: Mapping[str, float] | None = None) -> None:
    """A speed step's run (a :class:`~harness.results.RunResult`, or a Report of one run) against limits.

    Each keyword is a Band, or a number meaning "at most" (``steady_state_error``: within +- it), in the
    score's unit (s, rad/s, %, rad). ``paper_tolerance_pct``: every score the paper gives for the run's
    strategy (``result.paper``, or ``paper``: e.g. :func:`paper_values` of another strategy's row, for a
    controller of your own) within that % of the paper's value; a mapping ``{score: pct}`` names the
    scores. A run that did not complete fails too. Raises one AssertionError listing every failure.
    """
    result = _one_result(result)
    limits = {"rise_time_s": rise_time_s, "peak_time_s": peak_time_s, "overshoot": overshoot,
              "overshoot_pct": overshoot_pct, "settling_time_s": settling_time_s,
              "steady_state_error": steady_state_error, "iae": iae}
    _assert_result(result, limits, "step", paper_tolerance_pct, paper)


def _assert_result(result: Any, limits: Mapping[str, Limit | None], what: str,
                   paper_tolerance_pct: float | Mapping[str, float] | None,
                   paper: Mapping[str, float] | None) -> None:
    scores = result.scores
    units = {name: getattr(score, "unit", "") for name, score in scores.items()}
    paper = result.paper if paper is None else paper
    outcomes = check_limits(scores, limits, units, paper=paper, paper_tolerance_pct=paper_tolerance_pct,
                            strategy=result.strategy)
    extra = [] if result.complete else [f"the run did not complete: {result.error}"]
    _raise_failed(outcomes, f"{result.strategy}'s {what} ({result.files.get('folder', '')})", extra)


def paper_values(scenario: Any, strategy: str) -> dict[str, float]:
    """The paper's values of ``strategy``'s scores in a scenario (a name, a path or a loaded scenario), in the
    scores' units: ``assert_step(result, paper=paper_values(scenario, "tracking"), paper_tolerance_pct=2)``."""
    from harness.api import load_scenario
    from harness.kinds import kind_of

    scenario = load_scenario(scenario)
    return dict(kind_of(scenario).paper_scores(scenario, strategy))


def step_info(t_s: ArrayLike, y: ArrayLike, *, step_time_s: float, start_value: float, target_value: float,
              reference: ArrayLike | None = None, final_value: float | None = None,
              settings: StepScoreSettings = StepScoreSettings()) -> StepScores:
    """The step scores of raw arrays (:func:`harness.analysis.step.score_step`): a non-zero start and a
    negative step are scored from ``start_value`` in the step's direction. Rise time 10-90 % by default
    (``StepScoreSettings(rise_time_limits=(0.0, 1.0))`` for the paper's 0-100 %)."""
    return score_step(t_s, y, step_time_s=step_time_s, start_value=start_value, target_value=target_value,
                      reference=reference, final_value=final_value, settings=settings)


def assert_step_response(t_s: ArrayLike, y: ArrayLike, *, step_time_s: float, start_value: float,
                         target_value: float, reference: ArrayLike | None = None,
                         final_value: float | None = None, settings: StepScoreSettings = StepScoreSettings(),
                         unit: str = "", rise_time_s: Limit | None = None, peak_time_s: Limit | None = None,
                         overshoot: Limit | None = None, overshoot_pct: Limit | None = None,
                         settling_time_s: Limit | None = None, steady_state_error: Limit | None = None,
                         iae: Limit | None = None) -> StepScores:
    """:func:`step_info` of raw arrays against limits, as :func:`assert_step` (``unit``: the signal's, for
    the messages). Returns the scores when every limit holds."""
    scores = step_info(t_s, y, step_time_s=step_time_s, start_value=start_value, target_value=target_value,
                       reference=reference, final_value=final_value, settings=settings)
    limits = {"rise_time_s": rise_time_s, "peak_time_s": peak_time_s, "overshoot": overshoot,
              "overshoot_pct": overshoot_pct, "settling_time_s": settling_time_s,
              "steady_state_error": steady_state_error, "iae": iae}
    signal_units = {"signal": unit, "signal*s": f"{unit}.s" if unit else "s"}
    units = {name: signal_units.get(kind, kind) for name, kind in STEP_UNITS.items()}
    _raise_failed(check_limits(scores.as_dict(), limits, units), "the step response")
    return scores


def assert_ac(result_or_t_s: Any, y: ArrayLike | None = None, *, reference: ArrayLike | None = None,
              omega_rad_s: float | None = None, harmonics: int = 10,
              amplitude_error_pct: Limit | None = None, phase_error_deg: Limit | None = None,
              thd_pct: Limit | None = None) -> dict[str, float]:
    """AC tracking: a phase-current run (its scores ``amplitude_error_pct``, ``phase_error_deg``,
    ``current_thd_pct``), or raw arrays ``t_s``, ``y`` with ``reference`` (samples) at ``omega_rad_s``, fitted
    with :mod:`harness.analysis.ac` (least-squares phasors of harmonics 1..``harmonics``; pass whole cycles).

    A number means "within +-" for the two errors, "at most" for THD (%). Returns the scores checked.
    """
    limits = {"amplitude_error_pct": amplitude_error_pct, "phase_error_deg": phase_error_deg}
    if y is None:
        result = _one_result(result_or_t_s)
        _assert_result(result, {**limits, "current_thd_pct": thd_pct}, "AC tracking", None, None)
        return {name: float(result.scores[name]) for name in ("amplitude_error_pct", "phase_error_deg",
                                                              "current_thd_pct")}
    if reference is None or omega_rad_s is None:
        raise TypeError("assert_ac on arrays needs reference= (samples) and omega_rad_s=")
    found = tracking(np.asarray(result_or_t_s, dtype=float), np.asarray(y, dtype=float),
                     np.asarray(reference, dtype=float), omega_rad_s, harmonics)
    values = {name: found[name] for name in ("thd_pct", "amplitude_error_pct", "phase_error_deg") if name in found}
    units = {"amplitude_error_pct": "%", "phase_error_deg": "deg", "thd_pct": "%"}
    _raise_failed(check_limits(values, {**limits, "thd_pct": thd_pct}, units), "AC tracking")
    return values
