"""The full-FOC loop's scores: the speed loop's (Tables II/III, by import) in ``speed`` mode, the current
step's (Fig. 3: rise, peak, overshoot, settling of iq) in ``current`` mode, the voltage saturation's time in
both, and the bus load a real bus would carry at this loop's rate."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.analysis.step import score_step, time_where
from harness.kinds.speed_loop import scores as speed_scores
from harness.record.timing import classic_frame_bits
from harness.report import cell

CURRENT_KEYS = {
    "current_rise_time_s": "s", "current_peak_time_s": "s", "current_overshoot_a": "A", "current_overshoot_pct": "%",
    "current_settling_time_s": "s", "current_final_value_a": "A",
}
#: What the loop's rate needs of a real classic CAN bus (:func:`bus_load`), in every result.
BUS_KEYS = {"bus_bits_per_s": "bit/s", "bus_load_at_1000_kbit_s_pct": "%", "bus_load_at_500_kbit_s_pct": "%"}
#: Every result has all of these keys (NaN where a score does not apply to the scenario's mode).
METRIC_UNITS = {**speed_scores.METRIC_UNITS, **CURRENT_KEYS, "voltage_saturated_time_s": "s", **BUS_KEYS}

#: Fig. 3's rows (current mode): (label, key, scale to the table's unit).
CURRENT_ROWS = (
    ("t_r iq (ms)", "current_rise_time_s", 1e3),
    ("t_p iq (ms)", "current_peak_time_s", 1e3),
    ("M_p iq (%)", "current_overshoot_pct", 1.0),
    ("t_s iq (ms)", "current_settling_time_s", 1e3),
)

#: The frames a control period carries on the bus (docs/protocol.md, "The full-FOC loop"): FocFeedback,
#: FocTelemetry and VoltageCommand, each a classic frame with 8 data bytes and an 11-bit id.
FRAMES_PER_PERIOD = 3
BITRATES_BIT_S = (1_000_000, 500_000)


def score_trace(scenario, columns: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The run's scores; NaN where undefined (the speed step's in current mode and the other way round)."""
    scores = dict.fromkeys(METRIC_UNITS, math.nan)
    load = bus_load(scenario.control_period_s)
    scores.update(bus_bits_per_s=load["bits_per_s"], bus_load_at_1000_kbit_s_pct=load["load_pct_at_1000_kbit_s"],
                  bus_load_at_500_kbit_s_pct=load["load_pct_at_500_kbit_s"])
    t_s = columns["t_s"]
    in_window = t_s >= scenario.step_time_s
    if in_window.sum() < 2:
        return scores
    if scenario.mode == "speed":
        scores.update(speed_scores.score_trace(scenario, columns))
    else:
        step = score_step(
            t_s, columns["iq_a"], step_time_s=scenario.step_time_s, start_value=scenario.step_start_rad_s,
            target_value=scenario.step_target_rad_s, settings=scenario.scoring,
            final_value=scenario.step_target_rad_s if scenario.final_value_is_target else None,
        )
        scores.update(
            current_rise_time_s=step.rise_time_s, current_peak_time_s=step.peak_time_s,
            current_overshoot_a=step.overshoot, current_overshoot_pct=step.overshoot_pct,
            current_settling_time_s=step.settling_time_s, current_final_value_a=step.final_value,
            voltage_limited_time_s=float(np.nansum(columns["voltage_limited_s"][in_window])),
        )
    scores["voltage_saturated_time_s"] = time_where(t_s[in_window], columns["voltage_saturated"][in_window] == 1)
    return scores


def score_events(scenario, columns: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """The speed loop's events (each reference and load step, ``speed_loop.scores.score_events``) in speed
    mode; none in current mode (its one current step is the scores above)."""
    return speed_scores.score_events(scenario, columns) if scenario.mode == "speed" else []


def bus_load(period_s: float, frames_per_period: int = FRAMES_PER_PERIOD, dlc: int = 8) -> dict[str, float]:
    """What this loop's rate needs on a real classic CAN bus: frames a period x bits a frame (worst-case
    stuffing, :func:`harness.record.timing.classic_frame_bits`) / the period, and that in % of each of
    :data:`BITRATES_BIT_S` (the references and status every 10 ms left out: under 0.2 % of 500 kbit/s)."""
    bits_per_s = frames_per_period * classic_frame_bits(dlc) / period_s
    return {"frames_per_period": frames_per_period, "bits_per_frame": classic_frame_bits(dlc),
            "rate_hz": 1.0 / period_s, "bits_per_s": bits_per_s,
            **{f"load_pct_at_{rate // 1000}_kbit_s": 100.0 * bits_per_s / rate for rate in BITRATES_BIT_S}}


def table_rows(results: Mapping[str, Mapping[str, Any]], paper: Mapping[str, Any]) -> list[list[str]]:
    """Tables II/III's rows where some run has a speed step, Fig. 3's where some has a current step; and the
    time each spent at the converter's voltage limit."""
    rows = []
    if any(math.isfinite(r.get("rise_time_s") or math.nan) for r in results.values()):
        rows += speed_scores.table_rows(results, paper)
    if any(math.isfinite(r.get("current_rise_time_s") or math.nan) for r in results.values()):
        rows += [[label, *(cell(result.get(key), scale, spec=".2f") for result in results.values())]
                 for label, key, scale in CURRENT_ROWS]
    rows.append(["at the voltage limit (ms)",
                 *(cell(result.get("voltage_saturated_time_s"), 1e3) for result in results.values())])
    return rows
