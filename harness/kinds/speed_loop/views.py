"""The speed loop in rerun: what is logged from its trace, and what is marked once a run ends."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.view.series import Mark, Series

#: What is logged from the speed loop's trace, grouped as the default blueprint stacks them.
VIEWS: dict[str, tuple[Series, ...]] = {
    "speed (rad/s)": (
        Series("reference/speed", "speed_ref_rad_s", "reference", "rad/s"),
        Series("plant/speed", "speed_rad_s", "speed", "rad/s", compare_share=5),
    ),
    "torque (N.m)": (
        Series("controller/torque_command", "torque_command_nm", "command", "N.m", compare_share=2),
        Series("plant/torque_applied", "torque_applied_nm", "applied", "N.m"),
        Series("plant/torque", "torque_nm", "electrical", "N.m"),
        Series("plant/load_torque", "load_torque_nm", "load", "N.m"),
    ),
    "currents (A)": (
        Series("plant/iq_ref", "iq_ref_a", "iq reference", "A"),
        Series("plant/iq", "iq_a", "iq", "A"),
        Series("plant/id", "id_a", "id", "A"),
    ),
    "voltages (V)": (
        Series("plant/vd", "vd_v", "vd", "V"),
        Series("plant/vq", "vq_v", "vq", "V"),
        Series("plant/voltage_limit", "voltage_limit_v", "limit", "V"),
    ),
    "speed PI (N.m)": (
        Series("controller/integrator", "integrator_nm", "integrator", "N.m", compare_share=2),
        Series("controller/unsaturated_output", "unsaturated_output_nm", "unsaturated output", "N.m"),
    ),
    "saturated": (Series("controller/saturated", "saturated", "saturated", ""),),
}

#: Logged once a run ends: the torque limit it ran against, the score markers, the settling band.
MARKS = (
    Mark("plant/torque_limit", "torque limit", "line", "torque (N.m)"),
    Mark("scores/rise", "rise", "points", "speed (rad/s)"),
    Mark("scores/peak", "peak", "points", "speed (rad/s)"),
    Mark("scores/settling", "settling", "points", "speed (rad/s)"),
    Mark("scores/settling_band/upper", "settling band", "thin", "speed (rad/s)"),
    Mark("scores/settling_band/lower", "settling band", "thin", "speed (rad/s)"),
)


def mark_values(scenario, metrics: Mapping[str, Any], t_end_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    values = {"plant/torque_limit": (np.array([0.0, t_end_s]), np.full(2, scenario.controller.torque_limit_nm))}
    scoring = scenario.scoring
    start = scenario.step_start_rad_s
    final = metrics.get("final_value", math.nan)
    markers = {"scores/rise": ("rise_time_s", start + scoring.rise_time_limits[1] * (final - start)),
               "scores/peak": ("peak_time_s", metrics.get("peak_value", math.nan)),
               "scores/settling": ("settling_time_s", final)}
    for path, (key, value) in markers.items():
        instant = metrics.get(key, math.nan)
        if path == "scores/rise" and scoring.rise_time_limits[0] > 0:
            continue  # rise_time_s starts at the lower crossing, whose instant the scores do not give
        if math.isfinite(instant) and math.isfinite(value):
            values[path] = (np.array([scenario.step_time_s + instant]), np.array([value]))
    if math.isfinite(final):
        basis = abs(final if scoring.settling_band_basis == "final_value" else final - start)
        band = scoring.settling_band * basis
        window = np.array([scenario.step_time_s, t_end_s])
        values["scores/settling_band/upper"] = (window, np.full(2, final + band))
        values["scores/settling_band/lower"] = (window, np.full(2, final - band))
    return values
