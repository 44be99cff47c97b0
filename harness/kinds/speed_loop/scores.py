"""The speed loop's scores (Espina et al. Tables II/III, plus what a bench reports) and its table."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.analysis.chunks import CHUNK_ROWS, Column, blocks, finite_peak, median_period_s, where_span
from harness.analysis.step import score_step, score_step_chunked, time_where, time_where_chunked
from harness.report import cell

#: Every strategy's result has all of these keys (null when a score cannot be had), and their units.
METRIC_UNITS = {
    "rise_time_s": "s", "peak_time_s": "s", "peak_value": "rad/s", "overshoot": "rad/s", "overshoot_pct": "%",
    "settling_time_s": "s", "steady_state_error": "rad/s", "iae": "rad", "final_value": "rad/s",
    "start_value": "rad/s", "peak_torque_nm": "N.m", "torque_limited_time_s": "s",
    "voltage_limited_time_s": "s", "saturated_time_s": "s", "peak_integrator_nm": "N.m",
}

#: The rows of Espina et al. Tables II/III: (label, report key, scale to the paper's unit, paper key).
TABLE_ROWS = (
    ("t_r (ms)", "rise_time_s", 1e3, "rise_time_ms"),
    ("t_p (ms)", "peak_time_s", 1e3, "peak_time_ms"),
    ("M_p (rad/s)", "overshoot", 1.0, "overshoot_rad_s"),
    ("t_s (ms)", "settling_time_s", 1e3, "settling_time_ms"),
)


def score_trace(scenario, columns: Mapping[str, Column], chunk_rows: int = CHUNK_ROWS) -> dict[str, float]:
    """The run's scores from its trace (Tables II/III plus what a bench reports); NaN where undefined.

    Columns held in memory (ndarrays: a run that fits in the trace's ring) are scored whole; others (a
    long run's, read from its spill) a chunk of ``chunk_rows`` at a time (:func:`score_long_trace`).
    """
    if not all(isinstance(column, np.ndarray) for column in columns.values()):
        return score_long_trace(scenario, columns, chunk_rows)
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

    saturated = columns["saturated"][in_window]
    scores.update(
        peak_torque_nm=finite_peak(columns["torque_nm"], magnitude=True),
        torque_limited_time_s=time_where(t_s[in_window], columns["torque_limited"][in_window] == 1),
        voltage_limited_time_s=float(np.nansum(columns["voltage_limited_s"][in_window])),
        saturated_time_s=math.nan if np.isnan(saturated).all() else time_where(t_s[in_window], saturated == 1),
        peak_integrator_nm=finite_peak(columns["integrator_nm"], magnitude=True),
    )
    return scores


def score_long_trace(scenario, columns: Mapping[str, Column], chunk_rows: int = CHUNK_ROWS) -> dict[str, float]:
    """:func:`score_trace` a chunk of ``chunk_rows`` at a time (``harness.analysis.step``'s chunked scores).

    Memory bound, whatever the run's length: at most 16 arrays of ``chunk_rows`` float64 at a time (the
    blocks of up to 3 columns and their temporaries; a median's 64-bit keys and 65,536-bin histogram),
    8 MB at the default 65,536 rows. Measured (``benchmarks/memory.py --scoring-only``): 5 MB over the
    process's 61 MB for 600 s at 10 kHz (6,000,001 ticks), against 561 MB for the whole columns.

    Every score is the whole-column one to the last bit, but the sums (``iae``, the ``*_time_s``), which
    are added a chunk at a time and differ from numpy's sum of the whole column by rounding only
    (``harness.analysis.chunks.chunked_sum_bound``); up to ``chunk_rows`` ticks they are the same sums.
    """
    rows = chunk_rows
    scores = dict.fromkeys(METRIC_UNITS, math.nan)
    t_s = columns["t_s"]
    in_window = where_span(lambda t: t >= scenario.step_time_s, t_s, rows=rows)
    if in_window is None or in_window[2] < 2:
        return scores
    first = in_window[0]
    scores.update(score_step_chunked(
        t_s, columns["speed_rad_s"], step_time_s=scenario.step_time_s, start_value=scenario.step_start_rad_s,
        target_value=scenario.step_target_rad_s, reference=columns["speed_ref_rad_s"], settings=scenario.scoring,
        final_value=scenario.step_target_rad_s if scenario.final_value_is_target else None, rows=rows,
    ).as_dict())
    hold_last_s = median_period_s(t_s, first, rows)

    def time_at_one(name: str) -> float:
        return time_where_chunked(t_s, columns[name], lambda flags: flags == 1, start=first,
                                  hold_last_s=hold_last_s, rows=rows)

    voltage_limited = [np.nansum(block) for _, (block,) in blocks(columns["voltage_limited_s"], start=first, rows=rows)]
    never_saturated = where_span(lambda flags: ~np.isnan(flags), columns["saturated"], start=first, rows=rows) is None
    scores.update(
        peak_torque_nm=finite_peak(columns["torque_nm"], magnitude=True, rows=rows),
        torque_limited_time_s=time_at_one("torque_limited"),
        voltage_limited_time_s=math.fsum(voltage_limited) if len(voltage_limited) > 1 else float(voltage_limited[0]),
        saturated_time_s=math.nan if never_saturated else time_at_one("saturated"),
        peak_integrator_nm=finite_peak(columns["integrator_nm"], magnitude=True, rows=rows),
    )
    return scores


def paper_scores(paper_results: Mapping[str, Mapping[str, float]], strategy: str) -> dict[str, float]:
    """Tables II/III's values of ``strategy`` (the scenario's ``[paper.results]``) in the scores' units."""
    given = paper_results.get(strategy, {})
    return {key: given[paper_key] / scale for _, key, scale, paper_key in TABLE_ROWS if paper_key in given}


def table_rows(results: Mapping[str, Mapping[str, Any]], paper: Mapping[str, Any]) -> list[list[str]]:
    """Tables II/III's layout: our value, the paper's in brackets."""
    paper_results = paper.get("results", {})
    return [[label, *(cell(result.get(key), scale, paper_results.get(strategy, {}).get(paper_key))
                      for strategy, result in results.items())]
            for label, key, scale, paper_key in TABLE_ROWS]
