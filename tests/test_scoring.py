"""Tests of harness.analysis.step against python-control's step_info and closed forms.

Tolerances come from the sample period: a crossing that python-control takes
at a sample instant lies within one period ``dt`` of the interpolated one, and
the largest sample of a smooth peak lies within ``y''(t_p) * dt**2 / 8`` of the
true peak (the slope there is zero).
"""

from dataclasses import fields
from functools import lru_cache

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from harness.analysis.step import StepScores, StepScoreSettings, peak_abs, score_step, time_where

WN_RAD_S = 392.0  # speed-loop natural frequency of Espina et al. (docs/design.md)
DT_FINE_S = 1e-5
DT_COARSE_S = 1e-4
HORIZON_S = 0.1  # > 4 settling times at 0.5 % for every zeta below
ZETAS = (0.3, 0.5, 0.707, 1.2)
UNDERDAMPED_ZETAS = tuple(z for z in ZETAS if z < 1.0)
RISE_LIMITS = ((0.1, 0.9), (0.0, 1.0))
BAND = 0.005  # t_s(0.5 %) of Espina et al. Table II

# |y''(t_p)| = wn**2 * M_p <= wn**2 for a unit second-order step, so the peak
# sample is within wn**2 * dt**2 / 8 of the true peak.
PEAK_VALUE_ATOL_FINE = WN_RAD_S**2 * DT_FINE_S**2 / 8
PEAK_VALUE_ATOL_COARSE = WN_RAD_S**2 * DT_COARSE_S**2 / 8


@lru_cache(maxsize=None)
def control_step(zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2) from python-control."""
    sys = control.tf([WN_RAD_S**2], [1.0, 2.0 * zeta * WN_RAD_S, WN_RAD_S**2])
    t = np.arange(round(HORIZON_S / DT_FINE_S) + 1) * DT_FINE_S
    response = control.step_response(sys, T=t)
    return response.time, np.asarray(response.outputs, dtype=float)


def closed_form_step(zeta: float, t: np.ndarray) -> np.ndarray:
    """Underdamped unit second-order step response (Ogata, eq. 5-21)."""
    wd = WN_RAD_S * np.sqrt(1.0 - zeta**2)
    sigma = zeta * WN_RAD_S
    return 1.0 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t))


def coarse_grid() -> np.ndarray:
    return np.arange(round(HORIZON_S / DT_COARSE_S) + 1) * DT_COARSE_S


@pytest.mark.parametrize("limits", RISE_LIMITS)
@pytest.mark.parametrize("zeta", ZETAS)
def test_agrees_with_control_step_info(zeta, limits):
    t, y = control_step(zeta)
    info = control.step_info(y, t, RiseTimeLimits=limits, SettlingTimeThreshold=BAND)
    scores = score_step(
        t, y, step_time_s=0.0, start_value=0.0, target_value=1.0,
        settings=StepScoreSettings(rise_time_limits=limits, settling_band=BAND),
    )
    assert_allclose(scores.rise_time_s, info["RiseTime"], rtol=0, atol=DT_FINE_S)
    assert_allclose(scores.peak_time_s, info["PeakTime"], rtol=0, atol=DT_FINE_S)
    assert_allclose(scores.settling_time_s, info["SettlingTime"], rtol=0, atol=DT_FINE_S)
    assert_allclose(scores.overshoot_pct, info["Overshoot"], rtol=0, atol=100 * PEAK_VALUE_ATOL_FINE)
    assert_allclose(scores.final_value, info["SteadyStateValue"], rtol=0, atol=0)


@pytest.mark.parametrize("zeta", UNDERDAMPED_ZETAS)
def test_underdamped_closed_forms(zeta):
    t = coarse_grid()
    scores = score_step(
        t, closed_form_step(zeta, t), step_time_s=0.0, start_value=0.0, target_value=1.0,
        final_value=1.0, settings=StepScoreSettings(rise_time_limits=(0.0, 1.0)),
    )
    root = np.sqrt(1.0 - zeta**2)
    overshoot = np.exp(-np.pi * zeta / root)
    # Linear interpolation moves a crossing by at most max|y''| dt^2 / (8 |y'|),
    # and at the 100 % crossing |y''| / |y'| <= wn / sqrt(1 - zeta^2): far below
    # one sample period, so this also fails without sub-sample interpolation.
    rise_atol = 2 * WN_RAD_S * DT_COARSE_S**2 / (8 * root)
    assert_allclose(scores.rise_time_s, (np.pi - np.arccos(zeta)) / (WN_RAD_S * root), rtol=0, atol=rise_atol)
    assert_allclose(scores.peak_time_s, np.pi / (WN_RAD_S * root), rtol=0, atol=DT_COARSE_S)
    assert_allclose(scores.overshoot, overshoot, rtol=0, atol=PEAK_VALUE_ATOL_COARSE)
    assert_allclose(scores.overshoot_pct, 100 * overshoot, rtol=0, atol=100 * PEAK_VALUE_ATOL_COARSE)
    assert_allclose(scores.peak_value, 1.0 + overshoot, rtol=0, atol=PEAK_VALUE_ATOL_COARSE)


@pytest.mark.parametrize("tau_s", [1.0 / WN_RAD_S, 0.01])
def test_first_order_closed_forms(tau_s):
    t = coarse_grid()
    scores = score_step(
        t, 1.0 - np.exp(-t / tau_s), step_time_s=0.0, start_value=0.0, target_value=1.0, final_value=1.0
    )
    # |y''| / |y'| = 1 / tau, so interpolated crossings are within dt^2 / (8 tau), with margin for e^(dt/tau).
    crossing_atol = 2 * DT_COARSE_S**2 / (8 * tau_s)
    assert_allclose(scores.rise_time_s, tau_s * np.log(9.0), rtol=0, atol=crossing_atol)
    assert_allclose(scores.settling_time_s, tau_s * np.log(1.0 / BAND), rtol=0, atol=crossing_atol)
    assert scores.overshoot == 0.0


SHIFTED_STEPS = (  # (start, target) in rad/s, step at 0.3 s
    (100.0, -33.3),  # speed reversal of Espina et al. Fig. 14
    (-33.3, 100.0),
    (100.0, 133.3),
)
STEP_TIME_S = 0.3
PRE_STEP_SAMPLES = 500


def shifted_response(zeta, start, target):
    """Unit response mapped onto start -> target at STEP_TIME_S, after a pre-step spike that must be ignored."""
    t_unit = coarse_grid()
    y_unit = closed_form_step(zeta, t_unit)
    step = target - start
    y_pre = np.full(PRE_STEP_SAMPLES, start)
    y_pre[PRE_STEP_SAMPLES // 2] = start + 10 * step
    t = STEP_TIME_S + np.arange(-PRE_STEP_SAMPLES, t_unit.size) * DT_COARSE_S
    return t_unit, y_unit, t, np.concatenate([y_pre, start + step * y_unit])


@pytest.mark.parametrize("limits", RISE_LIMITS)
@pytest.mark.parametrize(("start", "target"), SHIFTED_STEPS)
@pytest.mark.parametrize("zeta", UNDERDAMPED_ZETAS)
def test_offset_and_negative_steps_match_unit_step(zeta, start, target, limits):
    t_unit, y_unit, t, y = shifted_response(zeta, start, target)
    settings = StepScoreSettings(rise_time_limits=limits, settling_band_basis="step")
    unit = score_step(t_unit, y_unit, step_time_s=0.0, start_value=0.0, target_value=1.0, settings=settings)
    shifted = score_step(t, y, step_time_s=STEP_TIME_S, start_value=start, target_value=target, settings=settings)
    # Scoring is affine-invariant: only the rounding of 0.3 + t differs.
    time_atol = 1e-6 * DT_COARSE_S
    step = target - start
    assert_allclose(shifted.rise_time_s, unit.rise_time_s, rtol=0, atol=time_atol)
    assert_allclose(shifted.peak_time_s, unit.peak_time_s, rtol=0, atol=time_atol)
    assert_allclose(shifted.settling_time_s, unit.settling_time_s, rtol=0, atol=time_atol)
    assert_allclose(shifted.overshoot_pct, unit.overshoot_pct, rtol=1e-9)
    assert_allclose(shifted.overshoot, abs(step) * unit.overshoot, rtol=1e-9)
    assert_allclose(shifted.peak_value, start + step * unit.peak_value, rtol=1e-12)
    assert shifted.start_value == start
    assert np.sign(shifted.peak_value - shifted.final_value) == np.sign(step)


@pytest.mark.parametrize(("start", "target"), SHIFTED_STEPS)
def test_final_value_band_scales_with_final_value(start, target):
    t_unit, y_unit, t, y = shifted_response(0.5, start, target)
    shifted = score_step(t, y, step_time_s=STEP_TIME_S, start_value=start, target_value=target)
    equivalent_band = BAND * abs(shifted.final_value) / abs(shifted.final_value - start)
    unit = score_step(
        t_unit, y_unit, step_time_s=0.0, start_value=0.0, target_value=1.0,
        settings=StepScoreSettings(settling_band=equivalent_band, settling_band_basis="step"),
    )
    assert_allclose(shifted.settling_time_s, unit.settling_time_s, rtol=0, atol=1e-6 * DT_COARSE_S)


def test_iae_of_first_order_response_is_tau():
    tau_s = 0.02
    t = np.arange(round(20 * tau_s / DT_COARSE_S) + 1) * DT_COARSE_S
    scores = score_step(t, 1.0 - np.exp(-t / tau_s), step_time_s=0.0, start_value=0.0, target_value=1.0)
    exact = tau_s * (1.0 - np.exp(-t[-1] / tau_s))
    # The trapezoid rule overestimates a convex integrand by about dt^2/12 * integral of |f''| <= dt^2 / (12 tau).
    trapezoid_bound = 1.1 * DT_COARSE_S**2 / (12 * tau_s)
    assert exact <= scores.iae <= exact + trapezoid_bound
    assert_allclose(scores.iae, tau_s, rtol=0, atol=trapezoid_bound + tau_s * np.exp(-20))


def test_iae_uses_reference_and_only_samples_after_step():
    t = np.linspace(0.0, 1.0, 1001)
    y = np.where(t < 0.5, 1e3, 2.0)
    scores = score_step(t, y, step_time_s=0.5, start_value=0.0, target_value=2.0, reference=y + 0.25)
    assert_allclose(scores.iae, 0.25 * 0.5, rtol=1e-12)


def test_steady_state_error_of_response_settling_short_of_target():
    tau_s, target = 0.02, 100.0
    t = np.arange(round(20 * tau_s / DT_COARSE_S) + 1) * DT_COARSE_S
    scores = score_step(
        t, 0.98 * target * (1.0 - np.exp(-t / tau_s)), step_time_s=0.0, start_value=0.0, target_value=target
    )
    assert_allclose(scores.steady_state_error, 0.02 * target, rtol=0, atol=0.98 * target * np.exp(-20))
    assert scores.overshoot == 0.0


STEP_SCORES = ("rise_time_s", "peak_time_s", "peak_value", "overshoot", "overshoot_pct", "settling_time_s")


def test_zero_step_gives_nan_step_scores():
    t = np.linspace(0.0, 1.0, 101)
    y = 5.0 + np.sin(2 * np.pi * t)  # leaves 5 and returns to it: final == start
    scores = score_step(t, y, step_time_s=0.0, start_value=5.0, target_value=5.0, final_value=5.0)
    assert all(np.isnan(getattr(scores, name)) for name in STEP_SCORES)
    assert scores.steady_state_error == 0.0
    assert_allclose(scores.iae, 2 / np.pi, rtol=1e-3)


def test_never_reaching_upper_rise_limit_and_never_settling_give_nan():
    t = coarse_grid()
    scores = score_step(
        t, 0.85 * (1.0 - np.exp(-t / 0.01)), step_time_s=0.0, start_value=0.0, target_value=1.0, final_value=1.0
    )
    assert np.isnan(scores.rise_time_s)
    assert np.isnan(scores.settling_time_s)
    assert_allclose(scores.peak_value, 0.85 * (1.0 - np.exp(-t[-1] / 0.01)), rtol=1e-12)


def test_still_outside_band_at_last_sample_gives_nan_settling_time():
    t = coarse_grid()
    y = 1.0 - np.cos(WN_RAD_S * t)  # undamped: rises but never settles
    scores = score_step(t, y, step_time_s=0.0, start_value=0.0, target_value=1.0, final_value=1.0)
    assert np.isnan(scores.settling_time_s)
    assert_allclose(scores.rise_time_s, (np.arccos(0.1) - np.arccos(0.9)) / WN_RAD_S, rtol=0, atol=DT_COARSE_S)


def test_step_to_zero_has_no_final_value_band():
    t = coarse_grid()
    y = 100.0 * (1.0 - closed_form_step(0.707, t))
    to_zero = {"step_time_s": 0.0, "start_value": 100.0, "target_value": 0.0, "final_value": 0.0}
    assert np.isnan(score_step(t, y, **to_zero).settling_time_s)
    on_step = score_step(t, y, **to_zero, settings=StepScoreSettings(settling_band_basis="step"))
    unit = score_step(t, closed_form_step(0.707, t), step_time_s=0.0, start_value=0.0, target_value=1.0, final_value=1.0)
    assert_allclose(on_step.settling_time_s, unit.settling_time_s, rtol=0, atol=1e-6 * DT_COARSE_S)


def test_signal_that_never_leaves_band_settles_at_once():
    t = coarse_grid()
    y = 100.0 + 0.2 * (1.0 - np.exp(-t / 0.01))  # a 0.2 step inside a 0.5 band
    scores = score_step(t, y, step_time_s=0.0, start_value=100.0, target_value=100.2)
    assert scores.settling_time_s == 0.0


@pytest.mark.parametrize(
    ("t_s", "y", "kwargs", "match"),
    [
        ([0.0, 1.0, 2.0], [0.0, 1.0], {}, "length"),
        ([0.0, 1.0, 2.0], [0.0, 1.0, 1.0], {"step_time_s": 1.5}, "at least 2 samples"),
        ([0.0, 1.0, 1.0], [0.0, 1.0, 1.0], {}, "strictly increasing"),
        ([0.0, 2.0, 1.0], [0.0, 1.0, 1.0], {}, "strictly increasing"),
        ([0.0, 1.0, 2.0], [0.0, np.nan, 1.0], {}, "finite"),
        ([0.0, 1.0, 2.0], [0.0, 1.0, 1.0], {"reference": [1.0, 1.0]}, "reference"),
        ([0.0, 1.0, 2.0], [0.0, 1.0, 1.0], {"step_time_s": np.nan}, "step_time_s"),
    ],
)
def test_malformed_input_raises(t_s, y, kwargs, match):
    arguments = {"step_time_s": 0.0, "start_value": 0.0, "target_value": 1.0} | kwargs
    with pytest.raises(ValueError, match=match):
        score_step(t_s, y, **arguments)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rise_time_limits": (0.9, 0.1)}, "0 <= lo < hi <= 1"),
        ({"rise_time_limits": (0.5, 0.5)}, "0 <= lo < hi <= 1"),
        ({"rise_time_limits": (-0.1, 0.9)}, "0 <= lo < hi <= 1"),
        ({"rise_time_limits": (0.1, 1.1)}, "0 <= lo < hi <= 1"),
        ({"rise_time_limits": (0.1,)}, "pair"),
        ({"settling_band": 0.0}, "settling_band"),
        ({"settling_band": -0.02}, "settling_band"),
        ({"settling_band": float("nan")}, "settling_band"),
        ({"settling_band_basis": "target"}, "'final_value', 'step'"),
    ],
)
def test_settings_validation_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StepScoreSettings(**kwargs)


def test_as_dict_keys_are_field_names():
    t = coarse_grid()
    scores = score_step(t, closed_form_step(0.5, t), step_time_s=0.0, start_value=0.0, target_value=1.0)
    as_dict = scores.as_dict()
    assert list(as_dict) == [field.name for field in fields(StepScores)]
    assert all(isinstance(value, float) for value in as_dict.values())


@pytest.mark.parametrize(
    ("t_s", "mask", "expected_s"),
    [
        ([0.0, 1.0, 2.0, 4.0], [True, False, True, True], 1.0 + 2.0 + 1.0),  # last sample: median period 1 s
        ([0.0, 1.0, 2.0, 4.0], [False, False, False, False], 0.0),
        (np.arange(100) * 0.01, np.arange(100) < 25, 0.25),
        (np.arange(100) * 0.01, np.ones(100, dtype=bool), 1.0),
    ],
)
def test_time_where_holds_each_sample_until_the_next(t_s, mask, expected_s):
    assert_allclose(time_where(t_s, mask), expected_s, rtol=1e-12)


@pytest.mark.parametrize(
    ("t_s", "mask"),
    [([0.0, 1.0], [1.0, 0.0]), ([0.0, 1.0], [True]), ([0.0], [True]), ([1.0, 0.0], [True, True])],
)
def test_time_where_rejects_malformed_input(t_s, mask):
    with pytest.raises(ValueError):
        time_where(t_s, mask)


def test_peak_abs():
    assert peak_abs([-3.0, 2.0, 1.0]) == 3.0
    assert peak_abs(np.array([[0.5], [-0.25]])) == 0.5
    with pytest.raises(ValueError):
        peak_abs([])
    with pytest.raises(ValueError):
        peak_abs([1.0, np.nan])
