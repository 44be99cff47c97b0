"""The full-FOC mode (kind ``foc``, Espina et al. Fig. 1): the plant (converter + motor) against independent
solutions of eqs (1)-(3) and (6), Fig. 3's current step against the sampled closed form of eqs (4)-(5),
every strategy in lockstep, Fig. 6's voltage windup, and Table II against the speed-loop kind's.

Runs go through the real bench (lockstep on python-can's virtual bus), the frames' layouts from the DBC.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from harness.api import Bench
from harness.controllers.speed import STRATEGIES
from harness.kinds import load_scenario
from harness.kinds.foc.scores import bus_load
from harness.record.timing import classic_frame_bits
from plant.params import DriveParameters
from plant.pmsm_motor import PmsmMotor

PARAMS = DriveParameters()
M = PARAMS.motor
FIG3 = "espina_fig3_current_step"
FIG6 = "espina_fig6_voltage_windup"
INPUT_120_V = {"plant.converter.input_line_voltage_rms_v": 120.0}
PERIOD_S = 5e-5


# -- the plant ----------------------------------------------------------------------------------------

def test_locked_rotor_is_eq4_on_each_axis():
    """w = 0: eqs (1)-(2) are eq (4), i(t) = v/R (1 - exp(-R t / L)) on each axis. RK4 at h = 50 us on the
    pole R/L = 301 rad/s (Ld) has a local error ~ (h R/L)^5 / 120 = 7e-13 of the state: 1e-9 A is loose."""
    motor = PmsmMotor(PARAMS, locked_rotor=True)
    vd, vq = 3.0, -5.0
    t_s = 0.0
    for _ in range(400):
        motor.step(vd, vq, 0.0, PERIOD_S)
        t_s += PERIOD_S
    r = M.stator_resistance_ohm
    assert motor.id_a == pytest.approx(vd / r * (1 - math.exp(-r * t_s / M.d_inductance_h)), abs=1e-9)
    assert motor.iq_a == pytest.approx(vq / r * (1 - math.exp(-r * t_s / M.q_inductance_h)), abs=1e-9)
    assert motor.speed_rad_s == 0.0 and motor.torque_nm != 0.0


def rhs(_t, state, vd, vq, load_nm):
    """Eqs (1), (2), (3) and (6), written out again from the paper (an independent right-hand side)."""
    i_d, i_q, w = state
    we = M.pole_pairs * w
    te = 1.5 * M.pole_pairs * (M.magnet_flux_wb * i_q + (M.d_inductance_h - M.q_inductance_h) * i_d * i_q)
    return [vd / M.d_inductance_h - M.stator_resistance_ohm / M.d_inductance_h * i_d
            + M.q_inductance_h / M.d_inductance_h * we * i_q,
            vq / M.q_inductance_h - M.stator_resistance_ohm / M.q_inductance_h * i_q
            - M.d_inductance_h / M.q_inductance_h * we * i_d - M.magnet_flux_wb * we / M.q_inductance_h,
            (te - M.viscous_friction_nm_s * w - load_nm) / M.inertia_kg_m2]


def test_spinning_motor_against_scipy():
    """The motor spun up under a held voltage for 50 ms, against scipy's DOP853 at rtol 1e-11. RK4's global
    error after n steps is ~ n (h |s|)^5 / 120 with |s| <= P w_max + R/L = 4 x 60 + 300 rad/s here:
    1000 x (50e-6 x 540)^5 / 120 = 1.2e-10 of the state; 1e-7 of the currents' and speed's scale holds it."""
    vd, vq, load_nm = -2.0, 12.0, 0.05
    motor = PmsmMotor(PARAMS)
    samples = []
    for _ in range(1000):
        motor.step(vd, vq, load_nm, PERIOD_S)
        samples.append((motor.id_a, motor.iq_a, motor.speed_rad_s))
    t_eval = PERIOD_S * np.arange(1, 1001)
    ref = solve_ivp(rhs, (0, t_eval[-1]), [0.0, 0.0, 0.0], method="DOP853", t_eval=t_eval, rtol=1e-11,
                    atol=1e-12, args=(vd, vq, load_nm))
    ours = np.array(samples).T
    scale = np.abs(ref.y).max(axis=1)
    assert np.abs(ours - ref.y).max(axis=1) == pytest.approx(0.0, abs=1e-7 * scale.max())
    assert ref.y[2, -1] > 20  # it did spin: the coupling terms of eqs (1)-(2) were exercised


def test_converter_scales_the_vector_onto_its_limit():
    """|v_dq| <= 0.866 of the input phase-voltage peak (plant.params.ConverterParameters), its angle kept."""
    motor = PmsmMotor(PARAMS)
    limit = PARAMS.converter.voltage_limit_v
    vd, vq, limited = motor.converter(3 * limit, 4 * limit)
    assert limited and math.hypot(vd, vq) == pytest.approx(limit) and vd / vq == pytest.approx(0.75)
    assert motor.converter(0.3 * limit, 0.4 * limit) == (0.3 * limit, 0.4 * limit, False)


# -- Fig. 3: the current loop alone --------------------------------------------------------------------

def sampled_closed_form(period_s: float, ticks: int, step_tick: int, step_a: float, lsb_a: float = 0.01,
                        lsb_v: float = 0.01) -> np.ndarray:
    """iq at each tick of eq (4) (locked rotor: L di/dt = v - R i) discretised exactly under a zero-order hold,
    i[k+1] = a i[k] + (1 - a)/R v[k-1] with a = exp(-R T / L), v the PI of eq (5) sampled (forward Euler),
    answered one period late (command_delay_periods = 1); the feedback rounded to the FocFeedback's LSB and
    the command to the VoltageCommand's, as the frames carry them."""
    r, lq = M.stator_resistance_ohm, M.q_inductance_h
    kp, ki = PARAMS.current_loop.kp_v_per_a, PARAMS.current_loop.ki_v_per_a_s
    a = math.exp(-r * period_s / lq)
    i = x = held_v = 0.0
    out = np.empty(ticks)
    for k in range(ticks):
        out[k] = i
        reference = step_a if k >= step_tick else 0.0
        e = reference - round(i / lsb_a) * lsb_a
        v = kp * e + x
        x += ki * period_s * e
        i = a * i + (1 - a) / r * held_v
        held_v = round(v / lsb_v) * lsb_v
    return out


def continuous_closed_form(t_s: np.ndarray) -> np.ndarray:
    """The unit step response of eq (4) under eq (5)'s PI in continuous time, (Kp s + Ki) / (L s^2 + (R + Kp) s
    + Ki): 1 - exp(-sigma t) (cos wd t + (sigma - Kp/L) / wd sin wd t)."""
    r, lq = M.stator_resistance_ohm, M.q_inductance_h
    kp, ki = PARAMS.current_loop.kp_v_per_a, PARAMS.current_loop.ki_v_per_a_s
    sigma = (r + kp) / (2 * lq)
    wd = math.sqrt(ki / lq - sigma**2)
    return 1 - np.exp(-sigma * t_s) * (np.cos(wd * t_s) + (sigma - kp / lq) / wd * np.sin(wd * t_s))


def rise_and_overshoot(t_s: np.ndarray, y: np.ndarray, final: float) -> tuple[float, float]:
    """10-90 % rise time (crossings interpolated) and overshoot in % of ``final``."""
    def crossing(level):
        k = int(np.argmax(y >= level * final))
        return t_s[k - 1] + (level * final - y[k - 1]) / (y[k] - y[k - 1]) * (t_s[k] - t_s[k - 1])
    return crossing(0.9) - crossing(0.1), 100.0 * (y.max() / final - 1.0)


@pytest.fixture(scope="module")
def fig3(tmp_path_factory):
    return Bench(tmp_path_factory.mktemp("fig3"), rrd=False, page=False).run(FIG3, "conditioned")


def test_fig3_step_follows_the_sampled_closed_form(fig3):
    """Tick by tick within 5 mA: a rounding of the 0.01 A feedback that goes the other way moves one command by
    Kp x 0.01 A = 0.16 V for a period, i by 0.16 V x T / L = 1 mA; a few such flips stay under 5 mA."""
    scenario = load_scenario(FIG3)
    trace = fig3.trace
    step_tick = round(scenario.step_time_s / scenario.control_period_s)
    expected = sampled_closed_form(scenario.control_period_s, len(trace["t_s"]), step_tick, 2.0)
    assert np.abs(trace["iq_a"] - expected).max() < 5e-3
    assert np.abs(trace["id_a"]).max() < 5e-3  # id* = 0 and no coupling at standstill
    t_s = trace["t_s"][step_tick:] - scenario.step_time_s
    rise_s, overshoot_pct = rise_and_overshoot(t_s, expected[step_tick:], 2.0)
    # one period for the crossings; the 5 mA above is 0.25 % of the 2 A step
    assert fig3.scores["current_rise_time_s"] == pytest.approx(rise_s, abs=scenario.control_period_s)
    assert fig3.scores["current_overshoot_pct"] == pytest.approx(overshoot_pct, abs=0.5)


def test_fig3_delay_is_what_separates_it_from_the_continuous_design():
    """The continuous loop of eqs (4)-(5) overshoots 15.7 % (its zero at Ki/Kp = 1258 rad/s over zeta = 0.704);
    the bench's loop is sampled with 1.5 periods of delay: its sampled closed form tends to the continuous one
    as the period shrinks, and the 20 kHz bench lies between them and the 10 kHz loop."""
    t_s = np.linspace(0, 0.009, 90001)
    _, continuous = rise_and_overshoot(t_s, continuous_closed_form(t_s), 1.0)
    overshoots = []
    for period_s in (1e-4, 5e-5, 1e-5):
        ticks = round(0.009 / period_s)
        y = sampled_closed_form(period_s, ticks, 0, 1.0, lsb_a=1e-9, lsb_v=1e-9)
        overshoots.append(rise_and_overshoot(period_s * np.arange(ticks), y, 1.0)[1])
    assert continuous == pytest.approx(15.72, abs=0.01)
    assert overshoots[0] > overshoots[1] > overshoots[2] > continuous
    assert overshoots[2] == pytest.approx(continuous, abs=1.0)  # 1.5 x 10 us of delay: within 1 % point


# -- Fig. 6 and Table II -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fig6(tmp_path_factory):
    """Every strategy at the scenario's 40 V input, at 120 V, and at 40 V with the speed PI fed the voltage
    saturation; and the speed-loop kind's Table II."""
    bench = Bench(tmp_path_factory.mktemp("fig6"), rrd=False, page=False)
    return {
        "40": bench.compare(FIG6, folder=bench.out / "40"),
        "120": bench.compare(FIG6, overrides=INPUT_120_V, folder=bench.out / "120"),
        "aware": bench.compare(FIG6, ["conditioned", "tracking"], folder=bench.out / "aware",
                               overrides={"controller.speed_sees_voltage_limit": True}),
        "speed_loop": bench.compare("espina_table2_no_load", folder=bench.out / "speed_loop"),
    }


def test_every_strategy_runs_in_lockstep(fig6):
    scenario = load_scenario(FIG6)
    for report in (fig6["40"], fig6["120"]):
        assert list(report.results) == list(STRATEGIES)
        for name, result in report.results.items():
            trace = result.trace
            assert len(trace["t_s"]) == scenario.periods + 1, name
            assert result.complete and result.fault is None, name
            assert result.timing["missing_commands"] == 0, name
            # the telemetry of every answered tick was filed
            assert np.isfinite(trace["integrator_nm"][:-1]).all() and np.isfinite(trace["iq_ref_a"][:-1]).all()


def test_fig6_voltage_saturates_only_at_the_lowered_input(fig6):
    for name, result in fig6["40"].results.items():
        assert result.scores["voltage_saturated_time_s"] > 0.02, name   # over the second half of the rise
    for name in ("clamp", "dead_zone", "conditioned", "tracking", "tracking_gain"):
        assert fig6["120"].results[name].scores["voltage_saturated_time_s"] < 0.005, name


def test_fig6_the_voltage_limit_winds_the_saturation_based_strategies_up(fig6):
    """Conditioned and tracking stop integrating only while the torque limit saturates the speed PI's output;
    with the q current held by the voltage limit they integrate an error they cannot act on and overshoot more
    than at 120 V. Fed the voltage saturation (``speed_sees_voltage_limit``) they overshoot less again."""
    for name in ("conditioned", "tracking"):
        low, normal = fig6["40"].results[name].scores, fig6["120"].results[name].scores
        aware = fig6["aware"].results[name].scores
        assert low["overshoot"] > normal["overshoot"] + 0.3, name
        assert aware["overshoot"] < low["overshoot"] - 0.3, name
        assert low["rise_time_s"] > normal["rise_time_s"] + 0.005, name  # the voltage limit slows the rise


def test_fig6_no_anti_windup_is_held_by_the_base_speed(fig6):
    """Without anti-windup the integrator runs away at either input (it leaves the telemetry's range), and the
    speed overshoots to where the converter's voltage runs out: lambda P w = the limit, w = 28.3 V / 0.184
    V s/rad = 154 rad/s at 40 V, against 188 rad/s at 120 V."""
    limit_v = load_scenario(FIG6).plant.converter.voltage_limit_v
    base_speed = limit_v / (M.magnet_flux_wb * M.pole_pairs)
    low, normal = fig6["40"].results["none"].scores, fig6["120"].results["none"].scores
    assert low["peak_value"] < base_speed < normal["peak_value"]
    assert low["peak_integrator_nm"] > 30 and normal["peak_integrator_nm"] > 30


def test_table2_in_full_foc_agrees_with_the_speed_loop_kind(fig6):
    """At 120 V the voltage never limits, and the two kinds differ by where the current loop runs: inside the
    plant, continuous, in the speed-loop kind; in the controller, sampled at 20 kHz with 1.5 periods of delay,
    here. That delay lets the current lag each step of iq* by ~75 us more: the speed differs by about
    k_t x 5.8 A x 75 us / J = 0.15 rad/s where iq* falls from the limit; M_p within 2x that. Times within
    0.5 ms: the speed crosses its thresholds at ~2,000 rad/s^2 (rise) but settles slowly (0.5 rad/s band)."""
    foc, speed_loop = fig6["120"].results, fig6["speed_loop"].results
    for name in ("clamp", "dead_zone", "conditioned", "tracking", "tracking_gain"):
        ours, theirs = foc[name].scores, speed_loop[name].scores
        assert ours["overshoot"] == pytest.approx(theirs["overshoot"], abs=0.3), name
        for key in ("rise_time_s", "peak_time_s", "settling_time_s"):
            assert ours[key] == pytest.approx(theirs[key], abs=5e-4), (name, key)


def test_the_report_states_the_bus_load_of_the_rate(fig6):
    """3 frames a 50 us period x 135 bits (8 bytes, worst-case stuffing) = 8.1 Mbit/s: 810 % of 1 Mbit/s. The
    bench's own count of the run (feedback, telemetry, answer, and the reference and status every 10 ms) is
    above it by those two frames every 10 ms, 27 kbit/s, and by at most 20 frames over the run (the last tick's
    three, STOP, the final status, the status on each change of the voltage flag)."""
    load = bus_load(PERIOD_S)
    assert load["bits_per_s"] == 3 * classic_frame_bits(8) / PERIOD_S == 8.1e6
    assert load["load_pct_at_1000_kbit_s"] == pytest.approx(810.0)
    assert load["load_pct_at_500_kbit_s"] == pytest.approx(1620.0)
    result = fig6["120"].results["conditioned"]
    assert result.scores["bus_load_at_1000_kbit_s_pct"] == pytest.approx(810.0)   # report.json's results
    assert result.scores["bus_load_at_500_kbit_s_pct"] == pytest.approx(1620.0)
    extra = result.timing["bits_per_s"] - load["bits_per_s"] - 2 * 135 / 0.01
    assert 0 <= extra <= 20 * 135 / load_scenario(FIG6).duration_s
    assert "810 % of 1 Mbit/s" in (fig6["120"].folder / "report.md").read_text()


# -- the controller's parts ----------------------------------------------------------------------------

def test_current_pis_hold_both_integrators_at_the_voltage_limit():
    """Conditioned integration (eq (12) on both axes) on the vector limit: the vector is scaled onto the
    limit, its angle kept, and neither integrator moves; inside the limit both integrate Ki T e."""
    from harness.controllers.foc import DqCurrentPI

    pi = DqCurrentPI(16.06, 20200.0, 28.3, PERIOD_S)
    vd, vq, limited = pi.update(0.0, 5.8, 0.0, 0.0)           # Kp x 5.8 A = 93 V > 28.3 V
    assert limited and math.hypot(vd, vq) == pytest.approx(28.3) and vd == 0.0
    assert (pi.xd_v, pi.xq_v) == (0.0, 0.0)
    vd, vq, limited = pi.update(0.1, 1.0, 0.0, 0.0)
    assert not limited and (vd, vq) == pytest.approx((1.606, 16.06))
    assert (pi.xd_v, pi.xq_v) == pytest.approx((20200 * PERIOD_S * 0.1, 20200 * PERIOD_S * 1.0))


def test_the_speed_pi_told_of_the_achieved_torque():
    """``achieved_output``: conditioned holds its integrator when the output is not what the plant follows,
    tracking feeds back u - achieved (eq (13) with the achieved output for u_sat); none ignores it."""
    from harness.controllers.speed import PiGains, STRATEGIES as S

    gains = PiGains(0.393, 123.0)
    conditioned = S["conditioned"](gains, 1.6, 1e-4)
    conditioned.update(1.0, achieved_output=0.2)                # u = 0.393 < 1.6, but the plant makes 0.2
    assert conditioned.integrator == 0.0
    conditioned.update(1.0)
    assert conditioned.integrator == pytest.approx(123.0 * 1e-4)
    tracking = S["tracking"](gains, 1.6, 1e-4, tracking_time_constant_s=2e-3)
    tracking.update(1.0, achieved_output=0.2)
    assert tracking.integrator == pytest.approx(1e-4 * (123.0 - (0.393 - 0.2) / 2e-3))
    none = S["none"](gains, 1.6, 1e-4)
    none.update(1.0, achieved_output=0.2)
    assert none.integrator == pytest.approx(123.0 * 1e-4)


def test_the_speed_pi_runs_every_second_tick(fig6):
    """speed_every_ticks = 2: the speed PI samples at the even ticks, and FocTelemetry's integrator is the one
    that produced the sample's output (I[k], the PiOutput's): it changes only from an odd tick to the even one
    after it, never the other way (Fig. 1's outer loop at 10 kHz over the 20 kHz current loop)."""
    integrator = fig6["120"].results["tracking"].trace["integrator_nm"][:-1]
    steps = np.flatnonzero(np.diff(integrator))  # index j: tick j to tick j + 1
    assert steps.size > 100 and (steps % 2 == 1).all()


@pytest.mark.parametrize(("overrides", "message"), [
    ({"reference.steps": [{"time_s": 0.001, "iq_a": 20.0}]},
     r"\[reference\] steps\[0\] iq_a: 20 A is beyond what FocReference's IqRef carries"),
    ({"reference.initial_rad_s": 1.0}, r"\[reference\] initial_rad_s: a current-mode reference starts from initial_a"),
    ({"controller.speed_every_ticks": 0}, r"\[controller\] speed_every_ticks: expected an integer"),
    ({"plant.locked_rotor": 1}, r"\[plant\] locked_rotor: expected"),
])
def test_bad_full_foc_scenarios_fail_with_one_line(overrides, message):
    from harness.errors import ScenarioError

    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(FIG3, overrides)
    assert "\n" not in str(info.value)


# -- your own cascade --------------------------------------------------------------------------------------

class OwnCascade:
    """A FocLaw of one's own: the reference cascade behind the interface, answering two floats (no telemetry)."""

    name = "own_cascade"

    def __init__(self, scenario) -> None:
        from harness.controllers.foc import FocController

        self.controller = FocController.from_settings("conditioned", scenario.foc)

    def reset(self, speed_ref_rad_s: float) -> None:
        self.controller.reset(speed_ref_rad_s)

    def update(self, speed_ref_rad_s, speed_rad_s, id_a, iq_a):
        out = self.controller.update(speed_ref_rad_s, speed_rad_s, id_a, iq_a)
        return out.vd_v, out.vq_v


def test_your_own_cascade_runs_as_the_reference_does(tmp_path, fig6):
    """The same arithmetic behind the FocLaw interface gives the reference strategy's trace to the last bit (both
    lockstep, both sampled by the same frames); without telemetry its integrator column stays empty."""
    scenario = load_scenario(FIG6, INPUT_120_V)
    own = Bench(tmp_path, rrd=False, page=False).run(scenario, OwnCascade(scenario))
    reference = fig6["120"].results["conditioned"].trace
    assert own.complete and np.array_equal(own.trace["speed_rad_s"], reference["speed_rad_s"])
    assert np.array_equal(own.trace["vq_command_v"][:-1], reference["vq_command_v"][:-1])
    assert np.isnan(own.trace["integrator_nm"]).all()


def test_a_speed_law_is_refused_before_the_run(tmp_path):
    from examples.laws.back_calculation import from_scenario
    from harness.errors import LawError

    scenario = load_scenario(FIG6)
    with pytest.raises(LawError, match="does not take what a FocLaw's does"):
        Bench(tmp_path, rrd=False, page=False).run(scenario, from_scenario(scenario))


@pytest.mark.parametrize("name", [FIG3, FIG6])
def test_every_view_is_of_a_column_the_trace_has(name):
    """The rerun recorder logs each view's column from the trace (a column it lacks fails the recorder)."""
    from harness.kinds import kind_of

    scenario = load_scenario(name)
    kind = kind_of(scenario)
    columns = [series.column for views in kind.views(scenario).values() for series in views]
    assert columns and set(columns) <= set(kind.columns)


def test_a_run_is_recorded_for_rerun(tmp_path):
    result = Bench(tmp_path, rrd=True, page=False).run(FIG3, "conditioned")
    assert result.complete and (result.files["folder"] / "trace.rrd").stat().st_size > 10_000
