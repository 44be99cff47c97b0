"""Tests of the AC analysis (harness.analysis.ac) and the phase-current scores
(harness.kinds.phase_current.scores) on synthetic signals whose scores are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.analysis.ac import (
    analysis_window,
    count_rollovers,
    discrete_resonance_rad_s,
    harmonic_phasors,
    pr_response,
    saturation_end_s,
    saturation_exit_s,
    thd,
)
from harness.kinds import load_scenario
from harness.kinds.phase_current.layout import COLUMNS as PHASE_COLUMNS
from harness.kinds.phase_current.scores import frequency_response, score_phase_trace

PERIOD_S = 1e-4
OMEGA = 314.0                      # 200.1 samples a cycle: not a whole number


def test_harmonic_phasors_and_thd_of_a_known_signal():
    t = np.arange(0, 0.2, PERIOD_S)
    x = 0.3 + 5.0 * np.sin(OMEGA * t + 0.4) + 0.4 * np.sin(3 * OMEGA * t - 1.0) + 0.3 * np.sin(5 * OMEGA * t)
    phasors = harmonic_phasors(t, x, OMEGA, 10)
    assert phasors[0] == pytest.approx(5.0 * np.exp(0.4j), abs=1e-9)
    assert phasors[2] == pytest.approx(0.4 * np.exp(-1.0j), abs=1e-9)
    assert abs(phasors[1]) < 1e-9
    assert thd(phasors) == pytest.approx(math.hypot(0.4, 0.3) / 5.0, rel=1e-9)
    assert math.isnan(thd(np.zeros(3, dtype=complex)))


def test_the_window_is_whole_cycles_before_the_end():
    t = np.arange(0, 0.1, PERIOD_S)
    window = analysis_window(t, OMEGA, 2, None)
    span = t[window][-1] - t[window][0]
    assert span == pytest.approx(2 * 2 * math.pi / OMEGA, abs=PERIOD_S)
    assert analysis_window(t, OMEGA, 100, None) is None          # the run is shorter than 100 cycles


def test_rollovers_are_jumps_of_more_than_half_the_word():
    y = np.array([9.0, 9.9, -10.0, -9.9, -3.0, 3.0])
    assert count_rollovers(y, 20.0) == (1, 2)
    assert count_rollovers(np.linspace(-5, 5, 100), 20.0) == (0, None)


def test_saturation_exit_and_end_from_the_event():
    t = np.arange(10) * 0.1
    y = np.array([6, 6, 6, 6, 6, 5.5, 4, -6, -6, 1.0])
    saturated = (np.abs(y) > 5).astype(float)
    # held + at the event (0.3 s): leaves it at 0.6 s (the sample at 0.5 s is still > 5)
    assert saturation_exit_s(t, saturated, 0.3) == pytest.approx(0.3)
    # saturation over for good after the -6 at 0.8 s: its period ends at 0.9 s
    assert saturation_end_s(t, saturated, 0.1, 0.3) == pytest.approx(0.6)
    assert saturation_exit_s(t, saturated, 0.65) == 0.0       # not saturated just before
    assert saturation_end_s(t, saturated, 0.1, 0.85) == 0.0
    still = np.ones(10)
    assert math.isnan(saturation_end_s(t, still, 0.1, 0.3))
    assert math.isnan(saturation_exit_s(t, still, 0.3))


def test_a_wrap_from_rail_to_rail_is_not_an_exit():
    t = np.arange(6) * 0.1
    saturated = np.array([1, 1, 1, 1, 0, 1.0])   # +5 V, wrapped to -5 V at 0.2 s: still saturated; inside at 0.4 s
    assert saturation_exit_s(t, saturated, 0.1) == pytest.approx(0.3)


def _phase_columns(ticks: int, period_s: float) -> dict[str, np.ndarray]:
    columns = {name: np.full(ticks, np.nan) for name in PHASE_COLUMNS}
    columns["t_s"] = np.arange(ticks) * period_s
    return columns


def test_no_telemetry_means_no_output_scores():
    """An external controller that sends no PhaseControllerTelemetry: its output's scores are NaN, not 0."""
    scenario = load_scenario("ghoshal_pi_error_reversal", {"scenario.duration_s": 0.1, "scoring.event_time_s": 0.05,
                                                           "stimulus.steps": [{"time_s": 0.05, "error_v": -1.25}]})
    columns = _phase_columns(scenario.periods + 1, scenario.control_period_s)
    columns["va_command_v"][:] = 3.0
    scores = score_phase_trace(scenario, "pi_fixed", columns)
    assert scores["peak_command_v"] == 3.0
    for key in ("peak_output_v", "final_output_v", "rollovers", "saturated_time_s", "saturation_exit_s",
                "saturation_end_s", "telemetry_clipped_time_s"):
        assert math.isnan(scores[key]), key


def test_telemetry_at_the_frame_limit_is_counted():
    scenario = load_scenario("ghoshal_fig2_pi_rollover")
    columns = _phase_columns(5, scenario.control_period_s)
    columns["ya_v"][:] = [1.0, 32.767, 32.767, -32.768, 2.0]
    columns["saturated_a"][:] = 0
    scores = score_phase_trace(scenario, "pi_float", columns, telemetry_limit_v=32.767)
    assert scores["telemetry_clipped_time_s"] == pytest.approx(3 * scenario.control_period_s)


def test_frequency_response_of_a_synthetic_resonator_is_its_own():
    """Feed the exact discrete response (11)-(13) of a known e into the fit: it must return that response,
    whatever ringing at w_d the tone changes leave (here a deliberate one on every dwell)."""
    scenario = load_scenario("ghoshal_fig7_pr_frequency_response", {"scenario.duration_s": 1.2, "stimulus.dwell_s": 0.1})
    period_s, gains, waveform = scenario.control_period_s, scenario.controller.gains, scenario.waveform
    columns = _phase_columns(scenario.periods + 1, period_s)
    t = columns["t_s"]
    e = waveform.at_ticks(period_s, len(t))[:, 0]
    w_d = discrete_resonance_rad_s(gains.resonant_rad_s * period_s, period_s)
    y = np.zeros_like(t)
    for i, omega in enumerate(waveform.omegas_rad_s):
        dwell = (t >= i * waveform.dwell_s - 1e-12) & (t < (i + 1) * waveform.dwell_s - 1e-12)
        h = complex(pr_response(omega, gains.kp, gains.ki_per_s, gains.resonant_rad_s, period_s))
        angle = waveform.angle_rad(t[dwell])
        y[dwell] = waveform.amplitude.initial * abs(h) * np.sin(angle + np.angle(h)) + 0.3 * np.cos(w_d * t[dwell])
    columns["ea_v"], columns["ya_v"] = e, y
    rows = frequency_response(scenario, "pr_float", columns)
    assert len(rows) == len(waveform.omegas_rad_s)
    for row in rows:
        assert row["gain"] == pytest.approx(row["discrete_gain"], rel=1e-6)
        assert row["phase_deg"] == pytest.approx(row["discrete_phase_deg"], abs=1e-4)
