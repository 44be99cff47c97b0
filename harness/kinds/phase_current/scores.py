"""Scores of a phase-current run (Ghoshal & John): AC tracking and what saturation did.

Every run gets the keys of :data:`PHASE_METRIC_UNITS` (NaN where a score does
not apply, or when the controller sent no telemetry), computed on phase a
(the three phases are independent circuits with the same controller, 120
degrees apart):

* the fundamental of the current against the reference's (amplitude error,
  phase error) and the current's THD, over the last whole cycles of the run
  (closed loop);
* the controller's output y (its telemetry, before saturation): its peak,
  its final value, its fundamental and THD (sine stimuli), how often it
  rolled over, how long it was saturated, how long after the scenario's event
  (an error reversal, a reference change) it first came inside its limits
  (``saturation_exit_s``, for a DC error) and when its saturation ended for
  good (``saturation_end_s``, for an AC one, which leaves and re-enters
  saturation every half cycle); and how long y sat at the telemetry frame's
  range, beyond which ``peak_output_v`` is only a lower bound;
* for a stepped-sine stimulus, the frequency response from e to y at each
  tone (:func:`frequency_response`), beside eq (10)'s continuous one and the
  exact response of the realisation (11)-(13).

The fits and the events are :mod:`harness.analysis.ac`'s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.analysis.ac import (TIME_TOLERANCE_S, analysis_window, analysis_window_rows, count_rollovers,
                                 count_rollovers_chunked, discrete_resonance_rad_s, harmonic_phasors, pr_response,
                                 saturation_end_chunked, saturation_end_s, saturation_exit_chunked,
                                 saturation_exit_s, thd, tone_phasors, tracking, window_rows)
from harness.analysis.chunks import CHUNK_ROWS, Column, blocks, where_span
from harness.controllers.current import STRATEGIES, split_strategy
from harness.controllers.current.arithmetic import FixedPoint
from harness.kinds.phase_current.layout import PHASES
from harness.report import cell

PHASE_METRIC_UNITS = {
    "reference_amplitude_a": "A", "current_amplitude_a": "A", "amplitude_error_pct": "%",
    "phase_error_deg": "deg", "current_thd_pct": "%", "peak_current_a": "A",
    "peak_output_v": "V", "final_output_v": "V", "output_fundamental_v": "V", "output_thd_pct": "%",
    "peak_command_v": "V", "saturated_time_s": "s", "saturation_exit_s": "s", "saturation_end_s": "s",
    "rollovers": "-", "first_rollover_s": "s", "voltage_limited_time_s": "s", "telemetry_clipped_time_s": "s",
}
MIN_FIT_SAMPLES = 8        # a tone's dwell with fewer answered samples is not fitted


def frequency_response(scenario, strategy: str, columns: Mapping[str, Column],
                       chunk_rows: int = CHUNK_ROWS) -> list[dict[str, float]]:
    """e -> y at each tone of a stepped-sine stimulus, measured, with eq (10) and (11)-(13) beside it.

    Each tone's dwell is fitted with sines at the tone and at the
    realisation's own resonance w_d: an undamped resonator keeps ringing at
    w_d whatever came before, and the fit separates that ringing exactly.
    A long run's columns (not ndarrays) are scanned ``chunk_rows`` at a time
    for each dwell, whose rows alone are read: the same fits.
    """
    waveform, settings, period_s = scenario.waveform, scenario.controller, scenario.control_period_s
    gains = settings.gains
    w_t = gains.resonant_rad_s * period_s
    if strategy in STRATEGIES and split_strategy(strategy)[1] == "fixed":  # a law of yours is in floats
        w_t = FixedPoint(settings.fixed_point).coefficient(w_t) / (1 << settings.fixed_point.coefficient_fraction_bits)
    w_d = discrete_resonance_rad_s(w_t, period_s)
    t_s, e, y = columns["t_s"], columns["ea_v"], columns["ya_v"]
    long_run = not all(isinstance(column, np.ndarray) for column in (t_s, e, y))
    rows = []
    for i, omega in enumerate(waveform.omegas_rad_s):
        start_s = i * waveform.dwell_s

        def in_dwell(t: np.ndarray) -> np.ndarray:
            return (t >= start_s - TIME_TOLERANCE_S) & (t < start_s + waveform.dwell_s - TIME_TOLERANCE_S)

        if long_run:  # read the dwell's rows only: the same samples, in memory for one dwell
            dwell, window = window_rows(in_dwell, t_s, chunk_rows)
            t_dwell, e_dwell, y_dwell = (np.asarray(column[dwell]) for column in (t_s, e, y))
        else:
            window, t_dwell, e_dwell, y_dwell = in_dwell(t_s), t_s, e, y
        window &= np.isfinite(y_dwell)
        if window.sum() < MIN_FIT_SAMPLES:
            continue
        t = t_dwell[window] - start_s
        tones = [omega] if math.isclose(omega, w_d, rel_tol=1e-6) else [omega, w_d]
        measured = complex(tone_phasors(t, y_dwell[window], tones)[0] / tone_phasors(t, e_dwell[window], [omega])[0])
        continuous = complex(pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s))
        discrete = complex(pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s, period_s, w_t))
        rows.append({
            "omega_rad_s": omega, "gain": abs(measured), "gain_db": 20 * math.log10(abs(measured)),
            "phase_deg": math.degrees(np.angle(measured)), "continuous_gain": abs(continuous),
            "continuous_phase_deg": math.degrees(np.angle(continuous)), "discrete_gain": abs(discrete),
            "discrete_phase_deg": math.degrees(np.angle(discrete)),
        })
    return rows


def _tracking_scores(t_s: np.ndarray, current_a: np.ndarray, reference_a: np.ndarray, omega_rad_s: float,
                     harmonics: int) -> dict[str, float]:
    """Phase a's tracking over the analysis window (Fig. 13): the reference's and the current's fundamental
    amplitudes, the current's THD, and the amplitude and phase errors of its fundamental."""
    found = tracking(t_s, current_a, reference_a, omega_rad_s, harmonics)
    names = {"reference_amplitude": "reference_amplitude_a", "amplitude": "current_amplitude_a",
             "thd_pct": "current_thd_pct"}
    return {names.get(key, key): value for key, value in found.items()}


def score_phase_trace(scenario, strategy: str, columns: Mapping[str, Column],
                      telemetry_limit_v: float = math.inf, chunk_rows: int = CHUNK_ROWS) -> dict[str, object]:
    """The run's scores from its trace; NaN where a score does not apply or the run is too short.

    ``telemetry_limit_v``: the telemetry frame's range (PhaseControllerTelemetry.OutputA). Columns held in
    memory (ndarrays: a run that fits in the trace's ring) are scored whole; others (a long run's, read
    from its spill) a chunk of ``chunk_rows`` at a time (:func:`score_long_phase_trace`).
    """
    if not all(isinstance(column, np.ndarray) for column in columns.values()):
        return score_long_phase_trace(scenario, strategy, columns, telemetry_limit_v, chunk_rows)
    scores: dict[str, object] = dict.fromkeys(PHASE_METRIC_UNITS, math.nan)
    t_s = columns["t_s"]
    if len(t_s) < 2:
        return scores
    period_s = scenario.control_period_s
    if not scenario.open_loop:
        scores.update(voltage_limited_time_s=float(np.sum(columns["voltage_limited_a"] == 1) * period_s),
                      peak_current_a=float(np.max(np.abs(columns["ia_a"]))))
    commands = np.concatenate([columns[f"v{p}_command_v"] for p in PHASES])
    if np.isfinite(commands).any():
        scores["peak_command_v"] = float(np.nanmax(np.abs(commands)))
    waveform = scenario.waveform
    window = None
    if waveform.shape == "sine":
        window = analysis_window(t_s, waveform.omega_rad_s, scenario.scoring.window_cycles,
                                 scenario.scoring.analysis_end_s)
    harmonics = 0
    if window is not None:
        nyquist_harmonic = int(math.pi / (waveform.omega_rad_s * period_s)) - 1
        harmonics = max(2, min(scenario.scoring.harmonics, nyquist_harmonic))
    if window is not None and not scenario.open_loop:
        scores.update(_tracking_scores(t_s[window], columns["ia_a"][window], columns["ia_ref_a"][window],
                                       waveform.omega_rad_s, harmonics))
    y, saturated = columns["ya_v"], columns["saturated_a"]
    answered = np.isfinite(y)
    if not answered.any():  # a controller without telemetry: nothing to say about its output
        return scores
    outputs = np.concatenate([columns[f"y{p}_v"] for p in PHASES])
    outputs = np.abs(outputs[np.isfinite(outputs)])
    fmt = scenario.controller.fixed_point
    rollovers, first = count_rollovers(y[answered], (1 << fmt.word_bits) * fmt.lsb_v)
    scores.update(
        peak_output_v=float(np.max(outputs)),
        final_output_v=float(y[answered][-1]),
        saturated_time_s=float(np.sum(saturated == 1) * period_s),
        rollovers=rollovers,
        first_rollover_s=float(t_s[answered][first]) if first is not None else math.nan,
        telemetry_clipped_time_s=float(np.sum(np.abs(y[answered]) >= telemetry_limit_v) * period_s),
    )
    event_s = scenario.scoring.event_time_s
    if event_s is not None:
        scores.update(saturation_exit_s=saturation_exit_s(t_s, saturated, event_s),
                      saturation_end_s=saturation_end_s(t_s, saturated, period_s, event_s))
    if waveform.shape == "stepped_sine":
        scores["frequency_response"] = frequency_response(scenario, strategy, columns)
    elif window is not None and answered[window].all():
        output = harmonic_phasors(t_s[window], y[window], waveform.omega_rad_s, harmonics)
        scores.update(output_fundamental_v=float(abs(output[0])), output_thd_pct=100 * thd(output))
    return scores


def score_long_phase_trace(scenario, strategy: str, columns: Mapping[str, Column],
                           telemetry_limit_v: float = math.inf, chunk_rows: int = CHUNK_ROWS) -> dict[str, object]:
    """:func:`score_phase_trace` a chunk of ``chunk_rows`` at a time, to the last bit: its scores are counts,
    extrema, events and fits; a fit reads its window's rows only.

    Memory bound, whatever the run's length: at most 8 arrays of ``chunk_rows`` float64 at a time (4 MB at
    the default 65,536 rows; 3 MB measured), and a fit's window: W rows times (2 H + 1) basis columns of
    float64, for the last ``window_cycles`` cycles with H harmonics, or a stepped sine's dwell with 2
    tones; the scenario sets W, not the run's length (5 cycles of 314 rad/s at 10 kHz: 1,000 rows).
    """
    scores: dict[str, object] = dict.fromkeys(PHASE_METRIC_UNITS, math.nan)
    t_s = columns["t_s"]
    if len(t_s) < 2:
        return scores
    rows = chunk_rows
    period_s = scenario.control_period_s

    def count(name: str, predicate) -> int:
        return sum(int(np.count_nonzero(predicate(block))) for _, (block,) in blocks(columns[name], rows=rows))

    def largest(names: list[str], keep) -> float | None:
        """The largest of abs(samples) that ``keep`` keeps in the columns (np.max's NaN if it keeps one)."""
        peaks = [np.max(np.abs(block[keep(block)]))
                 for name in names for _, (block,) in blocks(columns[name], rows=rows) if keep(block).any()]
        return float(np.max(peaks)) if peaks else None

    if not scenario.open_loop:
        scores.update(voltage_limited_time_s=float(count("voltage_limited_a", lambda flags: flags == 1) * period_s),
                      peak_current_a=largest(["ia_a"], lambda values: np.ones(values.shape, dtype=bool)))
    commands = [f"v{p}_command_v" for p in PHASES]
    if any(count(name, np.isfinite) for name in commands):
        scores["peak_command_v"] = largest(commands, lambda values: ~np.isnan(values))
    waveform = scenario.waveform
    window = None
    if waveform.shape == "sine":
        window = analysis_window_rows(t_s, waveform.omega_rad_s, scenario.scoring.window_cycles,
                                      scenario.scoring.analysis_end_s, rows)
    harmonics = 0
    if window is not None:
        nyquist_harmonic = int(math.pi / (waveform.omega_rad_s * period_s)) - 1
        harmonics = max(2, min(scenario.scoring.harmonics, nyquist_harmonic))

    def in_window(name: str) -> np.ndarray:
        rows_slice, mask = window
        return np.asarray(columns[name][rows_slice])[mask]

    if window is not None and not scenario.open_loop:
        scores.update(_tracking_scores(in_window("t_s"), in_window("ia_a"), in_window("ia_ref_a"),
                                       waveform.omega_rad_s, harmonics))
    y, saturated = columns["ya_v"], columns["saturated_a"]
    answered = where_span(np.isfinite, y, rows=rows)
    if answered is None:  # a controller without telemetry: nothing to say about its output
        return scores
    fmt = scenario.controller.fixed_point
    rollovers, first = count_rollovers_chunked(y, (1 << fmt.word_bits) * fmt.lsb_v, rows)
    last_answered = answered[1] - 1
    scores.update(
        peak_output_v=largest([f"y{p}_v" for p in PHASES], np.isfinite),
        final_output_v=float(y[last_answered:last_answered + 1][0]),
        saturated_time_s=float(count("saturated_a", lambda flags: flags == 1) * period_s),
        rollovers=rollovers,
        first_rollover_s=float(t_s[first:first + 1][0]) if first is not None else math.nan,
        telemetry_clipped_time_s=float(
            count("ya_v", lambda values: np.isfinite(values) & (np.abs(values) >= telemetry_limit_v)) * period_s),
    )
    event_s = scenario.scoring.event_time_s
    if event_s is not None:
        scores.update(saturation_exit_s=saturation_exit_chunked(t_s, saturated, event_s, rows),
                      saturation_end_s=saturation_end_chunked(t_s, saturated, period_s, event_s, rows))
    if waveform.shape == "stepped_sine":
        scores["frequency_response"] = frequency_response(scenario, strategy, columns, rows)
    elif window is not None:
        y_window = in_window("ya_v")
        if np.isfinite(y_window).all():
            output = harmonic_phasors(in_window("t_s"), y_window, waveform.omega_rad_s, harmonics)
            scores.update(output_fundamental_v=float(abs(output[0])), output_thd_pct=100 * thd(output))
    return scores


#: The rows of a phase-current comparison: (label, report key, scale, format).
TABLE_ROWS = (
    ("peak y (V)", "peak_output_v", 1.0, ".3f"),
    ("final y (V)", "final_output_v", 1.0, ".3f"),
    ("rollovers", "rollovers", 1.0, ".0f"),
    ("1st rollover (ms)", "first_rollover_s", 1e3, ".1f"),
    ("saturated (ms)", "saturated_time_s", 1e3, ".1f"),
    ("sat. exit (ms)", "saturation_exit_s", 1e3, ".1f"),
    ("sat. end (ms)", "saturation_end_s", 1e3, ".1f"),
    ("y fundamental (V)", "output_fundamental_v", 1.0, ".3f"),
    ("y THD (%)", "output_thd_pct", 1.0, ".2f"),
    ("i amplitude (A)", "current_amplitude_a", 1.0, ".3f"),
    ("amplitude err (%)", "amplitude_error_pct", 1.0, ".2f"),
    ("phase err (deg)", "phase_error_deg", 1.0, ".2f"),
    ("i THD (%)", "current_thd_pct", 1.0, ".2f"),
)


def table_rows(results: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """The rows of TABLE_ROWS that any strategy has a value for."""
    return [[label, *(_cell(result, key, scale, spec) for result in results.values())]
            for label, key, scale, spec in TABLE_ROWS
            if any(result.get(key) is not None for result in results.values())]


def _cell(result: Mapping[str, Any], key: str, scale: float, spec: str) -> str:
    """A phase-current score; a peak the telemetry frame clipped is only a lower bound (">=")."""
    shown = cell(result.get(key), scale, None, spec)
    clipped = key == "peak_output_v" and (result.get("telemetry_clipped_time_s") or 0) > 0
    return f">={shown}" if clipped else shown


def frequency_response_lines(rows: list[Mapping[str, float]]) -> list[str]:
    """report.md's table of a stepped-sine run's frequency response."""
    lines = ["", "| w (rad/s) | gain | phase (deg) | eq (10) gain | eq (10) phase | (11)-(13) gain | (11)-(13) phase |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['omega_rad_s']:g} | {r['gain']:.4g} | {r['phase_deg']:.2f} | {r['continuous_gain']:.4g} | "
                     f"{r['continuous_phase_deg']:.2f} | {r['discrete_gain']:.4g} | {r['discrete_phase_deg']:.2f} |")
    return lines + [""]
