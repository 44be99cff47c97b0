"""The speed loop's scores (Espina et al. Tables II/III, plus what a bench reports), its table, and the
scores of each event of a multi-event scenario (its reference and load steps) and their tables.

The scored step (``[scoring] step_time_s``) is scored from its instant up to the next event (the end of
the run when it is the last, as a single step's always is). Each event (``scenario.SpeedEvent``) is scored
over its own window, from its first tick up to the next event's:

* a reference step as the scored step is (:data:`REFERENCE_EVENT_UNITS`: t_r, t_p, M_p, t_s, IAE), from
  the level before it to its own, its final value the step's target (or its window's last sample, as
  ``[scoring] final_value`` says);
* a load step by its speed dip, the largest deviation abs(reference - speed) in its window (rad/s; a load
  removed makes the speed rise above the reference: a "dip" upwards), the instant of it, its recovery time
  (from the load step to the last entry, for good, into the recovery band: abs(reference - speed) <=
  ``[scoring] recovery_band_rad_s``, by default the settling band of the held reference, ``settling_band``
  x abs(reference), 0.5 rad/s at 100 rad/s; undefined if the speed is outside it at the window's end),
  and its IAE over the window (:data:`LOAD_EVENT_UNITS`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.analysis.chunks import (CHUNK_ROWS, Column, ColumnWindow, blocks, finite_peak, median_period_s,
                                     where_span)
from harness.analysis.step import (score_disturbance, score_disturbance_chunked, score_step, score_step_chunked,
                                   time_where, time_where_chunked)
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


#: A reference step event's scores (``score_events``), and their units: the scored step's.
REFERENCE_EVENT_UNITS = {key: METRIC_UNITS[key] for key in (
    "rise_time_s", "peak_time_s", "peak_value", "overshoot", "overshoot_pct", "settling_time_s",
    "steady_state_error", "iae", "final_value", "start_value")}
#: A load step event's scores, and their units.
LOAD_EVENT_UNITS = {"dip_rad_s": "rad/s", "dip_time_s": "s", "dip_speed_rad_s": "rad/s", "recovery_time_s": "s",
                    "recovery_band_rad_s": "rad/s", "iae": "rad"}
#: The rows of an event's table: (label, key, scale to the label's unit, format), by the event's kind.
EVENT_ROWS = {
    "reference": (("t_r (ms)", "rise_time_s", 1e3, ".1f"), ("t_p (ms)", "peak_time_s", 1e3, ".1f"),
                  ("M_p (rad/s)", "overshoot", 1.0, ".2f"), ("t_s (ms)", "settling_time_s", 1e3, ".1f"),
                  ("IAE (rad)", "iae", 1.0, ".4f")),
    "load": (("dip (rad/s)", "dip_rad_s", 1.0, ".3f"), ("dip at (ms)", "dip_time_s", 1e3, ".1f"),
             ("recovery (ms)", "recovery_time_s", 1e3, ".1f"), ("IAE (rad)", "iae", 1.0, ".4f")),
}


def _window(columns: Mapping[str, Column], stop: int | None, names: tuple[str, ...]) -> dict[str, Column]:
    """``names`` of ``columns`` up to row ``stop`` (all of them if None): an ndarray's view, a long column's
    :class:`ColumnWindow`."""
    if stop is None:
        return {name: columns[name] for name in names}
    return {name: columns[name][:stop] if isinstance(columns[name], np.ndarray)
            else ColumnWindow(columns[name], 0, stop) for name in names}


STEP_COLUMNS = ("t_s", "speed_rad_s", "speed_ref_rad_s")


def score_trace(scenario, columns: Mapping[str, Column], chunk_rows: int = CHUNK_ROWS) -> dict[str, float]:
    """The run's scores from its trace (Tables II/III plus what a bench reports); NaN where undefined.

    The step scores are the scored step's, up to the next event (``scenario.step_end_tick``; the end of the
    run when it is the last); the torque, voltage and saturation scores the run's from the step on.
    Columns held in memory (ndarrays: a run that fits in the trace's ring) are scored whole; others (a
    long run's, read from its spill) a chunk of ``chunk_rows`` at a time (:func:`score_long_trace`).
    The events' own scores are :func:`score_events`'.
    """
    if not all(isinstance(column, np.ndarray) for column in columns.values()):
        return score_long_trace(scenario, columns, chunk_rows)
    scores = dict.fromkeys(METRIC_UNITS, math.nan)
    t_s = columns["t_s"]
    in_window = t_s >= scenario.step_time_s
    step = _window(columns, scenario.step_end_tick, STEP_COLUMNS)
    if np.count_nonzero(step["t_s"] >= scenario.step_time_s) < 2:
        return scores
    scores.update(score_step(
        step["t_s"], step["speed_rad_s"], step_time_s=scenario.step_time_s, start_value=scenario.step_start_rad_s,
        target_value=scenario.step_target_rad_s, reference=step["speed_ref_rad_s"], settings=scenario.scoring,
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
    step = _window(columns, scenario.step_end_tick, STEP_COLUMNS)
    in_step = (in_window if scenario.step_end_tick is None
               else where_span(lambda t: t >= scenario.step_time_s, step["t_s"], rows=rows))
    if in_step is None or in_step[2] < 2:
        return scores
    scores.update(score_step_chunked(
        step["t_s"], step["speed_rad_s"], step_time_s=scenario.step_time_s, start_value=scenario.step_start_rad_s,
        target_value=scenario.step_target_rad_s, reference=step["speed_ref_rad_s"], settings=scenario.scoring,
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


def score_events(scenario, columns: Mapping[str, Column], chunk_rows: int = CHUNK_ROWS) -> list[dict[str, Any]]:
    """Every event's scores (the module's docstring), in the scenario's order: each a dict of its
    ``index``, ``kind``, ``label``, ``time_s``, ``end_s``, its levels, and its scores (NaN where undefined;
    all NaN for an event the run did not reach two ticks into). Whole columns are scored whole, others a
    chunk of ``chunk_rows`` at a time, as :func:`score_trace` does (the same scores, but the IAE's sum,
    which may differ by rounding: ``harness.analysis.chunks.chunked_sum_bound``)."""
    whole = all(isinstance(column, np.ndarray) for column in columns.values())
    length = len(columns["t_s"])
    found = []
    for event in scenario.events:
        units = REFERENCE_EVENT_UNITS if event.kind == "reference" else LOAD_EVENT_UNITS
        scores: dict[str, float] = dict.fromkeys(units, math.nan)
        start, stop = min(event.tick, length), min(event.end_tick, length)
        window = {name: columns[name][start:stop] if whole else ColumnWindow(columns[name], start, stop)
                  for name in STEP_COLUMNS}
        t_s = window["t_s"]
        reached = (np.count_nonzero(t_s >= event.time_s) if whole
                   else (where_span(lambda t: t >= event.time_s, t_s, rows=chunk_rows) or (0, 0, 0))[2])
        if reached >= 2 and event.kind == "reference":
            step = score_step if whole else score_step_chunked
            scores.update(step(
                t_s, window["speed_rad_s"], step_time_s=event.time_s, start_value=event.reference_from,
                target_value=event.reference_to, reference=window["speed_ref_rad_s"], settings=scenario.scoring,
                final_value=event.reference_to if scenario.final_value_is_target else None,
                **({} if whole else {"rows": chunk_rows})).as_dict())
        elif reached >= 2:
            disturbance = score_disturbance if whole else score_disturbance_chunked
            result = disturbance(t_s, window["speed_rad_s"], window["speed_ref_rad_s"], event_time_s=event.time_s,
                                 band=scenario.recovery_band(event), **({} if whole else {"rows": chunk_rows}))
            scores.update(dip_rad_s=result.dip, dip_time_s=result.dip_time_s, dip_speed_rad_s=result.dip_value,
                          recovery_time_s=result.recovery_time_s, recovery_band_rad_s=result.band, iae=result.iae)
        elif event.kind == "load":
            scores["recovery_band_rad_s"] = scenario.recovery_band(event)
        found.append({"index": event.index, "kind": event.kind, "label": event.label, "time_s": event.time_s,
                      "end_s": event.end_s, "reference_from_rad_s": event.reference_from,
                      "reference_to_rad_s": event.reference_to, "load_from_nm": event.load_from_nm,
                      "load_to_nm": event.load_to_nm, **scores})
    return found


def event_tables(results: Mapping[str, Mapping[str, Any]]) -> list[tuple[str, list[list[str]]]]:
    """A table per event of a multi-event scenario (none for a single step, whose table is Tables II/III's):
    its title (the event and its window), then a row per score (:data:`EVENT_ROWS`), a column per strategy."""
    events = {name: result.get("events") or [] for name, result in results.items()}
    count = max((len(found) for found in events.values()), default=0)
    if count < 2:
        return []
    tables = []
    for i in range(count):
        first = next(found[i] for found in events.values() if len(found) > i)
        title = f"{first['label']} (window {first['time_s'] * 1e3:g} to {first['end_s'] * 1e3:g} ms)"
        if first["kind"] == "load" and first.get("recovery_band_rad_s") is not None:
            title += f", recovery band +-{first['recovery_band_rad_s']:g} rad/s"
        rows = [[label, *(cell(found[i].get(key) if len(found) > i else None, scale, spec=spec)
                          for found in events.values())] for label, key, scale, spec in EVENT_ROWS[first["kind"]]]
        tables.append((title, rows))
    return tables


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
