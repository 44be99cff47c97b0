"""Tests of harness.controllers.current: Ghoshal and John's PI and PR laws, in float and fixed point.

Reference values are the paper's closed forms: eqs (7)-(9) for tracking,
eq (14) for the resonant part under a sustained error, eq (10) for the
frequency response; and, for the fixed-point words, the integer arithmetic
of the word itself (what sample an overflow must happen at). Tolerances come
from the discretisation:

* forward Euler of dx/dt = -a (x - x_ss) gives (1 - h)^k for exp(-h k),
  h = a T; their difference is at most h / (2 e (1 - h)) of the initial
  distance (as in tests/test_controllers.py);
* the realisation (11)-(13) resonates at w_d, cos(w_d T) = 1 - (w T)^2 / 2,
  slightly above w, and samples its output half a period early: its
  response to a sustained error drifts from eq (14) by at most
  (|w_d - w| t + w T / 2) of the envelope;
* its frequency response is exactly Ki T z (z - 1) / (z^2 - (2 - (wT)^2) z + 1)
  (harness.analysis.ac.pr_response), which is eq (10) times
  exp(j W T / 2) (half a sample ahead), times a gain within
  (W T)^2 / 24 + (W T)^2 W^2 / (12 |w^2 - W^2|) of 1 (the Taylor terms of
  2 sin(WT/2) / (WT) and of 4 sin^2(WT/2) = (WT)^2 - (WT)^4 / 12 + ...).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.controllers.current import (
    STRATEGIES,
    LawGains,
    PhaseControllerSettings,
    PhaseCurrentController,
    SignalScaling,
    split_strategy,
)
from harness.controllers.current.arithmetic import FixedPoint, FixedPointFormat, FloatingPoint, make_arithmetic
from harness.controllers.current.laws import (
    PR,
    ConditionalPI,
    PlainPI,
    PRMethod1,
    PRMethod2,
    TrackingPI,
)
from harness.analysis.ac import discrete_resonance_rad_s, harmonic_phasors, pr_response, tone_phasors

PERIOD_S = 1e-4                # 10 kHz (Section I)
# Figs. 2, 4, 6: e = 1.25, Kp = 1.33, Ki = 20.7, limits +-5 V
FIG2 = LawGains(kp=1.33, ki_per_s=20.7, output_limit_v=5.0, k_lim=1.0)
ERROR_V = 1.25
# Figs. 10, 12: Kp = 0.8, Ki = 125, +-2.5 V, w = 314 rad/s, K_lim = 10; input 0.1 pu = 0.5 V
FIG12 = LawGains(kp=0.8, ki_per_s=125.0, output_limit_v=2.5, resonant_rad_s=314.0, k_lim=10.0)
INPUT_V = 0.5


def run(law, errors) -> tuple[np.ndarray, np.ndarray]:
    """(y, y') of ``law`` for the error samples ``errors``."""
    outputs = [law.update(e) for e in errors]
    return np.array([o.unsaturated_v for o in outputs]), np.array([o.output_v for o in outputs])


def sine(amplitude_v: float, omega_rad_s: float, samples: int, phase_rad: float = 0.0) -> np.ndarray:
    return amplitude_v * np.sin(omega_rad_s * np.arange(samples) * PERIOD_S + phase_rad)


# -- the fixed-point word -----------------------------------------------------


def test_the_paper_scaling_and_the_word():
    a = FixedPoint()
    assert a.format.lsb_v == pytest.approx(5.0 / 0x3FFF)
    assert a.from_volts(5.0) == 0x3FFF                    # 1 pu = 3FFFh = 5 V (Section I)
    assert a.from_volts(100.0) == 0x7FFF and a.from_volts(-100.0) == -0x8000  # an input saturates
    assert a.add(0x7FFF, 1) == -0x8000                   # a sum wraps (two's complement)
    assert a.sub(-0x8000, 1) == 0x7FFF
    assert a.mul(a.coefficient(0.5), -3) == -2           # the shift rounds toward minus infinity
    assert FloatingPoint().add(1e30, 1e30) == 2e30


@pytest.mark.parametrize(("values", "message"), [
    ({"word_bits": 3}, "word_bits must be an integer from 4 to 32"),
    ({"word_bits": 10 ** 8}, "word_bits must be an integer from 4 to 32"),
    ({"coefficient_fraction_bits": 10 ** 8}, "coefficient_fraction_bits must be an integer from 0 to 32"),
    ({"word_bits": 12}, "one_pu_code 0x3fff does not fit a signed 12-bit word"),
    ({"one_pu_v": -5.0}, "one_pu_v must be a finite number > 0"),
    ({"coefficient_fraction_bits": 1.5}, "coefficient_fraction_bits must be an integer"),
])
def test_fixed_point_format_validation(values, message):
    with pytest.raises(ValueError, match=message):
        FixedPointFormat(**values)


def test_gains_and_limits_that_do_not_fit_the_word_are_refused():
    with pytest.raises(ValueError, match=r"gain 1e\+308 does not fit a 32-bit coefficient with 16 fraction bits"):
        PlainPI(LawGains(kp=1e308, ki_per_s=1.0, output_limit_v=1.0), PERIOD_S, FixedPoint())
    with pytest.raises(ValueError, match=r"output_limit_v 12 V does not fit the 16-bit word, which holds at most 10"):
        PlainPI(LawGains(kp=1.0, ki_per_s=1.0, output_limit_v=12.0), PERIOD_S, FixedPoint())
    PlainPI(LawGains(kp=1e308, ki_per_s=1.0, output_limit_v=12.0), PERIOD_S, FloatingPoint())  # no word to fit


def test_an_intermediate_term_wraps_in_the_word_too():
    """Every intermediate is a word (arithmetic.py): K_lim (y - y') with K_lim = 10 wraps once the excess
    passes 32767 / 10 codes = 1 V. With Fig. 6's Kp and E = 9 V the first sample's excess is
    1.33 x 9 - 5 = 6.97 V: the float law settles at Y_ss = 5 + 9/10 = 5.9 V (eq (9)), the 16-bit one's
    anti-windup term wraps and it settles at the wrong rail."""
    gains = LawGains(kp=1.33, ki_per_s=20.7, output_limit_v=5.0, k_lim=10.0)
    y_float, _ = run(TrackingPI(gains, PERIOD_S, FloatingPoint()), [9.0] * 20000)
    y_fixed, _ = run(TrackingPI(gains, PERIOD_S, FixedPoint()), [9.0] * 20000)
    assert y_float[-1] == pytest.approx(5.9, abs=1e-6)
    assert y_fixed[-1] < -5.0


def test_strategy_names():
    assert split_strategy("pr_method2_fixed") == ("pr_method2", "fixed")
    assert len(STRATEGIES) == 12 and "pi_conditional_float" in STRATEGIES
    with pytest.raises(ValueError, match="unknown phase-current strategy 'pr_method3_fixed'; allowed: pi_float"):
        split_strategy("pr_method3_fixed")
    with pytest.raises(ValueError, match="unknown arithmetic"):
        make_arithmetic("double")


# -- PI: rollover (Fig. 2) ---------------------------------------------------------


@pytest.mark.parametrize("fmt", [FixedPointFormat(), FixedPointFormat(word_bits=20), FixedPointFormat(
    word_bits=12, one_pu_code=0x3FF, one_pu_v=2.5, coefficient_fraction_bits=18)], ids=["16bit", "20bit", "12bit"])
def test_fixed_point_pi_wraps_at_the_sample_its_word_predicts(fmt):
    """Fig. 2: y = Kp E + n * (Ki T E) in whole codes; the first sample past the word's largest code wraps."""
    a = FixedPoint(fmt)
    law = PlainPI(FIG2, PERIOD_S, a)
    e_code = a.from_volts(ERROR_V)
    shift = fmt.coefficient_fraction_bits
    proportional = (a.coefficient(FIG2.kp) * e_code) >> shift
    increment = (a.coefficient(FIG2.ki_per_s * PERIOD_S) * e_code) >> shift
    wrap_sample = (fmt.max_code - proportional) // increment + 1
    y, y_sat = run(law, [ERROR_V] * (wrap_sample + 10))
    codes = np.round(y / fmt.lsb_v).astype(int)
    assert codes[wrap_sample - 1] == proportional + (wrap_sample - 1) * increment <= fmt.max_code
    assert codes[wrap_sample] == proportional + wrap_sample * increment - (1 << fmt.word_bits)
    assert y_sat[wrap_sample - 1] == pytest.approx(FIG2.output_limit_v, abs=fmt.lsb_v)
    assert y_sat[wrap_sample] == pytest.approx(-FIG2.output_limit_v, abs=fmt.lsb_v)  # y' jumps +5 V -> -5 V
    # against the real-valued ramp y = Kp E + Ki E t reaching the word's top: the word integrates
    # ``increment`` whole codes a sample instead of Ki T E / lsb (8 instead of 8.48 in the paper's 16 bits:
    # its rollover comes 6 % late), and the proportional part is rounded by at most Kp / 2 + 1 codes
    real_increment = FIG2.ki_per_s * PERIOD_S * ERROR_V / fmt.lsb_v
    ideal_s = (fmt.max_code * fmt.lsb_v - FIG2.kp * ERROR_V) / (FIG2.ki_per_s * ERROR_V)
    predicted_s = ideal_s * real_increment / increment
    assert wrap_sample * PERIOD_S == pytest.approx(predicted_s, abs=((FIG2.kp / 2 + 1) / increment + 1) * PERIOD_S)


def test_float_pi_winds_up_without_rolling_over():
    y, y_sat = run(PlainPI(FIG2, PERIOD_S, FloatingPoint()), [ERROR_V] * 10000)
    n = np.arange(10000)
    np.testing.assert_allclose(y, FIG2.kp * ERROR_V + n * FIG2.ki_per_s * PERIOD_S * ERROR_V, rtol=1e-12)
    assert y_sat.max() == FIG2.output_limit_v


# -- PI: conditional integration (Fig. 4) and tracking (Figs. 5-6, eqs (4)-(9)) --------------


@pytest.mark.parametrize("arithmetic", [FloatingPoint(), FixedPoint()], ids=["float", "fixed"])
def test_conditional_integration_never_leaves_the_limits(arithmetic):
    law = ConditionalPI(FIG2, PERIOD_S, arithmetic)
    errors = [ERROR_V] * 8000 + [-ERROR_V] * 8000
    y, _ = run(law, errors)
    lsb = FixedPointFormat().lsb_v
    assert np.abs(y).max() <= FIG2.output_limit_v + lsb / 2
    # held where the next sample would pass the limit: x within one increment of Y_max - Kp E (Fig. 4's text)
    step_v = FIG2.ki_per_s * PERIOD_S * ERROR_V
    assert y[7999] == pytest.approx(FIG2.output_limit_v, abs=step_v + 2 * lsb)
    assert y[-1] == pytest.approx(-FIG2.output_limit_v, abs=step_v + 2 * lsb)
    # it leaves saturation the sample the error reverses: x - Kp E is well inside the limits
    assert abs(y[8000]) < FIG2.output_limit_v - 1.0


@pytest.mark.parametrize("k_lim", [1.0, 10.0])
def test_tracking_converges_to_eq9_with_the_time_constant_of_eq7(k_lim):
    gains = LawGains(kp=FIG2.kp, ki_per_s=FIG2.ki_per_s, output_limit_v=FIG2.output_limit_v, k_lim=k_lim)
    y, _ = run(TrackingPI(gains, PERIOD_S, FloatingPoint()), [ERROR_V] * 20000)
    y_max, kp, ki, e = gains.output_limit_v, gains.kp, gains.ki_per_s, ERROR_V
    y_ss = y_max + e / k_lim                                     # eq (9)
    n0 = int(np.argmax(y > y_max))                               # eq (8) holds from the first saturated sample
    x0 = y[n0] - kp * e
    t = (np.arange(n0, len(y)) - n0) * PERIOD_S
    amplitude = x0 - e / k_lim - y_max + kp * e
    expected = amplitude * np.exp(-ki * k_lim * t) + e / k_lim + y_max   # eq (8)
    h = ki * k_lim * PERIOD_S
    np.testing.assert_allclose(y[n0:], expected, rtol=0, atol=abs(amplitude) * h / (2 * math.e * (1 - h)) + 1e-12)
    assert y[-1] == pytest.approx(y_ss, abs=1e-9)


def test_fixed_point_tracking_settles_within_the_truncation_dead_band():
    """In 16 bits the integrator stops moving once Ki T (e - K_lim (y - y')) truncates to zero codes:
    y settles between Y_ss - 2^f / (Ki T coefficient) codes / K_lim and Y_ss (eq (9))."""
    a = FixedPoint()
    law = TrackingPI(FIG2, PERIOD_S, a)
    y, y_sat = run(law, [ERROR_V] * 20000)
    lsb = a.format.lsb_v
    dead_band_codes = (1 << a.format.coefficient_fraction_bits) / a.coefficient(FIG2.ki_per_s * PERIOD_S)
    y_ss = FIG2.output_limit_v + a.from_volts(ERROR_V) * lsb / FIG2.k_lim
    assert y_ss - dead_band_codes * lsb / FIG2.k_lim - lsb <= y[-1] <= y_ss
    assert y[-1] == y[-2] and y_sat[-1] == pytest.approx(FIG2.output_limit_v, abs=lsb)


# -- PR: eq (14), Methods 1 and 2 ------------------------------------------------------


@pytest.mark.parametrize("phi_rad", [0.0, 0.7])
def test_resonant_output_grows_linearly_as_eq14(phi_rad):
    w, ki, amplitude = 314.0, 125.0, INPUT_V
    law = PR(LawGains(kp=0.0, ki_per_s=ki, output_limit_v=1e9, resonant_rad_s=w), PERIOD_S, FloatingPoint())
    samples = 20000
    p = []
    for e in sine(amplitude, w, samples, -phi_rad):
        law.update(e)
        p.append(law.p)                                # p[n+1]: the state at t = (n + 1) T
    t = (np.arange(samples) + 1) * PERIOD_S
    eq14 = amplitude * ki * t / 2 * np.sin(w * t - phi_rad) - amplitude * ki / (2 * w) * np.sin(w * t) * np.sin(phi_rad)
    w_d = discrete_resonance_rad_s(w * PERIOD_S, PERIOD_S)
    envelope = amplitude * ki * t / 2
    tolerance = envelope * ((w_d - w) * t + w * PERIOD_S / 2) + amplitude * ki * PERIOD_S
    assert np.all(np.abs(np.array(p) - eq14) <= tolerance)
    # the envelope grows as A Ki t / 2: the peak of the second second over the first
    assert np.abs(p[10000:]).max() / np.abs(p[:10000]).max() == pytest.approx(2.0, rel=0.01)


def test_the_16_bit_pr_rolls_over_when_eq14_s_envelope_reaches_the_word():
    """A sustained error at w: the resonant states p and q grow with the envelope A Ki t / 2 of eq (14)
    (q, 90 degrees behind p, has the same amplitude) until one of them passes the word's top; the first
    wrap comes at a peak within half a cycle of the envelope's crossing, moved by at most ``slack_s`` by
    the realisation's drift (|w_d - w| t + w T / 2 of the envelope) and the truncation of the products.
    A floor truncates by [0, 1) code: its mean, half a code, is DC, which the resonant part does not
    integrate (its gain at DC is 0); the rest is zero-mean and adds up as a random walk, about
    sqrt(2 n) x 0.5 code after n samples of two products; four times that is the allowance."""
    w, ki = FIG12.resonant_rad_s, FIG12.ki_per_s
    a = FixedPoint()
    law = PR(LawGains(kp=0.0, ki_per_s=ki, output_limit_v=a.max_volts, resonant_rad_s=w), PERIOD_S, a)
    states = []
    for e in sine(INPUT_V, w, 6000):
        law.update(e)
        states.append((law.p, law.q))
    codes = np.array(states)
    wraps = np.flatnonzero(np.abs(np.diff(codes, axis=0)).max(axis=1) > a.format.max_code)
    assert len(wraps)
    wrap_s = (wraps[0] + 2) * PERIOD_S          # states[n] is the state at t = (n + 1) T
    crossing_s = 2 * a.max_volts / (INPUT_V * ki)
    w_d = discrete_resonance_rad_s(w * PERIOD_S, PERIOD_S)
    drift = (w_d - w) * crossing_s + w * PERIOD_S / 2
    truncation_v = 4 * 0.5 * a.format.lsb_v * math.sqrt(2 * crossing_s / PERIOD_S)
    slack_s = crossing_s * drift + truncation_v / (INPUT_V * ki / 2)
    assert crossing_s - slack_s <= wrap_s <= crossing_s + math.pi / w + slack_s


@pytest.mark.parametrize("arithmetic", [FloatingPoint(), FixedPoint()], ids=["float", "fixed"])
def test_method1_withdraws_the_resonant_part_and_keeps_the_output_in_range(arithmetic):
    law = PRMethod1(FIG12, PERIOD_S, arithmetic)
    errors = sine(INPUT_V, FIG12.resonant_rad_s, 20000)
    y, y_sat = run(law, errors)
    lsb = FixedPointFormat().lsb_v
    assert np.abs(y).max() <= FIG12.output_limit_v + lsb
    assert law.withdrawn and law.p == law.q == 0
    tripped = int(np.argmax(np.abs(y) >= FIG12.output_limit_v - 0.2)) + 10
    # from then on only the proportional part: y = Kp e (Fig. 10: "the output ... will not be zero")
    np.testing.assert_allclose(y[tripped + 500:], FIG12.kp * errors[tripped + 500:], atol=2 * lsb)
    law.reset()
    assert not law.withdrawn


@pytest.mark.parametrize("arithmetic", [FloatingPoint(), FixedPoint()], ids=["float", "fixed"])
@pytest.mark.parametrize("amplitude_v", [INPUT_V, 2.0])
def test_method2_feeds_back_exactly_the_excess_that_stops_the_growth(arithmetic, amplitude_v):
    """Eq (9)'s analogue for the PR: p stays bounded only if the resonant input e - K_lim (y - y') has no
    component at w. With the previous sample's excess fed back, the excess's fundamental is therefore
    E / K_lim, one sample ahead of e: E exp(j w T) / K_lim. What is left drives p through the realisation's
    gain at w, so the residual is at most |p's fundamental| / |Ki T z (z - 1) / (z^2 - (2 - (wT)^2) z + 1)|
    at z = exp(j w T). The plain PR under the same error grows without bound (eq (14))."""
    w = FIG12.resonant_rad_s
    errors = sine(amplitude_v, w, 50000)
    law = PRMethod2(FIG12, PERIOD_S, arithmetic)
    y, y_sat = run(law, errors)
    t = np.arange(len(errors)) * PERIOD_S
    steady = t >= 4.0
    error_phasor = tone_phasors(t[steady], errors[steady], [w])[0]
    # the excess is a clipped wave: fit its harmonics too, or they leak into a window of 49.97 cycles
    excess_phasor = harmonic_phasors(t[steady], (y - y_sat)[steady], w, 15)[0]
    p_phasor = harmonic_phasors(t[steady], (y - FIG12.kp * errors)[steady], w, 15)[0]
    resonant_gain = abs(pr_response(w, 0.0, FIG12.ki_per_s, w, PERIOD_S))
    expected = error_phasor * np.exp(1j * w * PERIOD_S) / FIG12.k_lim
    # the residual at w drives p through the resonator's gain there (|p| / gain, 1e-4 of E here), and the
    # ringing at w_d, 0.013 rad/s from w, cannot be told from w over the window: 1 % holds both
    assert abs(p_phasor) / resonant_gain < 1e-3 * amplitude_v
    assert abs(excess_phasor - expected) <= 0.01 * abs(expected)
    assert np.abs(y[40000:]).max() <= np.abs(y[10000:20000]).max() + 1e-3   # bounded: no growth
    plain, _ = run(PR(FIG12, PERIOD_S, FloatingPoint()), errors)
    assert np.abs(plain[40000:]).max() > 5 * np.abs(y).max()


# -- the PR's frequency response (Fig. 7) ----------------------------------------------------


def test_the_discrete_pr_matches_eq10_within_the_discretisation_error():
    """(11)-(13)'s response is eq (10)'s times exp(j W T / 2) (half a sample ahead), times
    2 sin(WT/2) / (WT), times (w^2 - W^2) T^2 / ((wT)^2 - 4 sin^2(WT/2)), exactly; the gain factors'
    Taylor terms bound the gain error: (WT)^2 / 24 + (WT)^2 W^2 / (12 |w^2 - W^2|), to leading order
    (the next terms are (WT)^2 / 6 times these, under 2 % at WT <= 0.314: hence the 1.02)."""
    ki, w = 2000.0, 314.0                                 # Fig. 7
    omegas = np.array([31.4, 100, 200, 250, 280, 300, 330, 350, 400, 628, 1000, 3140])
    continuous = pr_response(omegas, 0.0, ki, w)
    discrete = pr_response(omegas, 0.0, ki, w, PERIOD_S)
    theta = omegas * PERIOD_S
    exact_ratio = (np.exp(1j * theta / 2) * (2 * np.sin(theta / 2) / theta)
                   * ((w ** 2 - omegas ** 2) * PERIOD_S ** 2 / ((w * PERIOD_S) ** 2 - 4 * np.sin(theta / 2) ** 2)))
    np.testing.assert_allclose(discrete / continuous, exact_ratio, rtol=1e-9)
    gain_bound = theta ** 2 / 24 + theta ** 2 * omegas ** 2 / (12 * np.abs(w ** 2 - omegas ** 2))
    assert np.all(np.abs(np.abs(discrete) / np.abs(continuous) - 1) <= 1.02 * gain_bound)
    # and the law itself has that response: drive it from rest with a sine and fit it (no other tone is
    # present once the ringing at w_d is fitted too)
    law = PR(LawGains(kp=0.0, ki_per_s=ki, output_limit_v=1e9, resonant_rad_s=w), PERIOD_S, FloatingPoint())
    omega = 200.0
    y, _ = run(law, sine(1.0, omega, 4000))
    t = np.arange(4000) * PERIOD_S
    w_d = discrete_resonance_rad_s(w * PERIOD_S, PERIOD_S)
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.sin(w_d * t), np.cos(w_d * t)])
    fit, *_ = np.linalg.lstsq(basis, y, rcond=None)
    assert complex(fit[0], fit[1]) == pytest.approx(complex(pr_response(omega, 0.0, ki, w, PERIOD_S)), rel=1e-9)


# -- three phases, the signal scaling --------------------------------------------------


def test_three_phase_controller_scales_amperes_to_volts_and_back():
    settings = PhaseControllerSettings(gains=LawGains(kp=1.0, ki_per_s=1000.0, output_limit_v=5.0),
                                       period_s=PERIOD_S, scaling=SignalScaling(current_base_a=10.0,
                                                                                voltage_base_v=300.0))
    controller = PhaseCurrentController("pi_float", settings)
    outputs, commands = controller.update((2.0, -1.0, 20.0), (0.0, 0.0, 0.0))
    # 2 A of error = 0.2 pu = 1 V; Kp 1 -> 1 V out = 0.2 pu = 60 V; phase c saturates at 5 V = 300 V
    assert [o.unsaturated_v for o in outputs] == pytest.approx([1.0, -0.5, 10.0])
    assert commands == pytest.approx([60.0, -30.0, 300.0])
    assert settings.current_a(settings.error_v(1.234)) == pytest.approx(1.234)
    assert controller.law_id == 0 and not controller.fixed_point
