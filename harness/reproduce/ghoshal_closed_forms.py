"""What Ghoshal and John's closed forms, and the 16-bit datapath's integer arithmetic, predict for their
figures: the references the study ``ghoshal_figures`` puts beside the bench's numbers.

* Fig. 2: when the plain PI's output word rolls over, real-valued (eq (2) reaching the word) and in the
  word's own integers (the Q16.16 product truncated, as :class:`~harness.controllers.current.arithmetic.FixedPoint`
  computes it);
* eqs (7)-(9): the tracking PI's Y_ss and time constant, and the 16-bit dead band below Y_ss (steps of the
  integrator under one code vanish: docs/decisions.md);
* eq (14): when the PR's output under a sustained error at w first reaches a level, with the realisation's
  drift from eq (14) as the tolerance;
* the realisation (11)-(13) against eq (10): its half-sample lead and gain bound (tests/test_current_control.py);
* Method 1 (Fig. 9) withdrawn in closed loop: a proportional loop on the held RL load with one period of
  command delay, whose phasor is exact.
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from harness.controllers.current.arithmetic import FixedPoint, FixedPointFormat
from harness.controllers.current.laws import LawGains


def pi_rollover_real_s(gains: LawGains, error_v: float, word_max_v: float) -> float:
    """Fig. 2, real-valued: y = Kp E + Ki E t (eq (2)) reaches the word's largest value at this time."""
    return (word_max_v - gains.kp * error_v) / (gains.ki_per_s * error_v)


def pi_rollover_fixed_s(gains: LawGains, error_v: float, period_s: float, fmt: FixedPointFormat) -> float:
    """Fig. 2 in the word: the sample whose y wraps, with Kp E and the integrator's step Ki T E each a
    truncated product (1.25 V: 8.48 codes a sample truncated to 8); y at sample n is Kp E + n x step."""
    a = FixedPoint(fmt)
    e = a.from_volts(error_v)
    proportional = a.mul(a.coefficient(gains.kp), e)
    step = a.mul(a.coefficient(gains.ki_per_s * period_s), e)
    return ((fmt.max_code - proportional) // step + 1) * period_s


def tracking_steady_state_v(gains: LawGains, error_v: float) -> float:
    """eq (9): Y_ss = Y_max + E / K_lim."""
    return gains.output_limit_v + error_v / gains.k_lim


def tracking_time_constant_s(gains: LawGains) -> float:
    """eq (7): the saturated tracking PI's time constant 1 / (Ki K_lim) (eq (6) of docs/decisions.md)."""
    return 1.0 / (gains.ki_per_s * gains.k_lim)


def tracking_discrete_time_constant_s(gains: LawGains, period_s: float) -> float:
    """The same for forward Euler at T: (1 - Ki K_lim T)^n = 1/e after n = -1 / ln(1 - Ki K_lim T) samples."""
    return -period_s / math.log(1.0 - gains.ki_per_s * gains.k_lim * period_s)


def tracking_dead_band_v(gains: LawGains, period_s: float, fmt: FixedPointFormat) -> float:
    """How far below eq (9) the 16-bit tracking PI may stop: its integrator's step floor(c t / 2^f) is zero
    for a tracked input t = e - K_lim (y - y') under D = ceil(2^f / c) codes (c: Ki T's coefficient), and
    y climbs to Y_ss from below, so it stops with t in [0, D - 1], y - y' in [(e - D + 1) / K_lim, e / K_lim];
    the product K_lim (y - y') is floored too, which can leave y one more code / K_lim lower. In volts:
    (D + 1) lsb / K_lim (0.147 V at Fig. 6's gains, docs/decisions.md)."""
    a = FixedPoint(fmt)
    codes = math.ceil((1 << fmt.coefficient_fraction_bits) / a.coefficient(gains.ki_per_s * period_s))
    return (codes + 1) * fmt.lsb_v / gains.k_lim


def pr_envelope_crossing_s(gains: LawGains, amplitude_v: float, level_v: float, period_s: float,
                           horizon_s: float) -> tuple[float, float]:
    """eq (14) with zero initial states and e = A sin(w t): y = Kp e + p = (Kp + Ki t / 2) A sin(w t); the
    first time |y| reaches ``level_v`` (on a grid of T / 20), and the tolerance: the crossing's shift when
    the envelope is off by the realisation's drift from eq (14), (|w_d - w| t + w T / 2) of it
    (tests/test_current_control.py), plus one sample. NaN if it does not within ``horizon_s``."""
    w, ki, kp = gains.resonant_rad_s, gains.ki_per_s, gains.kp
    t = np.arange(0.0, horizon_s, period_s / 20)
    envelope = (kp + ki * t / 2) * amplitude_v * np.abs(np.sin(w * t))
    w_d = math.acos(1 - (w * period_s) ** 2 / 2) / period_s
    drift = abs(w_d - w) * t + w * period_s / 2

    def first(values: np.ndarray) -> float:
        hit = np.flatnonzero(values >= level_v)
        return float(t[hit[0]]) if len(hit) else math.nan

    crossing = first(envelope)
    shifted = [first(envelope * (1 + drift)), first(envelope * (1 - drift))]
    return crossing, max(abs(s - crossing) for s in shifted) + period_s


def pr_gain_bound(omega_rad_s: float, resonant_rad_s: float, period_s: float) -> float:
    """The realisation (11)-(13)'s gain relative to eq (10)'s, within 1 +- this: (W T)^2 / 24 +
    (W T)^2 W^2 / (12 |w^2 - W^2|) (the Taylor terms; tests/test_current_control.py)."""
    wt = omega_rad_s * period_s
    return wt ** 2 / 24 + wt ** 2 * omega_rad_s ** 2 / (12 * abs(resonant_rad_s ** 2 - omega_rad_s ** 2))


def pr_phase_lead_deg(omega_rad_s: float, period_s: float) -> float:
    """The realisation's y at sample n is Kp e[n] + p[n+1]: half a sample ahead of eq (10), W T / 2."""
    return math.degrees(omega_rad_s * period_s / 2)


def p_loop_current_ratio(scenario, kp: float, omega_rad_s: float) -> complex:
    """I / I_ref of a proportional controller on the zero-order-held RL load with one period of command
    delay: z I = a I + (1 - a) / R V z^-1, V = K (I_ref - I), K = Kp (V per pu) / (A per pu) in ohm.
    Method 1 withdrawn is this loop (Fig. 9: y = Kp e)."""
    load, settings, period_s = scenario.load, scenario.controller, scenario.control_period_s
    k_ohm = kp * settings.scaling.voltage_base_v / settings.scaling.current_base_a
    a = math.exp(-period_s / load.time_constant_s)
    z = cmath.exp(1j * omega_rad_s * period_s)
    g = k_ohm * (1 - a) / load.resistance_ohm / (z * (z - a))
    return g / (1 + g)


def pr_loop_current_ratio(scenario, omega_rad_s: float, w_t: float | None = None) -> complex:
    """I / I_ref of the unsaturated PR loop (Fig. 13): the same loop as :func:`p_loop_current_ratio` with the
    realisation (11)-(13) for Kp (:func:`harness.analysis.ac.pr_response`, ``w_t`` the coefficient w T as the
    controller holds it). It resonates at w_d, not at w: a finite loop gain at w, so a small error remains."""
    from harness.analysis.ac import pr_response

    load, settings, period_s = scenario.load, scenario.controller, scenario.control_period_s
    gains = settings.gains
    controller = complex(pr_response(omega_rad_s, gains.kp, gains.ki_per_s, gains.resonant_rad_s, period_s, w_t))
    k_ohm = settings.scaling.voltage_base_v / settings.scaling.current_base_a
    a = math.exp(-period_s / load.time_constant_s)
    z = cmath.exp(1j * omega_rad_s * period_s)
    loop = controller * k_ohm * (1 - a) / load.resistance_ohm / (z * (z - a))
    return loop / (1 + loop)
