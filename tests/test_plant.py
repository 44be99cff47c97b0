"""Tests of plant/ (PmsmDrive, DriveParameters, presets) against closed forms.

References are independent of the plant's integrator: transfer functions
evaluated by scipy / python-control (matrix exponential), exponentials of RL
circuits, steady states solved by hand from eqs (1)-(3) and (6) of Espina et
al., and Table I itself. Every tolerance is derived where it is used, from

* RK4's defect: one step multiplies a mode exp(s h) by the stability
  polynomial 1 + z + z^2/2 + z^3/6 + z^4/24 (z = s h), wrong by |z|^5 / 5! =
  |z|^5/120; over N steps at most N |z|^5 / 120 of the mode's amplitude
  (the integration error of the energy ledger is (h |s|)^4 / 120 relative);
* the decay of the remaining transients, exp(-sigma t), sigma the slowest
  decay rate of the linear(ised) loop;
* float rounding, eps = 2.2e-16 per operation, accumulated over N steps.

"No speed" below means inertia 1e9 kg m^2: at the largest torque used
(1.6 N m) the shaft reaches 1.6 / 1e9 * t rad/s, a back-EMF of
lambda * P * 1.6e-9 * t V, negligible against every tolerance (bounded where used).
"""

from __future__ import annotations

import math
from dataclasses import FrozenInstanceError, replace
from functools import lru_cache

import control
import numpy as np
import pytest
from scipy import signal

from plant import presets
from plant.params import DriveParameters, IntegrationSettings
from plant.pmsm_drive import PmsmDrive
from plant.presets import load_preset

EPS = np.finfo(float).eps
NO_SPEED_J_KG_M2 = 1e9
H_S = IntegrationSettings().max_substep_s  # default RK4 sub-step; one step() call of H_S is one sub-step


def drive(**sections: dict) -> PmsmDrive:
    """A PmsmDrive on the Table I defaults with ``{section: {key: value}}`` overrides."""
    return PmsmDrive(DriveParameters.from_mapping(sections))


def natural_frequency_rad_s(p: DriveParameters) -> float:
    """wn of the closed current loop, L s^2 + (R + Kp) s + Ki (eq (5) with Lq)."""
    return math.sqrt(p.current_loop.ki_v_per_a_s / p.motor.q_inductance_h)


def current_loop_matrix(p: DriveParameters, speed_rad_s: float) -> np.ndarray:
    """Linear dq current loop at a fixed speed, state (id, iq, xd, xq), eqs (1)-(2) + PI (5)."""
    m, c = p.motor, p.current_loop
    r, ld, lq, kp, ki = m.stator_resistance_ohm, m.d_inductance_h, m.q_inductance_h, c.kp_v_per_a, c.ki_v_per_a_s
    we = m.pole_pairs * speed_rad_s
    return np.array([
        [-(r + kp) / ld, lq * we / ld, 1.0 / ld, 0.0],
        [-ld * we / lq, -(r + kp) / lq, 0.0, 1.0 / lq],
        [-ki, 0.0, 0.0, 0.0],
        [0.0, -ki, 0.0, 0.0],
    ])


@lru_cache(maxsize=None)
def admittance_l1_norm(l_h: float, r_ohm: float, ki: float) -> float:
    """||h||_1 of s / (L s^2 + R s + Ki), the PI-closed loop's current per disturbance volt.

    Trapezoid on 0.5 us over 10 ms (> 10 time constants 2 L / R); +1 % for the
    quadrature and the tail.
    """
    tau = np.linspace(0.0, 0.01, 20_001)
    _, h = signal.impulse(signal.lti([1.0, 0.0], [l_h, r_ohm, ki]), T=tau)
    return float(np.trapezoid(np.abs(h), tau)) * 1.01


# --------------------------------------------------------------------------
# 1. Current loop: closed-loop step at standstill, and the voltage-limited RL step


@pytest.mark.parametrize("iq_ref_a", [2.0, -1.0, 0.5])
@pytest.mark.parametrize("motor", [
    {},                                                 # Table I
    {"d_inductance_h": 2e-3},                           # iq must not depend on Ld at standstill
    {"q_inductance_h": 4.3e-3, "stator_resistance_ohm": 1.0},
], ids=["table1", "ld_2mH", "lq_4.3mH_r_1ohm"])
def test_closed_current_loop_step_matches_pi_rl_transfer_function(iq_ref_a, motor):
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2, **motor})
    p = d.params
    m = p.motor
    r, lq = m.stator_resistance_ohm, m.q_inductance_h
    kp, ki = p.current_loop.kp_v_per_a, p.current_loop.ki_v_per_a_s
    # Unsaturated: the PI output peaks at t = 0+ at Kp * iq* (the integrator then
    # takes over a smaller error); keep it well inside the converter limit.
    assert kp * abs(iq_ref_a) < 0.5 * p.converter.voltage_limit_v

    n = 250  # 5 ms = 5.4 decay times 1 / (zeta wn)
    t = np.arange(n + 1) * H_S
    iq = np.zeros(n + 1)
    id_ = np.zeros(n + 1)
    torque_ref_nm = iq_ref_a * m.torque_constant_nm_per_a
    for k in range(1, n + 1):
        d.step(torque_ref_nm, 0.0, H_S)
        iq[k], id_[k] = d.iq_a, d.id_a
        assert not d.voltage_limited
    assert d.iq_ref_a == pytest.approx(iq_ref_a, rel=4 * EPS)

    closed_loop = control.tf([kp, ki], [lq, r + kp, ki])  # iq / iq*, PI zero included
    expected = iq_ref_a * np.asarray(control.step_response(closed_loop, T=t).outputs, dtype=float)
    scipy_expected = iq_ref_a * signal.step(signal.lti([kp, ki], [lq, r + kp, ki]), T=t)[1]
    np.testing.assert_allclose(expected, scipy_expected, rtol=0, atol=1e-12 * abs(iq_ref_a))

    # RK4 defect of the two modes |s| = wn per step, over n steps, on amplitude |iq*|
    # (observed error is ~10x below); back-EMF bound: lambda P w_max / (R + Kp) with
    # w_max = Te t / J, below 1e-13 A.
    wn = natural_frequency_rad_s(p)
    w_max = abs(torque_ref_nm) * t[-1] / m.inertia_kg_m2
    atol = n * (H_S * wn) ** 5 / 120 * abs(iq_ref_a) + m.magnet_flux_wb * m.pole_pairs * w_max / (r + kp)
    np.testing.assert_allclose(iq, expected, rtol=0, atol=atol)

    # d stays 0: id is the d loop's admittance s / (Ld s^2 + (R + Kp) s + Ki) driven by the
    # coupling voltage Lq P w iq only; |id| <= ||admittance impulse response||_1 * max|coupling|.
    l1_norm = admittance_l1_norm(m.d_inductance_h, r + kp, ki)
    coupling_v = lq * m.pole_pairs * w_max * np.max(np.abs(iq))
    assert np.max(np.abs(id_)) <= l1_norm * coupling_v + 1e-300


@pytest.mark.parametrize("line_v, lq_h", [(10.0, 8.6e-3), (10.0, 17.2e-3), (6.0, 4.3e-3)])
def test_voltage_limited_q_axis_is_a_pure_rl_step(line_v, lq_h):
    # With a tiny converter voltage, Kp (iq* - iq) exceeds V_max for the whole window,
    # the conditioned integrators hold at 0, vd = Kp * (0 - id) ~ 0 and the clamped
    # vector is V_max along q: iq(t) = V_max / R (1 - exp(-t R / Lq)).
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2, "q_inductance_h": lq_h},
              converter={"input_line_voltage_rms_v": line_v})
    p = d.params
    m = p.motor
    r, kp = m.stator_resistance_ohm, p.current_loop.kp_v_per_a
    v_max = p.converter.voltage_limit_v
    assert v_max == pytest.approx(line_v * math.sqrt(2) / 2, rel=4 * EPS)
    i_inf = v_max / r
    iq_ref_a = 1.5 / m.torque_constant_nm_per_a  # 5.43 A, below the 5.80 A limit
    # Precondition of the closed form: the error never drops below V_max / Kp.
    assert kp * (iq_ref_a - i_inf) > v_max

    tau_s = lq_h / r
    n = round(3 * tau_s / H_S)
    t = np.arange(1, n + 1) * H_S
    iq, vd, vq = (np.zeros(n) for _ in range(3))
    for k in range(n):
        d.step(iq_ref_a * m.torque_constant_nm_per_a, 0.0, H_S)
        assert d.voltage_limited
        iq[k], vd[k], vq[k] = d.iq_a, d.vd_v, d.vq_v

    # RK4 defect of the single mode -R/Lq over n steps, on amplitude i_inf; rounding
    # of n steps; back-EMF at w_max = Te t / J through the RL admittance 1 / R.
    w_max = m.torque_constant_nm_per_a * i_inf * t[-1] / m.inertia_kg_m2
    atol = (n * (H_S * r / lq_h) ** 5 / 120 * i_inf + 10 * n * EPS * i_inf
            + m.magnet_flux_wb * m.pole_pairs * w_max / r)
    np.testing.assert_allclose(iq, i_inf * -np.expm1(-t / tau_s), rtol=0, atol=atol)
    np.testing.assert_allclose(vq, v_max, rtol=4 * EPS, atol=0)
    # vd = -Kp id * (V_max / |v|): id is driven only by Lq P w iq, |id| <= that * t / Ld.
    id_bound = lq_h * m.pole_pairs * w_max * i_inf * t[-1] / m.d_inductance_h
    assert np.max(np.abs(vd)) <= kp * id_bound + 1e-300


@pytest.mark.parametrize("saturated_time_constants", [0.5, 1.0])
def test_conditioned_integration_resumes_from_the_held_integrator(saturated_time_constants):
    # Saturate the q axis as above for t1, then command iq* = iq(t1): with conditioned
    # integration xq held at 0 the whole time, so the PI resumes unsaturated from the
    # state (iq(t1), xq = 0), a linear initial-value problem. A wound-up integrator
    # (Ki * integral of ~4 A over ms = hundreds of V) would pin the output at V_max instead.
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2}, converter={"input_line_voltage_rms_v": 10.0})
    p = d.params
    m = p.motor
    r, lq, kt = m.stator_resistance_ohm, m.q_inductance_h, m.torque_constant_nm_per_a
    kp, ki = p.current_loop.kp_v_per_a, p.current_loop.ki_v_per_a_s
    v_max = p.converter.voltage_limit_v
    for _ in range(round(saturated_time_constants * lq / r / H_S)):
        d.step(1.5, 0.0, H_S)
        assert d.voltage_limited
    iq1 = d.iq_a

    n = 500  # 10 ms > 10 / (zeta wn)
    iq = np.zeros(n)
    for k in range(n):
        d.step(iq1 * kt, 0.0, H_S)
        # unsaturated throughout (peak about 0.75 V_max), the precondition of the linear reference
        assert not d.voltage_limited and math.hypot(d.vd_v, d.vq_v) < 0.9 * v_max
        iq[k] = d.iq_a
    loop = control.ss([[-(r + kp) / lq, 1.0 / lq], [-ki, 0.0]], [[kp / lq], [ki]], [[1.0, 0.0]], [[0.0]])
    t = np.arange(n + 1) * H_S
    expected = control.forced_response(loop, T=t, U=np.full_like(t, iq1), X0=[iq1, 0.0]).outputs[1:]
    # RK4 defect of the modes |s| = wn over n steps, on the amplitude iq1 (back-EMF: < 1e-15 A)
    atol = n * (H_S * natural_frequency_rad_s(p)) ** 5 / 120 * iq1
    np.testing.assert_allclose(iq, expected, rtol=0, atol=atol)


# --------------------------------------------------------------------------
# 2. Steady speed = torque / friction


@pytest.mark.parametrize("torque_nm", [0.5, -0.3])
@pytest.mark.parametrize("friction_nm_s", [0.04, 0.1])
def test_steady_speed_is_torque_over_friction(torque_nm, friction_nm_s):
    d = drive(motor={"viscous_friction_nm_s": friction_nm_s})
    p = d.params
    m = p.motor
    # The current PI rejects the back-EMF ramp with an iq lag lambda P dw/dt / Ki, which
    # adds kt lambda P / Ki to the inertia: tau = (J + kt lambda P / Ki) / B.
    j_eff = m.inertia_kg_m2 + m.torque_constant_nm_per_a * m.magnet_flux_wb * m.pole_pairs / p.current_loop.ki_v_per_a_s
    tau_s = j_eff / friction_nm_s
    t_end = 16 * tau_s
    d.step(torque_nm, 0.0, t_end)
    w_ss = torque_nm / friction_nm_s
    # Remaining exp(-(t - t_d)/tau): the current loop delays the torque by its first moment
    # t_d = -d/ds ln[(Kp s + Ki) / (L s^2 + (R + Kp) s + Ki)] at s = 0 = R / Ki = 0.12 ms,
    # allowed 1 ms; its own transient exp(-zeta wn t_end) < 1e-100 is gone. (Without the
    # current loop's effective inertia or delay this bound would be exceeded.)
    atol = abs(w_ss) * math.exp(-(t_end - 1e-3) / tau_s)
    assert d.speed_rad_s == pytest.approx(w_ss, rel=0, abs=atol)
    assert not d.voltage_limited and not d.torque_limited


# --------------------------------------------------------------------------
# 3. Torque, eq (3)


@pytest.mark.parametrize("torque_nm", [0.64, -1.2])
def test_torque_at_zero_id_is_kt_times_iq(torque_nm):
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2})
    t_end = 0.02
    d.step(torque_nm, 0.0, t_end)
    p = d.params
    m = p.motor
    kt = 1.5 * 4 * 0.046  # eq (3) at id = 0 with Table I: 0.276 N m / A
    assert m.torque_constant_nm_per_a == pytest.approx(kt, rel=4 * EPS)
    # Transient left: exp(-zeta wn t) = exp(-(R + Kp) / (2 Lq) t) = 4e-10 at 20 ms, times
    # the mode conditioning (< 20) and the step size; plus RK4 defect over the steps.
    sigma = (m.stator_resistance_ohm + p.current_loop.kp_v_per_a) / (2 * m.q_inductance_h)
    n = t_end / H_S
    iq_ref = torque_nm / kt
    atol_a = abs(iq_ref) * (20 * math.exp(-sigma * t_end) + n * (H_S * natural_frequency_rad_s(p)) ** 5 / 120)
    assert d.iq_a == pytest.approx(iq_ref, rel=0, abs=atol_a)
    # id: the d loop's response to the coupling Lq P w iq, w <= |T| t / J, |iq| <= 1.2 |iq*|
    # (the step response of eq (5)'s loop overshoots by 15.7 %)
    coupling_v = m.q_inductance_h * m.pole_pairs * abs(torque_nm) * t_end / m.inertia_kg_m2 * 1.2 * abs(iq_ref)
    l1_norm = admittance_l1_norm(m.d_inductance_h, m.stator_resistance_ohm + p.current_loop.kp_v_per_a,
                                 p.current_loop.ki_v_per_a_s)
    assert abs(d.id_a) <= l1_norm * coupling_v
    assert d.torque_nm == pytest.approx(torque_nm, rel=0, abs=kt * atol_a + 1e-12)


@pytest.mark.parametrize("ld_h", [2e-3, 8.3e-3, 15e-3])
def test_shaft_acceleration_follows_eq3_with_reluctance_term(ld_h):
    # At 300 rad/s a torque step drives id through the Lq * we * iq coupling of eq (1),
    # so the reluctance term 1.5 P (Ld - Lq) id iq of eq (3) is sizeable. The shaft's
    # J dw/dt (central difference over two single RK4 sub-steps) must equal
    # Te(id, iq) - B w computed here from Table I's P, lambda_m and the attributes.
    j, b = 1e-3, 2e-3
    d = drive(motor={"d_inductance_h": ld_h, "inertia_kg_m2": j, "viscous_friction_nm_s": b})
    d.reset(speed_rad_s=300.0)
    d.step(1.0, 0.0, 0.4e-3)  # mid-transient: id far from 0
    delta = 1e-6
    w_before = d.speed_rad_s
    d.step(1.0, 0.0, delta)
    id_a, iq_a, w = d.id_a, d.iq_a, d.speed_rad_s
    p_pairs, flux, lq = 4, 0.046, 8.6e-3
    reluctance_nm = 1.5 * p_pairs * (ld_h - lq) * id_a * iq_a
    te = 1.5 * p_pairs * flux * iq_a + reluctance_nm
    assert d.torque_nm == pytest.approx(te, rel=8 * EPS, abs=8 * EPS)
    d.step(1.0, 0.0, delta)
    w_after = d.speed_rad_s
    # Central difference error delta^2 / 6 * w''' = delta^2 / 6 * Te'' / J with
    # |Te''| <= kt |iq''| <= kt * 2 * wn^2 * 10 A (all currents < 10 A, |s| < 2 wn at speed);
    # rounding of w (300 rad/s): 2 eps w / (2 delta).
    wn = natural_frequency_rad_s(d.params)
    atol = delta**2 / 6 * 0.276 * (2 * wn) ** 2 * 10 / j + 2 * EPS * 300 / (2 * delta)
    acceleration = (w_after - w_before) / (2 * delta)
    assert acceleration == pytest.approx((te - b * w) / j, rel=0, abs=atol)
    if ld_h != lq:  # the check would fail with the reluctance term left out (>= 20x atol)
        assert abs(reluctance_nm) / j > 10 * atol


# --------------------------------------------------------------------------
# 4. Back-EMF and dq coupling at constant speed


@pytest.mark.parametrize("speed_rad_s", [100.0, -250.0, 350.0])
@pytest.mark.parametrize("torque_nm", [0.0, 0.5, -0.5])
def test_steady_voltages_at_constant_speed(speed_rad_s, torque_nm):
    # Steady state of eqs (1)-(2) with integrating PIs: id = 0, iq = iq*, so
    # vq = R iq* + lambda_m P w and vd = -Lq P w iq*.
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2})
    d.reset(speed_rad_s=speed_rad_s)
    p = d.params
    m = p.motor
    t_end = 0.06
    n = round(t_end / 1e-4)
    for _ in range(n):
        d.step(torque_nm, 0.0, 1e-4)
        assert not d.voltage_limited
    iq_ref = torque_nm / m.torque_constant_nm_per_a
    we = m.pole_pairs * d.speed_rad_s
    vq_expected = m.stator_resistance_ohm * iq_ref + m.magnet_flux_wb * we
    vd_expected = -m.q_inductance_h * we * iq_ref

    # The linear loop at this speed decays at least as exp(-sigma t); from the rest state
    # (0, 0, 0, 0) to the steady (0, iq*, xd, xq) the distance is |x_ss|, amplified by the
    # eigenvector conditioning and the output map (vq = Kp (iq* - iq) + xq): sqrt(Kp^2 + 1).
    a = current_loop_matrix(p, speed_rad_s)
    eigenvalues, vectors = np.linalg.eig(a)
    sigma = -np.max(eigenvalues.real)
    kp = p.current_loop.kp_v_per_a
    x_ss = np.hypot(iq_ref, np.hypot(vd_expected, vq_expected))
    transient_v = math.hypot(kp, 1.0) * np.linalg.cond(vectors) * x_ss * math.exp(-sigma * t_end)
    # rounding of the integrator states over the n * 5 sub-steps; the speed drift
    # (B w + Te) t / J is below 1e-10 rad/s and is followed with lag lambda P a / Ki (1e-20).
    rounding_v = 10 * n * 5 * EPS * x_ss
    atol = transient_v + rounding_v
    assert d.vq_v == pytest.approx(vq_expected, rel=0, abs=atol)
    assert d.vd_v == pytest.approx(vd_expected, rel=0, abs=atol)
    assert d.iq_a == pytest.approx(iq_ref, rel=0, abs=atol / kp)
    assert d.id_a == pytest.approx(0.0, rel=0, abs=atol / kp)


def test_angle_integrates_mechanical_speed():
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2, "viscous_friction_nm_s": 0.0})
    d.reset(speed_rad_s=123.0)
    assert d.angle_rad == 0.0
    d.step(0.0, 0.0, 0.05)
    # zero torque reference and currents, no friction: the speed stays exactly 123 rad/s
    # and RK4 integrates a constant exactly; rounding over 2500 sub-steps of an angle of ~6 rad.
    assert d.angle_rad == pytest.approx(123.0 * 0.05, rel=0, abs=10 * 2500 * EPS * 6.15)


# --------------------------------------------------------------------------
# 5. Energy balance


def _energy_residual(params: DriveParameters) -> tuple[float, float, int, float]:
    d = PmsmDrive(params)
    limited = 0
    max_speed = 0.0
    schedule = [  # (torque ref N m, load N m, duration s): torque step, limit, load step, reversal
        (0.5, 0.0, 0.02), (5.0, 0.0, 0.10), (5.0, 0.3, 0.05), (-5.0, 0.3, 0.03), (0.2, 0.0, 0.02),
    ]
    for torque_nm, load_nm, duration_s in schedule:
        for _ in range(round(duration_s / 1e-4)):
            d.step(torque_nm, load_nm, 1e-4)
            limited += d.voltage_limited
            max_speed = max(max_speed, abs(d.speed_rad_s))
    e = d.energy()
    residual = e.converter_out_j - (e.copper_loss_j + e.friction_j + e.load_work_j
                                    + e.magnetic_change_j + e.kinetic_change_j)
    return residual, e.converter_out_j, limited, max_speed


@pytest.mark.parametrize("substep_s", [20e-6, 10e-6])
def test_energy_balance_over_torque_load_and_voltage_limited_run(substep_s):
    # 40 V line rms: V_max = 28.3 V; at full torque |(vd, vq)| = |(-Lq P w iq, R iq + lambda P w)|
    # reaches it near 60 rad/s, so a long stretch is voltage limited (integrators held).
    params = DriveParameters.from_mapping({
        "converter": {"input_line_voltage_rms_v": 40.0}, "integration": {"max_substep_s": substep_s}})
    residual, converter_j, limited, max_speed = _energy_residual(params)
    assert limited > 500
    # The ledger is integrated by the same RK4 as the state: per step a defect of
    # (h|s|)^5/120 of the power times 1/|s|; summed over the run, (h|s|)^4/120 of the
    # converter energy. |s| <= wn + P |w|max (the rotation adds +-j we to the modes).
    s_max = natural_frequency_rad_s(params) + params.motor.pole_pairs * max_speed
    tolerance = (substep_s * s_max) ** 4 / 120 * converter_j
    assert tolerance < 1e-6 * converter_j
    assert abs(residual) <= tolerance


def test_energy_balance_after_reset_at_speed():
    # EnergyLedger: "Energies since the last reset"; module docstring: converter out =
    # copper + change of magnetic + friction + load + change of kinetic energy. After
    # reset(speed_rad_s=200) at zero torque the shaft coasts: the balance must still close.
    d = drive(motor={"viscous_friction_nm_s": 1e-3})
    d.reset(speed_rad_s=200.0)
    for _ in range(200):
        d.step(0.3, 0.1, 1e-4)
    e = d.energy()
    residual = e.converter_out_j - (e.copper_loss_j + e.friction_j + e.load_work_j
                                    + e.magnetic_change_j + e.kinetic_change_j)
    # same RK4 bound as above (|s| <= wn + P * 200 rad/s), of the largest ledger entry
    s_max = natural_frequency_rad_s(d.params) + 4 * 200.0
    scale = max(abs(x) for x in (e.converter_out_j, e.copper_loss_j, e.friction_j, e.load_work_j))
    assert abs(residual) <= (H_S * s_max) ** 4 / 120 * scale


def test_energy_ledger_starts_at_zero_and_resets():
    d = drive()
    assert d.energy() == type(d.energy())(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    d.step(1.0, 0.1, 0.01)
    assert d.energy().converter_out_j > 0 and d.energy().copper_loss_j > 0
    d.reset()
    assert d.energy() == type(d.energy())(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------
# 6. Torque limit


def test_iq_limit_realises_the_torque_limit():
    p = DriveParameters()
    assert p.iq_limit_a == pytest.approx(1.6 / (1.5 * 4 * 0.046), rel=4 * EPS)
    assert p.iq_limit_a == pytest.approx(5.797, abs=5e-4)  # docs/design.md's 5.8 A, printed to 4 digits


@pytest.mark.parametrize("torque_ref_nm, limited", [
    # exactly at the limit counts as limited (a controller saturating at e_sat = the limit)
    (5.0, True), (-5.0, True), (1.6 * (1 + 1e-9), True), (1.6, True), (-1.6, True),
    (1.6 - 1e-5, False), (-1.0, False), (0.0, False),
])
def test_torque_reference_is_clamped_at_the_limit(torque_ref_nm, limited):
    d = drive()
    d.step(torque_ref_nm, 0.0, 1e-4)
    kt = 1.5 * 4 * 0.046
    expected = math.copysign(min(abs(torque_ref_nm), 1.6), torque_ref_nm) / kt
    assert d.torque_limited is limited
    assert d.iq_ref_a == pytest.approx(expected, rel=4 * EPS, abs=0)


@pytest.mark.parametrize("inertia_kg_m2", [0.8e-3, 0.08])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_acceleration_at_the_torque_limit(inertia_kg_m2, sign):
    d = drive(motor={"inertia_kg_m2": inertia_kg_m2})
    p = d.params
    m = p.motor
    ki = p.current_loop.ki_v_per_a_s
    torque_ref = sign * 5.0
    d.step(torque_ref, 0.0, 0.02)  # current transient: exp(-zeta wn 20 ms) = 4e-10
    assert d.torque_limited
    delta = H_S
    w_before = d.speed_rad_s
    d.step(torque_ref, 0.0, delta)
    w = d.speed_rad_s
    d.step(torque_ref, 0.0, delta)
    acceleration = (d.speed_rad_s - w_before) / (2 * delta)

    # (1.6 - B w) / J to first order in the current loop's lag: the PI follows the ramping
    # back-EMF lambda P a with an iq error lambda P a / Ki, i.e. the effective inertia is
    # J + kt lambda P / Ki (0.3 % more than J for Table I).
    kt, lam, pp = m.torque_constant_nm_per_a, m.magnet_flux_wb, m.pole_pairs
    j_eff = m.inertia_kg_m2 + kt * lam * pp / ki
    expected = (sign * 1.6 - m.viscous_friction_nm_s * w) / j_eff
    # Neglected second order: the d loop follows its ramping coupling Lq P a iq with
    # id = Lq P a iq / Ki, giving a reluctance torque 1.5 P |Ld - Lq| id iq and a q-axis
    # ramp Ld P a id (iq error Ld P a id / Ki). Bounded with a factor 2.
    a0, iq = abs(expected), p.iq_limit_a
    id_lag = m.q_inductance_h * pp * a0 * iq / ki
    second_order_nm = 1.5 * pp * abs(m.d_inductance_h - m.q_inductance_h) * id_lag * iq + kt * m.d_inductance_h * pp * a0 * id_lag / ki
    atol = 2 * second_order_nm / j_eff
    assert acceleration == pytest.approx(expected, rel=0, abs=atol)
    # The first-order lag is resolved: J alone is off by more than the tolerance.
    naive = (sign * 1.6 - m.viscous_friction_nm_s * w) / m.inertia_kg_m2
    assert abs(naive - expected) > 5 * atol


# --------------------------------------------------------------------------
# 7. Voltage limit


@pytest.mark.parametrize("line_v", [120.0, 80.0])
def test_voltage_vector_never_exceeds_the_converter_limit(line_v):
    d = drive(converter={"input_line_voltage_rms_v": line_v})
    v_max = d.params.converter.voltage_limit_v
    # sqrt(3)/2 of the input phase peak line * sqrt(2) / sqrt(3): 84.85 V for 120 V.
    assert v_max == pytest.approx(math.sqrt(3) / 2 * line_v * math.sqrt(2 / 3), rel=4 * EPS)
    assert d.voltage_limit_v == v_max
    if line_v == 120.0:
        assert v_max == pytest.approx(84.853, abs=5e-4)
    # t = 0+: the PI's proportional path asks Kp * 5.797 A = 93.1 V > V_max.
    d.step(5.0, 0.0, 1e-6)
    assert d.voltage_limited
    assert math.hypot(d.vd_v, d.vq_v) == pytest.approx(v_max, rel=4 * EPS)
    # Accelerate at the torque limit into the back-EMF + Lq we iq ceiling, then reverse.
    flags = []
    for torque_nm, periods in ((5.0, 2500), (-5.0, 1000)):
        for _ in range(periods):
            d.step(torque_nm, 0.0, 1e-4)
            magnitude = math.hypot(d.vd_v, d.vq_v)
            assert magnitude <= v_max * (1 + 4 * EPS)
            if d.voltage_limited:  # the vector is scaled onto the limit circle
                assert magnitude == pytest.approx(v_max, rel=4 * EPS)
            flags.append(d.voltage_limited)
    assert any(flags) and not all(flags)


def test_voltage_not_limited_in_the_unsaturated_operating_point():
    d = drive()
    d.reset(speed_rad_s=100.0)
    d.step(0.64, 0.0, 0.02)
    assert not d.voltage_limited
    assert math.hypot(d.vd_v, d.vq_v) < d.params.converter.voltage_limit_v


# --------------------------------------------------------------------------
# 8. Sub-step convergence


def test_rk4_sub_step_convergence_is_fourth_order():
    # 48 ms decelerating from 300 rad/s (strong dq coupling, no limit active). A step()
    # duration of 80 us is an exact multiple of 40, 20 and 10 us, so h is exactly halved.
    # The global error of RK4 is C h^4 (+ O(h^5)): |w40 - w20| / |w20 - w10| = 16 with a
    # correction of order h |s| / 6 < 5 %; the band [12, 21] also covers rounding, which
    # is checked to be < 5 % of the finer difference.
    speeds = {}
    for h in (40e-6, 20e-6, 10e-6):
        d = drive(integration={"max_substep_s": h})
        d.reset(speed_rad_s=300.0)
        for _ in range(600):
            d.step(-1.0, 0.0, 80e-6)
            assert not d.voltage_limited
        speeds[h] = d.speed_rad_s
    coarse = abs(speeds[40e-6] - speeds[20e-6])
    fine = abs(speeds[20e-6] - speeds[10e-6])
    n_fine = 600 * 8
    rounding = math.sqrt(n_fine) * EPS * abs(speeds[10e-6])  # random-walk rounding of w
    assert fine > 20 * rounding
    assert 12 < coarse / fine < 21


# --------------------------------------------------------------------------
# 9. Presets and parameters


def test_espina_preset_has_table1_values_and_the_documented_decisions():
    p = load_preset("espina_table1")
    assert "espina_table1" in presets.preset_names()
    m = p.motor
    table1 = {
        "stator_resistance_ohm": 2.5, "d_inductance_h": 8.3e-3, "q_inductance_h": 8.6e-3,
        "magnet_flux_wb": 0.046, "pole_pairs": 4, "inertia_kg_m2": 0.8e-3, "rated_torque_nm": 0.64,
    }
    for key, value in table1.items():
        assert getattr(m, key) == value, key
    assert isinstance(m.pole_pairs, int)
    assert m.rated_speed_rad_s == pytest.approx(3000 * 2 * math.pi / 60, abs=5e-4)  # printed 314.159
    assert m.viscous_friction_nm_s == 5e-5  # Table I's 0.05 read as a misprint (docs/design.md)
    assert p.limits.torque_limit_nm == 1.6  # 2.5 x rated, Fig. 5
    assert p.limits.overspeed_rad_s == pytest.approx(1.2 * 3000 * 2 * math.pi / 60, abs=0.5)
    assert (p.current_loop.kp_v_per_a, p.current_loop.ki_v_per_a_s) == (16.06, 20200.0)  # eq (5)
    assert p.converter.input_line_voltage_rms_v == 120.0
    assert p.integration.max_substep_s == 100e-6 and p.integration.kink_refinement == 10
    # the preset and the dataclass defaults agree (to the preset's printed digits)
    d = DriveParameters()
    assert replace(p, motor=replace(m, rated_speed_rad_s=d.motor.rated_speed_rad_s),
                   limits=replace(p.limits, overspeed_rad_s=d.limits.overspeed_rad_s)) == d


def test_current_loop_tuning_gives_the_papers_wn_and_zeta():
    # docs/design.md: Kp = 16.06, Ki = 20200 with Lq give wn = 1532 rad/s, zeta = 0.70.
    p = load_preset("espina_table1")
    wn = natural_frequency_rad_s(p)
    zeta = (p.motor.stator_resistance_ohm + p.current_loop.kp_v_per_a) / (2 * p.motor.q_inductance_h * wn)
    assert wn == pytest.approx(1532, abs=1)  # printed to 4 digits
    assert zeta == pytest.approx(0.70, abs=0.005)


def test_unknown_preset_names_the_allowed_presets():
    with pytest.raises(ValueError, match=r"unknown plant preset 'nope'.*allowed: .*espina_table1"):
        load_preset("nope")


@pytest.mark.parametrize("tables, pattern", [
    ({"motr": {}}, r"unknown section 'motr'; allowed: converter, current_loop, integration, limits, motor"),
    ({"motor": {"inertia": 1.0}}, r"unknown key motor\.inertia; allowed: .*inertia_kg_m2"),
    ({"motor": 3}, r"motor must be a table"),
    ({"motor": {"inertia_kg_m2": "big"}}, r"motor\.inertia_kg_m2 must be a number, got 'big'"),
    ({"limits": {"torque_limit_nm": True}}, r"limits\.torque_limit_nm must be a number, got True"),
    ({"motor": {"pole_pairs": 4.0}}, r"motor\.pole_pairs must be an integer, got 4\.0"),
    ({"motor": {"stator_resistance_ohm": -2.5}}, r"stator_resistance_ohm must be a finite number > 0, got -2\.5"),
    ({"motor": {"inertia_kg_m2": 0.0}}, r"inertia_kg_m2 must be a finite number > 0"),
    ({"motor": {"magnet_flux_wb": math.nan}}, r"magnet_flux_wb must be a finite number > 0, got nan"),
    ({"motor": {"viscous_friction_nm_s": -1e-5}}, r"viscous_friction_nm_s must be >= 0"),
    ({"motor": {"viscous_friction_nm_s": math.inf}}, r"viscous_friction_nm_s must be >= 0"),
    ({"current_loop": {"kp_v_per_a": 0}}, r"kp_v_per_a must be a finite number > 0"),
    ({"converter": {"input_line_voltage_rms_v": -120.0}}, r"input_line_voltage_rms_v must be a finite number > 0"),
    ({"limits": {"overspeed_rad_s": math.inf}}, r"overspeed_rad_s must be a finite number > 0"),
    ({"integration": {"max_substep_s": 0.0}}, r"max_substep_s must be a finite number > 0"),
])
def test_invalid_parameters_raise_value_error_naming_key_and_allowed(tables, pattern):
    with pytest.raises(ValueError, match=pattern):
        DriveParameters.from_mapping(tables)


def test_overrides_keep_the_base_and_are_frozen():
    base = load_preset("espina_table1")
    p = DriveParameters.from_mapping({"motor": {"viscous_friction_nm_s": 0.05}, "limits": {"torque_limit_nm": 2}}, base)
    assert p.motor.viscous_friction_nm_s == 0.05 and p.limits.torque_limit_nm == 2
    assert replace(p, motor=base.motor, limits=base.limits) == base
    with pytest.raises(FrozenInstanceError):
        p.motor.inertia_kg_m2 = 1.0  # type: ignore[misc]


def test_invalid_preset_file_error_names_the_file_and_key(tmp_path, monkeypatch):
    (tmp_path / "bad.toml").write_text("[motor]\ninertia_kg_m2 = -1.0\n")
    monkeypatch.setattr(presets, "PRESET_DIR", tmp_path)
    assert presets.preset_names() == ["bad"]
    with pytest.raises(ValueError, match=r"bad\.toml: .*inertia_kg_m2 must be a finite number > 0") as info:
        load_preset("bad")
    assert isinstance(info.value.__cause__, ValueError)


@pytest.mark.parametrize(("substep_s", "refinement"), [(10e-6, 1), (10e-6, 10), (100e-6, 10)])
def test_voltage_limited_time_resolves_the_release_of_the_limit(substep_s, refinement):
    # A full-torque step from rest: the q PI's proportional path asks
    # Kp * 5.797 A = 93.1 V > V_max = 84.85 V (integrators held, vd = 0, no
    # back-EMF at rest) until iq = 5.797 - V_max / Kp = 0.5134 A. With
    # vq = V_max, iq(t) = (V_max / R)(1 - exp(-t R / Lq)), so the limit
    # releases at t = -(Lq / R) ln(1 - 0.5134 R / V_max) = 52.4 us. The time
    # counted is a whole number of the finest steps used around the release.
    kp, r, lq = 16.06, 2.5, 8.6e-3
    v_max = DriveParameters().converter.voltage_limit_v
    iq_release = 1.6 / (1.5 * 4 * 0.046) - v_max / kp
    release_s = -(lq / r) * math.log(1 - iq_release * r / v_max)
    d = drive(integration={"max_substep_s": substep_s, "kink_refinement": refinement})
    d.step(5.0, 0.0, 1e-4)
    finest_s = substep_s / refinement
    assert release_s <= d.voltage_limited_s <= release_s + finest_s
    assert not d.voltage_limited  # off the limit again by the end of the period
    d.step(5.0, 0.0, 1e-4)
    assert d.voltage_limited_s == 0.0
