"""The speed loop in rerun: what is logged from its trace, what is marked once a run ends (the scored step's
instants, and in a scenario of several events each event's), the ``/events`` lines of its events, and the
compare's zoom on the step response (Espina et al., Fig. 13)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.view.series import Mark, Series, Zoom

#: What is logged from the speed loop's trace, grouped as the default blueprint stacks them.
#: (In a compare the speed, the torque command and the integrator are shown, the rest at hand.)
VIEWS: dict[str, tuple[Series, ...]] = {
    "speed (rad/s)": (
        Series("reference/speed", "speed_ref_rad_s", "reference", "rad/s", in_compare=False, common=True,
               drawn_on="plant/speed"),
        Series("plant/speed", "speed_rad_s", "speed", "rad/s", compare_share=5),
    ),
    "torque (N.m)": (
        Series("controller/torque_command", "torque_command_nm", "command", "N.m", compare_share=3),
        Series("plant/torque_applied", "torque_applied_nm", "applied", "N.m", compare_shown=False),
        Series("plant/torque", "torque_nm", "electrical", "N.m", compare_shown=False),
        Series("plant/load_torque", "load_torque_nm", "load", "N.m", compare_shown=False),
    ),
    "currents (A)": (
        Series("plant/iq_ref", "iq_ref_a", "iq reference", "A", compare_shown=False),
        Series("plant/iq", "iq_a", "iq", "A", compare_shown=False),
        Series("plant/id", "id_a", "id", "A", compare_shown=False),
    ),
    "voltages (V)": (
        Series("plant/vd", "vd_v", "vd", "V", compare_shown=False),
        Series("plant/vq", "vq_v", "vq", "V", compare_shown=False),
        Series("plant/voltage_limit", "voltage_limit_v", "limit", "V", compare_shown=False),
    ),
    "speed PI (N.m)": (
        Series("controller/integrator", "integrator_nm", "integrator", "N.m", compare_share=3),
        Series("controller/unsaturated_output", "unsaturated_output_nm", "unsaturated output", "N.m",
               compare_shown=False),
    ),
    "saturated": (Series("controller/saturated", "saturated", "saturated", "", compare_shown=False),),
}

#: Logged once a run ends: the torque limit it ran against, the score markers, the settling band.
MARKS = (
    Mark("plant/torque_limit", "torque limit", "line", "torque (N.m)", drawn_on="controller/torque_command",
         common=True),
    Mark("scores/rise", "rise", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("scores/peak", "peak", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("scores/settling", "settling", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("scores/settling_band/upper", "settling band", "thin", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("scores/settling_band/lower", "settling band", "thin", "speed (rad/s)", drawn_on="plant/speed"),
)
#: A multi-event scenario's marks besides: each reference step's rise, peak and settling instants, each load
#: step's dip and recovery instants (``scores.score_events``).
EVENT_MARKS = (
    Mark("events/rise", "event rise", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("events/peak", "event peak", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("events/settling", "event settling", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("events/dip", "load dip", "points", "speed (rad/s)", drawn_on="plant/speed"),
    Mark("events/recovery", "load recovery", "points", "speed (rad/s)", drawn_on="plant/speed"),
)
ZOOMED = "plant/speed"
ZOOM_MARGIN = 0.1     # of the slowest settling time, before the earliest rise and after that settling
ZOOM_HEADROOM = 1.25  # times the largest excursion from the final value (a peak, or the settling band)
GUESSED_SETTLING = 0.25  # of the run after the step, when the paper gives no settling time
GUESSED_EXCURSION = 0.05  # of the step, when the paper gives no overshoot


def _band(scenario, final: float) -> float:
    """The settling band's half-width around ``final`` (the scenario's [scoring])."""
    scoring = scenario.scoring
    basis = abs(final if scoring.settling_band_basis == "final_value" else final - scenario.step_start_rad_s)
    return scoring.settling_band * basis


def zoom(scenario, results: Mapping[str, Mapping[str, Any]] | None) -> Zoom:
    """Fig. 13's zoom of the step response: from a little before the earliest rise (the step itself where the
    rise is counted from a lower crossing, whose instant the scores do not give) to a little after the slowest
    settling, the speed from the lowest to the highest final value, widened by the largest excursion of the
    strategies that settle (their peak, or their settling band). One that never settles (no anti-windup)
    is still drawn but does not set the scale. Before the scores (``results`` None), or when no strategy
    settles: the paper's rise and settling times and overshoots (its Table II or III), else a share of the
    run. Both the rerun compare view and report.html zoom so."""
    settled = [m for m in (results or {}).values()
               if math.isfinite(m.get("settling_time_s", math.nan)) and math.isfinite(m.get("final_value", math.nan))]
    if settled:
        slowest_s = max(m["settling_time_s"] for m in settled)
        rises_s = [m.get("rise_time_s", math.nan) for m in settled]
        finals = [m["final_value"] for m in settled]
        excursions = [max(abs(m.get("peak_value", math.nan) - m["final_value"]) if math.isfinite(
            m.get("peak_value", math.nan)) else 0.0, _band(scenario, m["final_value"])) for m in settled]
    else:
        paper = scenario.paper_results.values()
        settling_s = [r["settling_time_ms"] * 1e-3 for r in paper if "settling_time_ms" in r]
        overshoot = [r["overshoot_rad_s"] for r in paper if "overshoot_rad_s" in r]
        step = scenario.step_target_rad_s - scenario.step_start_rad_s
        slowest_s = max(settling_s) if settling_s else GUESSED_SETTLING * (scenario.duration_s - scenario.step_time_s)
        rises_s = [r["rise_time_ms"] * 1e-3 for r in paper if "rise_time_ms" in r]
        finals = [scenario.step_target_rad_s]
        excursions = [max(overshoot) if overshoot else GUESSED_EXCURSION * abs(step),
                      _band(scenario, scenario.step_target_rad_s)]
    excursion = ZOOM_HEADROOM * max(excursions)
    finite_rises_s = [t for t in rises_s if math.isfinite(t)]
    earliest_s = min(finite_rises_s) if finite_rises_s and scenario.scoring.rise_time_limits[0] == 0 else 0.0
    start_s = scenario.step_time_s + earliest_s - ZOOM_MARGIN * slowest_s
    end_s = min(scenario.step_time_s + (1 + ZOOM_MARGIN) * slowest_s, scenario.duration_s)
    return Zoom(ZOOMED, (start_s, end_s), (min(finals) - excursion, max(finals) + excursion))


def marks(scenario) -> tuple[Mark, ...]:
    """:data:`MARKS`, and :data:`EVENT_MARKS` in a scenario of several events."""
    return MARKS + (EVENT_MARKS if len(scenario.events) > 1 else ())


def _finite(*values: Any) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def event_marks(scenario, events: list[Mapping[str, Any]]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:data:`EVENT_MARKS`' (instants in s, speeds) from the events' scores (``metrics["events"]``)."""
    points: dict[str, list[tuple[float, float]]] = {mark.path: [] for mark in EVENT_MARKS}
    lo, hi = scenario.scoring.rise_time_limits
    for event in events:
        t0 = event["time_s"]
        if event["kind"] == "reference":
            start, final = event["start_value"], event["final_value"]
            candidates = {"events/peak": (event["peak_time_s"], event["peak_value"]),
                          "events/settling": (event["settling_time_s"], final)}
            if lo == 0 and _finite(start, final):  # else t_r starts at a crossing whose instant is not kept
                candidates["events/rise"] = (event["rise_time_s"], start + hi * (final - start))
        else:
            reference, dip_speed = event["reference_to_rad_s"], event["dip_speed_rad_s"]
            side = math.copysign(event["recovery_band_rad_s"], dip_speed - reference) if _finite(
                event["recovery_band_rad_s"], dip_speed) else math.nan
            candidates = {"events/dip": (event["dip_time_s"], dip_speed),
                          "events/recovery": (event["recovery_time_s"], reference + side)}
        for path, (after_s, value) in candidates.items():
            if _finite(after_s, value):
                points[path].append((t0 + after_s, value))
    return {path: (np.array([p[0] for p in found]), np.array([p[1] for p in found]))
            for path, found in points.items() if found}


def event_log(scenario, strategy: str, metrics: Mapping[str, Any]) -> list[tuple[float, str, str]]:
    """A line a scored event of a multi-event scenario, at the event's instant: its scores; WARN for a step
    that never settled or a load that never recovered within its window."""
    events = metrics.get("events") or []
    if len(events) < 2:
        return []
    lines = []
    for event in events:
        def ms(key: str) -> str:
            value = event.get(key)
            return f"{value * 1e3:.1f} ms" if _finite(value) else "-"

        def rad(key: str) -> str:
            value = event.get(key)
            return f"{value:.2f}" if _finite(value) else "-"

        if event["kind"] == "reference":
            settled = _finite(event.get("settling_time_s"))
            text = (f"t_r {ms('rise_time_s')}, t_p {ms('peak_time_s')}, M_p {rad('overshoot')} rad/s, "
                    + (f"t_s {ms('settling_time_s')}" if settled else "never settled in its window"))
        else:
            settled = _finite(event.get("recovery_time_s"))
            text = (f"dip {rad('dip_rad_s')} rad/s at {ms('dip_time_s')}, "
                    + (f"back within +-{event['recovery_band_rad_s']:g} rad/s in {ms('recovery_time_s')}" if settled
                       else "never back within its recovery band in its window"))
        lines.append((event["time_s"], "INFO" if settled else "WARN",
                      f"{strategy}: {event['label']}: {text}, IAE "
                      + (f"{event['iae']:.4g} rad" if _finite(event.get("iae")) else "-")))
    return lines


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
        band = _band(scenario, final)
        step_end_s = t_end_s if scenario.step_end_tick is None else min(
            t_end_s, scenario.step_end_tick * scenario.control_period_s)
        window = np.array([scenario.step_time_s, step_end_s])
        values["scores/settling_band/upper"] = (window, np.full(2, final + band))
        values["scores/settling_band/lower"] = (window, np.full(2, final - band))
    if len(scenario.events) > 1:
        values.update(event_marks(scenario, [_nan_for_none(event) for event in metrics.get("events") or []]))
    return values


def _nan_for_none(event: Mapping[str, Any]) -> dict[str, Any]:
    """An event's scores as scored (NaN) or as report.json has them (null)."""
    return {key: math.nan if value is None else value for key, value in event.items()}
