"""The speed loop's scores (Espina et al. Tables II/III, plus what a bench reports) and its table."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.analysis.step import peak_abs, score_step, time_where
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


def score_trace(scenario, columns: Mapping[str, np.ndarray]) -> dict[str, float]:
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


def table_rows(results: Mapping[str, Mapping[str, Any]], paper: Mapping[str, Any]) -> list[list[str]]:
    """Tables II/III's layout: our value, the paper's in brackets."""
    paper_results = paper.get("results", {})
    return [[label, *(cell(result.get(key), scale, paper_results.get(strategy, {}).get(paper_key))
                      for strategy, result in results.items())]
            for label, key, scale, paper_key in TABLE_ROWS]
