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

Fundamentals and harmonics are least-squares fits of sines at known
frequencies (:func:`tone_phasors`): no FFT leakage for windows that are not a
whole number of samples a cycle (314 rad/s is 200.1 samples at 10 kHz).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from harness.current_control import split_strategy
from harness.current_control.arithmetic import FixedPoint
from harness.recorder import PHASES

PHASE_METRIC_UNITS = {
    "reference_amplitude_a": "A", "current_amplitude_a": "A", "amplitude_error_pct": "%",
    "phase_error_deg": "deg", "current_thd_pct": "%", "peak_current_a": "A",
    "peak_output_v": "V", "final_output_v": "V", "output_fundamental_v": "V", "output_thd_pct": "%",
    "peak_command_v": "V", "saturated_time_s": "s", "saturation_exit_s": "s", "saturation_end_s": "s",
    "rollovers": "-", "first_rollover_s": "s", "voltage_limited_time_s": "s", "telemetry_clipped_time_s": "s",
}
TIME_TOLERANCE_S = 1e-12   # tick times are k * T in floating point
MIN_FIT_SAMPLES = 8        # a tone's dwell with fewer answered samples is not fitted


def tone_phasors(t_s: np.ndarray, x: np.ndarray, omegas_rad_s: Sequence[float]) -> np.ndarray:
    """Least-squares phasors X_i (peak, complex) of x = c + sum_i |X_i| sin(w_i t + arg X_i)."""
    angle = np.outer(t_s, omegas_rad_s)
    basis = np.column_stack([np.ones_like(t_s), np.sin(angle), np.cos(angle)])
    coefficients, *_ = np.linalg.lstsq(basis, x, rcond=None)
    n = len(omegas_rad_s)
    return coefficients[1:1 + n] + 1j * coefficients[1 + n:]


def harmonic_phasors(t_s: np.ndarray, x: np.ndarray, omega_rad_s: float, harmonics: int) -> np.ndarray:
    """Phasors of harmonics 1..``harmonics`` of ``omega_rad_s`` (:func:`tone_phasors`)."""
    return tone_phasors(t_s, x, omega_rad_s * np.arange(1, harmonics + 1))


def thd(phasors: np.ndarray) -> float:
    """sqrt(sum of harmonics 2..H squared) / fundamental; NaN for a zero fundamental."""
    fundamental = abs(phasors[0])
    return math.nan if fundamental == 0 else float(np.sqrt(np.sum(np.abs(phasors[1:]) ** 2)) / fundamental)


def analysis_window(t_s: np.ndarray, omega_rad_s: float, cycles: int, end_s: float | None) -> np.ndarray | None:
    """The samples of the last ``cycles`` whole cycles before ``end_s`` (or the end); None if the run is shorter."""
    end_s = t_s[-1] if end_s is None else end_s
    start_s = end_s - cycles * 2 * math.pi / omega_rad_s
    if start_s < -TIME_TOLERANCE_S:
        return None
    return (t_s >= start_s - TIME_TOLERANCE_S) & (t_s <= end_s + TIME_TOLERANCE_S)


def count_rollovers(y: np.ndarray, span: float) -> tuple[int, int | None]:
    """Jumps of more than half a word's span between samples (a wrap), and the first one's index."""
    jumps = np.flatnonzero(np.abs(np.diff(y)) > span / 2) + 1
    return len(jumps), (int(jumps[0]) if len(jumps) else None)


def saturation_exit_s(t_s: np.ndarray, saturated: np.ndarray, event_s: float) -> float:
    """Time from ``event_s`` until the output is first inside its limits (0 if it was inside just before;
    NaN if it never comes inside). A wrap from one rail to the other is not an exit."""
    after = np.flatnonzero(t_s >= event_s - TIME_TOLERANCE_S)
    if not len(after) or after[0] == 0:
        return math.nan
    if saturated[after[0] - 1] != 1:
        return 0.0
    inside = after[saturated[after] == 0]
    return float(t_s[inside[0]] - t_s[after[0]]) if len(inside) else math.nan


def saturation_end_s(t_s: np.ndarray, saturated: np.ndarray, period_s: float, event_s: float) -> float:
    """Time from ``event_s`` until the output's last saturated period ends (NaN if still saturated at the end)."""
    after = np.flatnonzero(t_s >= event_s - TIME_TOLERANCE_S)
    if not len(after):
        return math.nan
    hit = after[saturated[after] == 1]
    if not len(hit):
        return 0.0
    if hit[-1] == len(t_s) - 1:
        return math.nan
    return float(t_s[hit[-1]] + period_s - t_s[after[0]])


def pr_response(omega_rad_s: np.ndarray | float, kp: float, ki_per_s: float, resonant_rad_s: float,
                period_s: float | None = None, w_t: float | None = None) -> np.ndarray:
    """e -> y of the PR controller at ``omega_rad_s``: eq (10) if ``period_s`` is None, else the exact
    response of the realisation (11)-(13) as the bench samples it (y at sample n = Kp e[n] + p[n+1]):
    Kp + Ki T z (z - 1) / (z^2 - (2 - (w T)^2) z + 1). ``w_t``: the coefficient w T as the
    controller holds it (quantised in fixed point)."""
    omega = np.asarray(omega_rad_s, dtype=float)
    if period_s is None:
        s = 1j * omega
        return kp + ki_per_s * s / (s ** 2 + resonant_rad_s ** 2)
    b = resonant_rad_s * period_s if w_t is None else w_t
    z = np.exp(1j * omega * period_s)
    return kp + ki_per_s * period_s * z * (z - 1) / (z ** 2 - (2 - b ** 2) * z + 1)


def discrete_resonance_rad_s(w_t: float, period_s: float) -> float:
    """Where the realisation (11)-(13) resonates: the poles at exp(+-j w_d T), cos(w_d T) = 1 - (w T)^2 / 2."""
    return math.acos(1 - w_t ** 2 / 2) / period_s


def frequency_response(scenario, strategy: str, columns: Mapping[str, np.ndarray]) -> list[dict[str, float]]:
    """e -> y at each tone of a stepped-sine stimulus, measured, with eq (10) and (11)-(13) beside it.

    Each tone's dwell is fitted with sines at the tone and at the
    realisation's own resonance w_d: an undamped resonator keeps ringing at
    w_d whatever came before, and the fit separates that ringing exactly.
    """
    waveform, settings, period_s = scenario.waveform, scenario.controller, scenario.control_period_s
    gains = settings.gains
    w_t = gains.resonant_rad_s * period_s
    if split_strategy(strategy)[1] == "fixed":
        w_t = FixedPoint(settings.fixed_point).coefficient(w_t) / (1 << settings.fixed_point.coefficient_fraction_bits)
    w_d = discrete_resonance_rad_s(w_t, period_s)
    t_s, e, y = columns["t_s"], columns["ea_v"], columns["ya_v"]
    rows = []
    for i, omega in enumerate(waveform.omegas_rad_s):
        start_s = i * waveform.dwell_s
        window = (t_s >= start_s - TIME_TOLERANCE_S) & (t_s < start_s + waveform.dwell_s - TIME_TOLERANCE_S)
        window &= np.isfinite(y)
        if window.sum() < MIN_FIT_SAMPLES:
            continue
        t = t_s[window] - start_s
        tones = [omega] if math.isclose(omega, w_d, rel_tol=1e-6) else [omega, w_d]
        measured = complex(tone_phasors(t, y[window], tones)[0] / tone_phasors(t, e[window], [omega])[0])
        continuous = complex(pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s))
        discrete = complex(pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s, period_s, w_t))
        rows.append({
            "omega_rad_s": omega, "gain": abs(measured), "gain_db": 20 * math.log10(abs(measured)),
            "phase_deg": math.degrees(np.angle(measured)), "continuous_gain": abs(continuous),
            "continuous_phase_deg": math.degrees(np.angle(continuous)), "discrete_gain": abs(discrete),
            "discrete_phase_deg": math.degrees(np.angle(discrete)),
        })
    return rows


def score_phase_trace(scenario, strategy: str, columns: Mapping[str, np.ndarray],
                      telemetry_limit_v: float = math.inf) -> dict[str, object]:
    """The run's scores from its trace; NaN where a score does not apply or the run is too short.

    ``telemetry_limit_v``: the telemetry frame's range (PhaseControllerTelemetry.OutputA).
    """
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
        omega = waveform.omega_rad_s
        current = harmonic_phasors(t_s[window], columns["ia_a"][window], omega, harmonics)
        reference = harmonic_phasors(t_s[window], columns["ia_ref_a"][window], omega, 1)[0]
        scores.update(reference_amplitude_a=float(abs(reference)), current_amplitude_a=float(abs(current[0])),
                      current_thd_pct=100 * thd(current))
        if abs(reference):
            scores.update(amplitude_error_pct=100 * (abs(current[0]) - abs(reference)) / abs(reference),
                          phase_error_deg=math.degrees(np.angle(current[0] / reference)))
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
