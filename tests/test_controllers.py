"""Tests of harness.controllers.speed: the anti-windup speed PI strategies and the pre-filter.

Reference values come from closed forms: the plain discrete PI, Ghoshal and John
eqs (7)-(9) for tracking, the steady state of the dead-zone law, Espina et al.
eq (10) for the pre-filter. Tolerances come from the discretisation:

* recursive summation of k floats is exact to about ``k * eps * sum|terms|``
  (Higham, Accuracy and Stability of Numerical Algorithms, sec. 4.2), which is
  what "same floats up to rounding" means below;
* forward Euler of ``dx/dt = -a (x - x')`` gives ``(1 - a Ts)^k`` for
  ``exp(-a k Ts)``; with ``h = a Ts`` their difference is
  ``exp(-h k) (1 - exp(-k (-ln(1 - h) - h)))
  <= exp(-h k) k h^2 / (2 (1 - h)) <= h / (2 e (1 - h))`` (largest at ``h k = 1``),
  i.e. ``a Ts / (2e)`` for small ``a Ts``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.controllers.speed import (
    STRATEGIES,
    PiGains,
    PreFilter,
    SpeedControllerSettings,
    SpeedLoopController,
    build_strategy,
)
from harness.controllers.speed.strategies import (
    Conditioned,
    DeadZone,
    IntegratorClamp,
    NoAntiWindup,
    Tracking,
    TrackingWithGain,
)

EPS = np.finfo(float).eps

# Espina et al.: speed PI of eq (7) (N.m s/rad, N.m/rad), torque limit of docs/design.md (N.m).
SPEED_GAINS = PiGains(kp_nm_s_per_rad=0.393, ki_nm_per_rad=123.0)
TORQUE_LIMIT_NM = 1.6
PERIOD_S = 1e-4  # 10 kHz, the paper-reproduction rate of docs/design.md

# Ghoshal and John, Fig. 6: e = 1.25, Kp = 1.33, Ki = 20.7, limits +-5 V, 10 kHz.
GJ_GAINS = PiGains(kp_nm_s_per_rad=1.33, ki_nm_per_rad=20.7)
GJ_LIMIT = 5.0
GJ_ERROR = 1.25

STRATEGY_NAMES = ("none", "clamp", "dead_zone", "conditioned", "tracking", "tracking_gain")
ANTI_WINDUP_NAMES = tuple(name for name in STRATEGY_NAMES if name != "none")


def settings(**overrides) -> SpeedControllerSettings:
    values = dict(gains=SPEED_GAINS, torque_limit_nm=TORQUE_LIMIT_NM, period_s=PERIOD_S)
    values.update(overrides)
    return SpeedControllerSettings(**values)


def run(strategy, errors):
    """Feed ``errors`` one sample at a time; arrays of outputs, unsaturated outputs, integrators, flags."""
    samples = [strategy.update(float(e)) for e in errors]
    return (
        np.array([s.output for s in samples]),
        np.array([s.unsaturated_output for s in samples]),
        np.array([s.integrator for s in samples]),
        np.array([s.saturated for s in samples]),
    )


def summation_atol(terms: np.ndarray) -> np.ndarray:
    """Rounding bound of the running sums sum_{j<k} terms[j], k = 0..n-1 (one rounding per product too)."""
    k = np.arange(terms.size)
    running_abs = np.concatenate([[0.0], np.cumsum(np.abs(terms))[:-1]])
    return 2 * (k + 2) * EPS * running_abs


# --- 1. unsaturated: every strategy is the plain discrete PI ---------------------------------

def small_errors(n: int = 2000) -> np.ndarray:
    """Zero-mean errors (rad/s) keeping Kp e and the integrator far inside every limit."""
    rng = np.random.default_rng(20240607)
    k = np.arange(n)
    return 0.5 * np.sin(2 * np.pi * k / 200) + rng.uniform(-0.5, 0.5, n)


def test_every_strategy_is_the_plain_pi_when_unsaturated():
    errors = small_errors()
    kp, ki = SPEED_GAINS.kp_nm_s_per_rad, SPEED_GAINS.ki_nm_per_rad
    terms = PERIOD_S * ki * errors
    integral = np.concatenate([[0.0], [math.fsum(terms[:k]) for k in range(1, errors.size)]])
    expected = kp * errors + integral
    atol = summation_atol(terms) + EPS * np.abs(kp * errors)
    outputs = {}
    for name in STRATEGY_NAMES:
        out, unsat, integ, sat = run(build_strategy(name, settings()), errors)
        assert not sat.any(), name
        assert np.array_equal(out, unsat), name
        assert np.all(np.abs(integ - integral) <= atol), name
        assert np.all(np.abs(out - expected) <= atol + EPS * np.abs(expected)), name
        outputs[name] = out
    # The test is meaningful: well inside the limits, yet the integral part is not negligible.
    assert np.max(np.abs(expected)) < 0.6 * TORQUE_LIMIT_NM
    assert np.max(np.abs(integral)) > 0.05
    for name in STRATEGY_NAMES:  # identical across strategies (up to the association of Ts*Ki*e)
        assert np.all(np.abs(outputs[name] - outputs["none"]) <= 2 * atol + 2 * EPS * np.abs(expected)), name


# --- 2. none winds up ------------------------------------------------------------------------

@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_none_winds_up_linearly_without_bound(sign):
    error = sign * 100.0  # rad/s: Kp E = 39 N.m, far beyond the 1.6 N.m limit
    n = 20000  # 2 s
    out, unsat, integ, sat = run(NoAntiWindup(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S), np.full(n, error))
    k = np.arange(n)
    exact = k * PERIOD_S * SPEED_GAINS.ki_nm_per_rad * error
    # Repeated addition of the same term: relative error <= (k + 1) eps.
    assert np.all(np.abs(integ - exact) <= (k + 1) * EPS * np.abs(exact))
    assert np.all(out == sign * TORQUE_LIMIT_NM)
    assert sat.all()
    assert np.array_equal(unsat, SPEED_GAINS.kp_nm_s_per_rad * error + integ)
    assert abs(integ[-1]) > 10_000 * TORQUE_LIMIT_NM  # wound up: Ki E t = 24600 N.m at 2 s


# --- 3. clamp --------------------------------------------------------------------------------

@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize(("integrator_limit", "expected_limit"), [(None, TORQUE_LIMIT_NM), (0.5, 0.5), (3.0, 3.0)])
def test_clamp_bounds_the_integrator(integrator_limit, expected_limit, sign):
    error = sign * 2.0  # Ts Ki E = 0.025 N.m a sample: tens of samples to the limit
    strategy = IntegratorClamp(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S, integrator_limit=integrator_limit)
    assert strategy.integrator_limit == expected_limit
    out, _, integ, _ = run(strategy, np.full(2000, error))
    assert np.max(np.abs(integ)) <= expected_limit
    assert integ[-1] == sign * expected_limit  # reaches its limit and stays there
    # Below the limit it is the free integrator (the clamp ignores the output saturation).
    k = np.arange(integ.size)
    free = k * PERIOD_S * SPEED_GAINS.ki_nm_per_rad * error
    below = np.abs(free) < expected_limit
    assert below.sum() > 10
    assert np.all(np.abs(integ[below] - free[below]) <= (k[below] + 1) * EPS * np.abs(free[below]))
    assert np.all(np.abs(out) <= TORQUE_LIMIT_NM)


# --- 4. conditioned (eq (12)) ----------------------------------------------------------------

@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_conditioned_holds_while_saturated_and_resumes(sign):
    ts_ki = PERIOD_S * SPEED_GAINS.ki_nm_per_rad
    # 2 rad/s: Kp e = 0.79 N.m, so the integrator must grow for ~33 samples before saturating.
    ramp, hold, release = sign * 2.0, sign * 2.0, sign * 0.5
    strategy = Conditioned(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S)
    _, _, integ1, sat1 = run(strategy, np.full(1000, ramp))
    first = int(np.argmax(sat1))
    assert 10 < first < 100 and sat1[first:].all() and not sat1[:first].any()
    held = integ1[first]
    assert np.all(integ1[first:] == held)  # constant to the bit, eq (12)
    # Held value: one step beyond what saturated, no more.
    assert abs(SPEED_GAINS.kp_nm_s_per_rad * ramp + held) > TORQUE_LIMIT_NM
    assert abs(SPEED_GAINS.kp_nm_s_per_rad * ramp + held - ts_ki * ramp) <= TORQUE_LIMIT_NM
    # Still saturated (same error): still held.
    _, _, integ2, sat2 = run(strategy, np.full(50, hold))
    assert sat2.all() and np.all(integ2 == held) and strategy.integrator == held
    # A smaller error takes the output out of saturation: the integrator integrates again.
    assert abs(SPEED_GAINS.kp_nm_s_per_rad * release + held) < TORQUE_LIMIT_NM
    _, _, integ3, sat3 = run(strategy, np.full(5, release))
    assert not sat3.any()
    k = np.arange(5)
    expected = held + k * ts_ki * release
    assert np.all(np.abs(integ3 - expected) <= (k + 2) * EPS * np.abs(expected))
    assert strategy.integrator != held


# --- 5. tracking: Ghoshal and John eqs (7)-(9) -----------------------------------------------

def tracking_cases():
    """(id, strategy, K_lim, E, X0) with K_lim = 1 / (Ki T_t) of the strategy's time constant."""
    ki = GJ_GAINS.ki_nm_per_rad
    gj = (GJ_GAINS, GJ_LIMIT, PERIOD_S)
    return [
        ("tracking-default-Klim1-from-below", Tracking(*gj), 1.0, GJ_ERROR, 4.0),
        ("tracking-default-Klim1-from-above", Tracking(*gj), 1.0, GJ_ERROR, 20.0),
        ("tracking-Tt10ms", Tracking(*gj, tracking_time_constant_s=0.01), 1 / (ki * 0.01), GJ_ERROR, 4.0),
        ("tracking-Tt1ms", Tracking(*gj, tracking_time_constant_s=1e-3), 1 / (ki * 1e-3), GJ_ERROR, 10.0),
        ("tracking_gain-G1", TrackingWithGain(*gj, gain=1.0), 1.0, GJ_ERROR, 4.0),
        ("tracking_gain-G0.5", TrackingWithGain(*gj, gain=0.5), 0.5, GJ_ERROR, 4.0),
        ("tracking_gain-G0.2", TrackingWithGain(*gj, gain=0.2), 0.2, GJ_ERROR, 4.0),
        ("tracking_gain-G0.2-Tt10ms", TrackingWithGain(*gj, gain=0.2, tracking_time_constant_s=0.01),
         0.2 / (ki * 0.01), GJ_ERROR, 4.0),
        ("tracking-espina-speed-pi", Tracking(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S), 1.0, 10.0, 0.0),
        ("tracking_gain-espina-speed-pi",
         TrackingWithGain(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S, gain=0.5), 0.5, 10.0, 0.0),
    ]


TRACKING_CASES = tracking_cases()


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize(("strategy", "k_lim", "error", "x0"), [c[1:] for c in TRACKING_CASES],
                         ids=[c[0] for c in TRACKING_CASES])
def test_tracking_follows_ghoshal_john_closed_form(strategy, k_lim, error, x0, sign):
    kp, ki = strategy.gains.kp_nm_s_per_rad, strategy.gains.ki_nm_per_rad
    y_max, e, big_x0 = sign * strategy.output_limit, sign * error, sign * x0
    assert math.isclose(1 / (ki * strategy.tracking_time_constant_s), k_lim, rel_tol=1e-12)
    a = ki * k_lim  # 1/s, the decay rate of eq (7)
    h = a * PERIOD_S
    x_ss = e / k_lim + y_max - kp * e  # eq (7)'s constant term
    amp = big_x0 - x_ss
    y_ss = y_max + e / k_lim  # eq (9)
    n = math.ceil(8 / h)  # 8 time constants, through the Euler error's peak at k = 1/h
    strategy.reset(big_x0)
    out, unsat, integ, sat = run(strategy, np.full(n, e))
    k = np.arange(n)
    # Saturated throughout, so eq (4) holds at every sample.
    assert sat.all() and np.all(out == y_max)

    # Discrete form, exact up to rounding: per-step rounding ~ 4 eps max|x|, contracted by (1 - h),
    # sums to <= 4 eps max|x| / h; (1 - h)^k in the reference adds k eps |A|.
    scale = max(abs(big_x0), abs(x_ss), abs(kp * e), abs(y_max))
    discrete = x_ss + amp * (1 - h) ** k
    assert np.all(np.abs(integ - discrete) <= 8 * EPS * scale / h + (k + 1) * EPS * abs(amp))

    # Continuous closed form, eq (7) and (8), within forward Euler's error |A| h / (2e (1 - h)).
    t = k * PERIOD_S
    continuous_x = amp * np.exp(-a * t) + x_ss
    euler_atol = abs(amp) * h / (2 * math.e * (1 - h)) + 8 * EPS * scale / h
    assert np.max(np.abs(integ - continuous_x)) <= euler_atol
    continuous_y = amp * np.exp(-a * t) + y_ss
    assert np.max(np.abs(unsat - continuous_y)) <= euler_atol + 4 * EPS * scale
    # The Euler error is real (the bound is not vacuous): it peaks near half the bound.
    assert np.max(np.abs(integ - continuous_x)) >= 0.4 * abs(amp) * h / (2 * math.e)

    # Eq (9): y -> Y_ss = Ymax + E / K_lim.
    assert abs(unsat[-1] - y_ss) <= abs(amp) * math.exp(-a * t[-1]) + euler_atol


# --- 6. dead zone ----------------------------------------------------------------------------

DEAD_ZONE_CASES = [  # (period, dead_zone_limit, feedback_gain, error), Ts Ki G_dz > 2 in each
    (1e-3, None, None, 10.0),  # defaults: limit 1.6 N.m, G_dz = Ki; Ts Ki G_dz = 15
    (2e-3, 0.5, 10.0, 10.0),   # Ts Ki G_dz = 2.46
    (1e-4, None, 2000.0, 30.0),  # Ts Ki G_dz = 24.6 at 10 kHz
]


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize(("period_s", "dz_limit", "dz_gain", "error"), DEAD_ZONE_CASES)
def test_dead_zone_converges_to_its_steady_state_without_overshoot(period_s, dz_limit, dz_gain, error, sign):
    strategy = DeadZone(SPEED_GAINS, TORQUE_LIMIT_NM, period_s, dead_zone_limit=dz_limit, feedback_gain=dz_gain)
    limit = TORQUE_LIMIT_NM if dz_limit is None else dz_limit
    g_dz = SPEED_GAINS.ki_nm_per_rad if dz_gain is None else dz_gain
    assert strategy.dead_zone_limit == limit and strategy.feedback_gain == g_dz
    leak = period_s * SPEED_GAINS.ki_nm_per_rad * g_dz
    assert leak > 2  # explicit Euler of dI/dt = -Ki G_dz I is unstable here ...
    explicit = [0.0]
    for _ in range(50):
        explicit.append(explicit[-1] * (1 - leak) + period_s * SPEED_GAINS.ki_nm_per_rad * error)
    assert abs(explicit[-1]) > 1e6 * error / g_dz  # ... so this test can tell the two apart

    e = sign * error
    steady_excess = error / g_dz  # dI/dt = Ki (e - G_dz dz(I)) = 0
    n = 400
    for start in (0.0, sign * (limit + 5 * steady_excess)):  # from inside, and from beyond the steady state
        strategy.reset(start)
        _, _, integ, _ = run(strategy, np.full(n, e))
        excess = sign * integ - limit  # > 0 beyond the dead-zone limit
        # Monotone towards the steady state, and never past it.
        steps = np.diff(sign * integ)
        if start == 0.0:
            assert np.all(steps >= 0) and np.all(excess <= steady_excess * (1 + 1e-12))
        else:
            assert np.all(steps <= 0) and np.all(excess >= steady_excess * (1 - 1e-12))
        assert math.isclose(excess[-1], steady_excess, rel_tol=1e-9)


def test_dead_zone_is_the_plain_integrator_inside_its_limit():
    # Large enough to saturate the output (Kp E = 3.9 N.m): the dead zone ignores the saturation.
    error = 10.0
    none = NoAntiWindup(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S)
    dead = DeadZone(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S)
    _, _, free, _ = run(none, np.full(40, error))
    _, _, integ, sat = run(dead, np.full(40, error))
    inside = np.abs(free) <= dead.dead_zone_limit
    assert sat.all() and 5 < inside.sum() < 40
    assert np.array_equal(integ[inside], free[inside])
    assert np.all(integ[~inside] < free[~inside])  # the leak acts beyond the limit


# --- 7. invalid parameters -------------------------------------------------------------------

BAD_NUMBERS = [0.0, -1.0, math.nan, math.inf]


@pytest.mark.parametrize("value", BAD_NUMBERS)
@pytest.mark.parametrize("field", ["kp_nm_s_per_rad", "ki_nm_per_rad"])
def test_gains_must_be_positive(field, value):
    good = dict(kp_nm_s_per_rad=0.393, ki_nm_per_rad=123.0)
    with pytest.raises(ValueError, match=field):
        PiGains(**{**good, field: value})


@pytest.mark.parametrize("cls", [STRATEGIES[name] for name in STRATEGY_NAMES])
@pytest.mark.parametrize("value", BAD_NUMBERS)
@pytest.mark.parametrize("field", ["output_limit", "period_s"])
def test_limit_and_period_must_be_positive(cls, field, value):
    args = dict(gains=SPEED_GAINS, output_limit=TORQUE_LIMIT_NM, period_s=PERIOD_S)
    with pytest.raises(ValueError, match=field):
        cls(**{**args, field: value})


STRATEGY_PARAMETERS = [
    (IntegratorClamp, "integrator_limit", "integrator_limit"),
    (DeadZone, "dead_zone_limit", "dead_zone_limit"),
    (DeadZone, "feedback_gain", "feedback_gain"),
    (Tracking, "tracking_time_constant_s", "tracking_time_constant_s"),
    (TrackingWithGain, "tracking_time_constant_s", "tracking_time_constant_s"),
]


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
@pytest.mark.parametrize(("cls", "keyword", "message"), STRATEGY_PARAMETERS)
def test_strategy_parameters_must_be_positive(cls, keyword, message, value):
    with pytest.raises(ValueError, match=message):
        cls(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S, **{keyword: value})


@pytest.mark.parametrize("gain", [0.0, -0.5, 1.0 + 1e-9, 2.0, math.nan])
def test_tracking_gain_must_be_in_zero_one(gain):
    with pytest.raises(ValueError, match=r"tracking gain G must be in \(0, 1\]"):
        TrackingWithGain(SPEED_GAINS, TORQUE_LIMIT_NM, PERIOD_S, gain=gain)
    with pytest.raises(ValueError, match="tracking gain G"):
        build_strategy("tracking_gain", settings(tracking_gain=gain))


@pytest.mark.parametrize("name", ["pi_limited", "Tracking", "", "tracking-gain"])
def test_unknown_strategy_lists_the_allowed_names(name):
    with pytest.raises(ValueError, match="unknown strategy") as info:
        build_strategy(name, settings())
    for allowed in STRATEGY_NAMES:
        assert allowed in str(info.value)
    with pytest.raises(ValueError, match="unknown strategy"):
        SpeedLoopController.from_settings(name, settings())


# --- 8. pre-filter (eq (10)) -----------------------------------------------------------------

@pytest.mark.parametrize("start", [0.0, 50.0, -33.3])
@pytest.mark.parametrize("period_s", [1e-4, 1e-3])
def test_prefilter_step_is_the_sampled_first_order_response(period_s, start):
    target = 100.0
    prefilter = PreFilter(SPEED_GAINS, period_s)
    tau = SPEED_GAINS.kp_nm_s_per_rad / SPEED_GAINS.ki_nm_per_rad  # eq (10): 3.2 ms
    assert prefilter.time_constant_s == tau
    prefilter.reset(start)
    n = math.ceil(10 * tau / period_s)
    y = np.array([prefilter.update(target) for _ in range(n)])
    k = np.arange(1, n + 1)  # the k-th update returns the value at t = k Ts after the step
    expected = target + (start - target) * np.exp(-k * period_s / tau)
    # Exact ZOH discretisation: only rounding, growing at most like k eps |step|.
    assert np.all(np.abs(y - expected) <= 1e-12 * max(abs(target), abs(start)))
    assert np.all(np.diff(y) > 0)


def test_disabled_prefilter_passes_the_reference_through():
    prefilter = PreFilter(SPEED_GAINS, PERIOD_S, enabled=False)
    references = [0.0, 100.0, 100.0, -33.3, 7.5, 7.5]
    assert [prefilter.update(r) for r in references] == references
    prefilter.reset(12.0)
    assert prefilter.update(-4.0) == -4.0


# --- 9. SpeedLoopController ------------------------------------------------------------------

def test_strategy_registry_names_and_ids():
    assert tuple(STRATEGIES) == STRATEGY_NAMES
    assert all(cls.name == name for name, cls in STRATEGIES.items())
    assert sorted(cls.telemetry_id for cls in STRATEGIES.values()) == list(range(len(STRATEGY_NAMES)))


CUSTOM = dict(clamp_limit_nm=0.7, dead_zone_limit_nm=0.9, dead_zone_gain=50.0,
              tracking_time_constant_s=2e-3, tracking_gain=0.25)
EXPECTED_ATTRIBUTES = {  # (defaults, custom)
    "none": ({}, {}),
    "clamp": ({"integrator_limit": TORQUE_LIMIT_NM}, {"integrator_limit": 0.7}),
    "dead_zone": ({"dead_zone_limit": TORQUE_LIMIT_NM, "feedback_gain": 123.0},
                  {"dead_zone_limit": 0.9, "feedback_gain": 50.0}),
    "conditioned": ({}, {}),
    "tracking": ({"tracking_time_constant_s": 1 / 123.0}, {"tracking_time_constant_s": 2e-3}),
    "tracking_gain": ({"tracking_time_constant_s": 1 / 123.0 / 0.5, "gain": 0.5},
                      {"tracking_time_constant_s": 2e-3 / 0.25, "gain": 0.25}),
}


@pytest.mark.parametrize("custom", [False, True], ids=["defaults", "custom"])
@pytest.mark.parametrize("name", STRATEGY_NAMES)
def test_from_settings_builds_each_strategy(name, custom):
    prefilter_on = not custom
    config = settings(prefilter=prefilter_on, **(CUSTOM if custom else {}))
    controller = SpeedLoopController.from_settings(name, config)
    strategy = controller.strategy
    assert type(strategy) is STRATEGIES[name] and strategy.name == name
    assert strategy.gains == SPEED_GAINS
    assert strategy.output_limit == TORQUE_LIMIT_NM and strategy.period_s == PERIOD_S
    for attribute, value in EXPECTED_ATTRIBUTES[name][custom].items():
        assert math.isclose(getattr(strategy, attribute), value, rel_tol=1e-15), attribute
    assert controller.prefilter.enabled is prefilter_on
    assert controller.prefilter.time_constant_s == SPEED_GAINS.kp_nm_s_per_rad / SPEED_GAINS.ki_nm_per_rad


@pytest.mark.parametrize("name", STRATEGY_NAMES)
def test_reset_clears_the_integrator_and_sets_the_prefilter(name):
    controller = SpeedLoopController.from_settings(name, settings())
    for _ in range(300):
        controller.update(100.0, 0.0)
    assert controller.strategy.integrator != 0.0 and controller.prefilter.output != 0.0
    controller.reset(42.0)
    assert controller.strategy.integrator == 0.0
    assert controller.prefilter.output == 42.0
    # At rest on the reset reference: zero error, zero output, nothing integrates.
    sample = controller.update(42.0, 42.0)
    assert sample.output == 0.0 and sample.integrator == 0.0 and not sample.saturated
    controller.reset()
    assert controller.strategy.integrator == 0.0 and controller.prefilter.output == 0.0


# --- 10. closed loop: torque-limited inertia, 0 -> 100 rad/s ---------------------------------

INERTIA_KG_M2 = 0.8e-3   # Table I
FRICTION_NM_S = 5e-5     # docs/design.md (Table I's 0.05 read as a misprint)
STEP_RAD_S = 100.0
HORIZON_S = 0.3


def closed_loop_overshoot(name: str, **overrides) -> tuple[float, float]:
    """(overshoot, final speed) in rad/s of the 0 -> 100 rad/s step, one sample of command delay.

    The plant J dw/dt = T - B w is integrated exactly over each period (torque held),
    T clipped to the torque limit; the command computed at sample k acts from k + 1.
    """
    controller = SpeedLoopController.from_settings(name, settings(**overrides))
    decay = math.exp(-FRICTION_NM_S * PERIOD_S / INERTIA_KG_M2)
    speed, pending_torque, peak = 0.0, 0.0, 0.0
    for _ in range(round(HORIZON_S / PERIOD_S)):
        command = controller.update(STEP_RAD_S, speed).output
        torque = min(max(pending_torque, -TORQUE_LIMIT_NM), TORQUE_LIMIT_NM)
        speed = speed * decay + (1 - decay) * torque / FRICTION_NM_S
        pending_torque = command
        peak = max(peak, speed)
    return peak - STEP_RAD_S, speed


# T_t = 1 ms (K_lim = 8.1) for the tracking strategies: with the default T_t = 1/Ki = 8.1 ms
# (eq (13) read literally, K_lim = 1) their overshoot is ~11 and ~24 rad/s, not Table II's
# 1.2 and 4 rad/s; see test_tracking_overshoot_depends_on_its_time_constant_and_gain.
FAST_TRACKING = dict(tracking_time_constant_s=1e-3)


def test_none_overshoots_far_more_than_every_anti_windup_strategy():
    none_overshoot, _ = closed_loop_overshoot("none")
    anti_windup = {name: closed_loop_overshoot(name, **FAST_TRACKING) for name in ANTI_WINDUP_NAMES}
    assert none_overshoot > 20.0  # tens of rad/s
    for name, (overshoot, final_speed) in anti_windup.items():
        assert 0.0 < overshoot < 5.0, name  # a few rad/s (Espina et al. Table II: 0.8 ... 4)
        assert abs(final_speed - STEP_RAD_S) < 0.05, name  # settled (0.5 % band is 0.5 rad/s)
    worst = max(overshoot for overshoot, _ in anti_windup.values())
    assert none_overshoot > 5 * worst


def test_tracking_overshoot_depends_on_its_time_constant_and_gain():
    none_overshoot, _ = closed_loop_overshoot("none")
    # Larger G (eq (14)) or a shorter T_t means less overshoot ("increasing the gain G ... decrease the overshoot").
    series = [
        closed_loop_overshoot("tracking_gain", tracking_gain=0.25)[0],
        closed_loop_overshoot("tracking_gain", tracking_gain=0.5)[0],
        closed_loop_overshoot("tracking")[0],  # = G = 1
        closed_loop_overshoot("tracking", tracking_time_constant_s=1e-3)[0],
    ]
    assert all(a > b for a, b in zip(series, series[1:]))
    assert series[0] < none_overshoot / 2  # even the weakest tracking still limits windup
