"""The bench's sampled speed loop against an independent discrete-time model (issue 15 item 5).

The model, written here from the paper's equations and nothing of the bench's arithmetic:

* the drive in its linear range, on the q axis (id = 0): the current PI of eq (5) on eq (2) with its back
  EMF, the torque of eq (3), the shaft of eq (6); continuous state (iq, the current PI's integrator, w),
  discretised exactly with a zero-order hold at the control period (``scipy.linalg.expm`` of the augmented
  matrix);
* the speed PI of eq (7), forward Euler (u[k] = Kp e[k] + I[k], I[k+1] = I[k] + Ts Ki e[k]), behind the
  pre-filter of eq (10) discretised step-invariantly;
* the command of tick k applied over [k + d, k + d + 1) (d = 0: over [k, k + 1)).

The bench's run is its ``none`` strategy with the torque limit out of reach (``linear_overrides`` of the
study: a 5 rad/s step, 5 N.m), through the real lockstep loop on python-can's virtual bus. The tolerance is
the sum of what separates the two, each term computed for the case at hand (``tolerance``):

* the speed in Feedback, rounded to Speed's scale (1 mrad/s, from the DBC): at most half of it at each
  sample, which reaches the speed through the loop's response to a measurement error; bounded by that
  response's l1 norm times the half scale;
* the torque command rounded to TorqueRef's scale (1e-5 N.m): the same, through the response to the
  command;
* the plant's sub-stepping: classic RK4 at h = Ts / ceil(Ts / 100 us) (the preset's ``max_substep_s``)
  is, on a linear system with a held input, exactly the fourth-order Taylor polynomial of the transition;
  the model run with that polynomial instead of ``expm`` gives the sub-stepping's share, which is added;
* what the q-axis model leaves out: eq (1)'s Lq w_e iq drives id, which feeds eq (3)'s reluctance torque
  (Ld - Lq) id iq and eq (2)'s Ld w_e id; both are bounded with the bench's own trace (max |id|, |iq|,
  |w|) through the loop's response to a torque and a voltage disturbance held over a period.
"""

from __future__ import annotations

import math

import cantools
import numpy as np
import pytest
from scipy.linalg import expm

from harness import resources
from harness.api import Bench, load_scenario
from harness.reproduce.espina_sampling import (
    DELAYS,
    LINEAR_STEP_RAD_S,
    LINEAR_TORQUE_LIMIT_NM,
    PERIODS_S,
    RETUNED,
    TABLE2,
    continuous_overshoot_pct,
    linear_overrides,
    predicted_exit_rad_s,
    saturation_exit,
    tracking_ratio,
)

pytestmark = pytest.mark.bus

DURATION_S = 0.2          # the slowest stable case (1 ms, d = 1, |z| = 0.97) has decayed to 1e-4 of its peak
#: (period, delay) whose sampled loop is unstable with eq (7)'s gains (the model's spectral radius > 1):
#: compared over the ticks before anything leaves the linear range, on a step small enough to give it room
#: (the oscillation grows about 3x a period at first at 2 ms, and a 5 rad/s step reaches the converter's
#: limit in 5 periods)
UNSTABLE = {(1e-3, 2), (2e-3, 1), (2e-3, 2)}
UNSTABLE_STEP_RAD_S = 0.1


def _scale(message: str, signal: str) -> float:
    db = cantools.database.load_file(str(resources.dbc_path()))
    return db.get_message_by_name(message).get_signal_by_name(signal).scale


class Loop:
    """The sampled loop of the module docstring for one scenario, period and delay."""

    def __init__(self, scenario, period_s: float, delay: int, rk4_substeps: int | None = None) -> None:
        motor, current = scenario.plant.motor, scenario.plant.current_loop
        self.period_s, self.delay = period_s, delay
        self.kt = 1.5 * motor.pole_pairs * motor.magnet_flux_wb                      # eq (3), id = 0
        lq, r, j, b = motor.q_inductance_h, motor.stator_resistance_ohm, motor.inertia_kg_m2, motor.viscous_friction_nm_s
        kpi, kii = current.kp_v_per_a, current.ki_v_per_a_s
        emf = motor.magnet_flux_wb * motor.pole_pairs
        # x = (iq, current PI integrator, w); inputs: iq*, a torque on the shaft, a voltage on the q axis
        a = np.array([[-(kpi + r) / lq, 1 / lq, -emf / lq],   # eq (2) with vq = Kpi (iq* - iq) + xq
                      [-kii, 0.0, 0.0],                          # the current PI's integrator, eq (5)
                      [self.kt / j, 0.0, -b / j]])               # eq (6)
        inputs = np.array([[kpi / lq, 0.0, 1 / lq], [kii, 0.0, 0.0], [0.0, 1 / j, 0.0]])
        if rk4_substeps is None:
            augmented = np.zeros((6, 6))
            augmented[:3, :3], augmented[:3, 3:] = a * period_s, inputs * period_s
            held = expm(augmented)
            self.phi, self.gamma = held[:3, :3], held[:3, 3:]
        else:  # classic RK4 on x' = A x + B u with u held: the Taylor polynomials of degree 4 and 3
            h = period_s / rk4_substeps
            ah = a * h
            terms = [np.eye(3)]
            for n in range(1, 5):
                terms.append(terms[-1] @ ah / n)
            step_phi = sum(terms)
            step_gamma = h * sum(terms[n] / (n + 1) for n in range(4)) @ inputs
            self.phi, self.gamma = np.eye(3), np.zeros((3, 3))
            for _ in range(rk4_substeps):
                self.phi, self.gamma = step_phi @ self.phi, step_phi @ self.gamma + step_gamma
        gains = scenario.controller.gains
        self.kp, self.ki = gains.kp_nm_s_per_rad, gains.ki_nm_per_rad
        self.alpha = 1.0 - math.exp(-period_s * self.ki / self.kp)    # eq (10), tau = Kp/Ki, step-invariant

    def run(self, ticks: int, step_rad_s: float = 0.0, speed_error: np.ndarray | None = None,
            command_error: np.ndarray | None = None, torque_nm: np.ndarray | None = None,
            voltage_v: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(w at each tick, the torque applied over each period) for a step of ``step_rad_s`` at t = 0,
        with optional additive errors: on the measured speed, on the command, and disturbances (a torque on
        the shaft, a voltage on the q axis) held over each period."""
        zero = np.zeros(ticks)
        speed_error = zero if speed_error is None else speed_error
        command_error = zero if command_error is None else command_error
        torque_nm = zero if torque_nm is None else torque_nm
        voltage_v = zero if voltage_v is None else voltage_v
        x = np.zeros(3)
        filtered = integrator = 0.0
        pending = [0.0] * self.delay
        speed, applied = np.empty(ticks), np.empty(ticks)
        for k in range(ticks):
            speed[k] = x[2]
            filtered += self.alpha * (step_rad_s - filtered)
            error = filtered - (x[2] + speed_error[k])
            command = self.kp * error + integrator + command_error[k]
            integrator += self.period_s * self.ki * error
            pending.append(command)
            applied[k] = pending.pop(0)
            x = self.phi @ x + self.gamma @ np.array([applied[k] / self.kt, torque_nm[k], voltage_v[k]])
        return speed, applied

    def pulse_response(self, ticks: int, input_name: str) -> np.ndarray:
        """The speed's response over ``ticks`` to a unit error (or disturbance) at tick 0."""
        pulse = np.zeros(ticks)
        pulse[0] = 1.0
        response, _ = self.run(ticks, **{input_name: pulse})
        return response

    def l1(self, ticks: int, input_name: str) -> float:
        """The l1 norm over ``ticks`` of :meth:`pulse_response`: the largest speed deviation an error of that
        input bounded by 1 at every tick can make (superposition)."""
        return float(np.abs(self.pulse_response(ticks, input_name)).sum())

    def bound(self, ticks: int, input_name: str, magnitude: np.ndarray) -> float:
        """The largest speed deviation over ``ticks`` an error of that input bounded by ``magnitude[k]`` at
        each tick k can make: max over n of sum_j |g[n - j]| magnitude[j]."""
        response = np.abs(self.pulse_response(ticks, input_name))
        return float(np.convolve(response, magnitude[:ticks])[:ticks].max())

    def spectral_radius(self) -> float:
        """The largest |z| of the closed loop (state: plant, PI integrator, the delay line)."""
        n = 4 + self.delay
        f = np.zeros((n, n))
        command = np.zeros(n)
        command[2], command[3] = -self.kp, 1.0               # u = Kp (0 - w) + I
        b = self.gamma[:, 0] / self.kt
        f[:3, :3] = self.phi
        f[:3] += np.outer(b, command) if self.delay == 0 else np.outer(b, np.eye(n)[4])
        f[3] = np.eye(n)[3] - self.period_s * self.ki * np.eye(n)[2]
        for i in range(self.delay - 1):
            f[4 + i, 5 + i] = 1.0
        if self.delay:
            f[3 + self.delay] = command
        return float(max(abs(np.linalg.eigvals(f))))


def tolerance(loop: Loop, scenario, ticks: int, trace, step_rad_s: float) -> float:
    """The bound of the module docstring, in rad/s, on |w_bench - w_model| over ``ticks``."""
    motor = scenario.plant.motor
    speed_half = _scale("Feedback", "Speed") / 2
    torque_half = _scale("Command", "TorqueRef") / 2
    quantisation = loop.l1(ticks, "speed_error") * speed_half + loop.l1(ticks, "command_error") * torque_half
    substeps = max(1, math.ceil(loop.period_s / scenario.plant.integration.max_substep_s - 1e-9))
    exact, _ = loop.run(ticks, step_rad_s)
    rk4, _ = Loop(scenario, loop.period_s, loop.delay, rk4_substeps=substeps).run(ticks, step_rad_s)
    substepping = float(np.abs(rk4 - exact).max())
    # over period k, each term at its larger value of ticks k and k + 1, doubled for a peak between them
    id_a, iq_a, w = (_over_period(np.abs(trace[c][:ticks + 1])) for c in ("id_a", "iq_a", "speed_rad_s"))
    reluctance_nm = 1.5 * motor.pole_pairs * abs(motor.d_inductance_h - motor.q_inductance_h) * id_a * iq_a
    cross_v = motor.d_inductance_h * motor.pole_pairs * w * id_a
    d_axis = 2 * (loop.bound(ticks, "torque_nm", reluctance_nm) + loop.bound(ticks, "voltage_v", cross_v))
    return quantisation + substepping + d_axis + 1e-9


def _over_period(values: np.ndarray) -> np.ndarray:
    """max(values[k], values[k + 1]) for each period k (the last tick has no period: itself)."""
    return np.maximum(values, np.append(values[1:], values[-1:]))


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return Bench(tmp_path_factory.mktemp("sampling"), rrd=False, page=False)


def _linear_run(bench, period_s: float, delay: int, step_rad_s: float = LINEAR_STEP_RAD_S):
    scenario = load_scenario(TABLE2, linear_overrides(period_s, delay, DURATION_S, step_rad_s))
    return scenario, bench.run(scenario, "none")


@pytest.mark.parametrize("delay", DELAYS)
@pytest.mark.parametrize("period_s", PERIODS_S)
def test_the_linear_loop_is_the_discrete_model(bench, period_s, delay):
    """Every sampled speed of the bench's linear run is the exact ZOH model's within the tolerance; where
    the model is stable, so is the overshoot; where it is not, the comparison runs while both stay linear."""
    unstable = (period_s, delay) in UNSTABLE
    step_rad_s = UNSTABLE_STEP_RAD_S if unstable else LINEAR_STEP_RAD_S
    scenario, result = _linear_run(bench, period_s, delay, step_rad_s)
    assert result.complete
    loop = Loop(scenario, period_s, delay)
    assert (loop.spectral_radius() > 1) == unstable
    trace = result.trace
    speed = trace["speed_rad_s"]
    assert len(speed) == scenario.periods + 1  # ticks 0 .. periods: the last row is the state at the end
    model, _ = loop.run(len(speed), step_rad_s)
    if unstable:
        # the state at tick k is made by the periods before k: linear up to the first period [k, k + 1) in
        # which the converter's limit or the torque limit acts
        nonlinear = (trace["voltage_limited_s"] > 0) | (np.abs(trace["torque_applied_nm"]) >= LINEAR_TORQUE_LIMIT_NM)
        ticks = int(np.argmax(nonlinear)) + 1 if nonlinear.any() else len(speed)
        assert ticks >= 8, f"only {ticks} linear ticks"
        assert abs(speed[ticks - 1]) > 10 * step_rad_s  # it has grown: the comparison covers the divergence
    else:
        assert result.fault is None
        assert float(result.scores.voltage_limited_time_s) == 0.0
        assert float(result.scores.torque_limited_time_s) == 0.0
        ticks = len(speed)
    bound = tolerance(loop, scenario, ticks, trace, step_rad_s)
    deviation = float(np.abs(speed[:ticks] - model[:ticks]).max())
    assert deviation <= bound, f"{period_s * 1e6:.0f} us, d = {delay}: {deviation:.3g} rad/s > {bound:.3g}"
    # the tolerance has power: the neighbouring delay's model is far outside it
    other, _ = Loop(scenario, period_s, delay + 1).run(ticks, step_rad_s)
    assert float(np.abs(speed[:ticks] - other).max()) > 3 * bound
    if not unstable:
        model_pct = 100 * (model.max() - step_rad_s) / step_rad_s
        assert abs(float(result.scores.overshoot_pct) - model_pct) <= 100 * bound / step_rad_s


def test_ten_khz_is_the_s_domain_loop():
    """The model against the s-domain closed form (eq (8) with the bench's B, the study's
    ``continuous_overshoot_pct``): at 100 us with one period of delay the sampled loop's M_p is eq (8)'s
    within a tenth of it, which is what lets Table II's scenario stand for the paper's continuous simulation
    (docs/design.md, "The control period"); at 1 ms it is more than five times eq (8)'s, Section VII's
    point. (The band is the claim tested, not a derived tolerance: eq (8) leaves out the current loop, whose
    lag of about 2 zeta / wn = 0.9 ms (eq (5)) the model keeps.)"""
    scenario = load_scenario(TABLE2, linear_overrides(100e-6, 1, DURATION_S))
    motor, gains = scenario.plant.motor, scenario.controller.gains
    s_domain = continuous_overshoot_pct(gains.kp_nm_s_per_rad, gains.ki_nm_per_rad, motor.inertia_kg_m2,
                                        motor.viscous_friction_nm_s)
    assert s_domain == pytest.approx(8.0, abs=0.05)  # zeta = (B + Kp) / (2 sqrt(Ki J)) = 0.626
    model, _ = Loop(scenario, 100e-6, 1).run(scenario.periods + 1, LINEAR_STEP_RAD_S)
    model_pct = 100 * (model.max() - LINEAR_STEP_RAD_S) / LINEAR_STEP_RAD_S
    assert abs(model_pct - s_domain) < 0.1 * s_domain
    slow, _ = Loop(scenario, 1e-3, 1).run(round(DURATION_S / 1e-3) + 1, LINEAR_STEP_RAD_S)
    assert 100 * (slow.max() - LINEAR_STEP_RAD_S) / LINEAR_STEP_RAD_S > 5 * s_domain


def test_a_delay_of_zero_applies_the_answer_within_its_own_period(bench):
    """d = 0 in lockstep: the command answering feedback k is the torque applied over [k, k + 1)."""
    scenario, result = _linear_run(bench, 1e-3, 0)
    trace = result.trace
    # the last row is the state at the end: no period follows it
    np.testing.assert_array_equal(trace["torque_applied_nm"][:-1], trace["torque_command_nm"][:-1])
    assert trace["torque_applied_nm"][0] != 0.0
    _, one = _linear_run(bench, 1e-3, 1)
    np.testing.assert_array_equal(one.trace["torque_applied_nm"][1:-1], one.trace["torque_command_nm"][:-2])
    assert one.trace["torque_applied_nm"][0] == 0.0


def test_tracking_leaves_saturation_where_the_closed_form_says(bench):
    """The measured cause of the 1 kHz ranking (the study's ``predicted_exit_rad_s``): at 10 kHz the
    tracking laws leave saturation where the ramp's steady solution puts them, a (T_t - Kp/Ki) from the
    reference, within two ramp steps a Ts (the exit is seen to a tick, and the command acts a period late:
    2 x 2000 rad/s^2 x 100 us = 0.4 rad/s); the retuned 1 kHz scenario's T_t puts the exit past the
    reference, and T_t = 0.70 Kp/Ki (the 10 kHz scenario's Ki T_t / Kp) ahead of it."""
    table2 = load_scenario(TABLE2, {"scenario.duration_s": 0.08})
    report = bench.compare(table2, ["tracking", "tracking_gain"])
    slope = table2.controller.torque_limit_nm / table2.plant.motor.inertia_kg_m2
    for strategy in ("tracking", "tracking_gain"):
        _, excess = saturation_exit(report.results[strategy].trace)
        assert abs(excess - predicted_exit_rad_s(table2, strategy)) <= 2 * slope * table2.control_period_s
    ratio = tracking_ratio(table2)
    assert ratio < 1 < ratio / table2.controller.tracking_gain  # why tracking_gain ranks last at 10 kHz
    retuned = load_scenario(RETUNED, {"scenario.duration_s": 0.1})
    gains = retuned.controller.gains
    rescaled = load_scenario(RETUNED, {"scenario.duration_s": 0.1, "controller.tracking_time_constant_s":
                                       ratio * gains.kp_nm_s_per_rad / gains.ki_nm_per_rad})
    assert tracking_ratio(retuned) > 1 > tracking_ratio(rescaled)
    past = saturation_exit(bench.run(retuned, "tracking").trace)[1]
    ahead = saturation_exit(bench.run(rescaled, "tracking").trace)[1]
    assert past > 0 > ahead
    assert predicted_exit_rad_s(retuned, "tracking") > 0 > predicted_exit_rad_s(rescaled, "tracking")
