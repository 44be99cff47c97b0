"""Tests of harness.phase_scoring on synthetic signals whose scores are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.phase_scoring import (
    analysis_window,
    count_rollovers,
    harmonic_phasors,
    saturation_end_s,
    saturation_exit_s,
    thd,
)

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
    assert saturation_exit_s(t, y, saturated, 0.3) == pytest.approx(0.3)
    # saturation over for good after the -6 at 0.8 s: its period ends at 0.9 s
    assert saturation_end_s(t, saturated, 0.1, 0.3) == pytest.approx(0.6)
    assert saturation_exit_s(t, y, saturated, 0.65) == 0.0       # not saturated just before
    assert saturation_end_s(t, saturated, 0.1, 0.85) == 0.0
    still = np.ones(10)
    assert math.isnan(saturation_end_s(t, still, 0.1, 0.3))
    assert math.isnan(saturation_exit_s(t, np.full(10, 6.0), still, 0.3))
