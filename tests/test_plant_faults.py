"""The plant faults of ``[[faults]]`` (inertia_step, load_step, dc_bus_dip): the plant models' changes, the
schedule the sides share, and whole bench runs through ``hil run``.

References are independent of the code under test:

* the shaft, eq (6) of Espina et al. at zero current command: J_eff dw/dt = -B w - T_load, solved in closed
  form. The drive's current PI rejects the back-EMF ramp with an iq lag lambda P dw/dt / Ki (the same
  argument as tests/test_plant.py's steady speed), which adds dJ = kt lambda P / Ki to the inertia
  (0.31 % of Table I's J); what is left is the current loop's own transient, decayed by
  exp(-sigma t), sigma = (R + Kp) / (2 Lq) its decay rate, from the loop's start;
* the converter: a dip of its input by f is the converter with f x its input line voltage
  (plant/params.py's ConverterParameters), and the drive's steady voltage at id = 0, iq = I and speed w is
  (vd, vq) = (-Lq P w I, R I + lambda P w), eqs (1)-(2);
* the RL load (Ghoshal and John, Section IV): a held voltage V from rest gives i(kT) = V / R (1 - a^k),
  a = exp(-R T / L) (zero-order hold, exact at the samples);
* a bench run without the fault, run beside the faulted one: before the fault's tick the two are the same
  (the same lockstep run), and at its first period the speed falls by dT T / J more than without it.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import run_hil, set_args
from harness.faults.plant import PlantChange, PlantFaultSchedule
from harness.faults.record import FaultRecord
from harness.faults.spec import FaultSpec
from plant.params import DriveParameters
from plant.pmsm_drive import PmsmDrive
from plant.rl_load import RlInverterLoad, RlLoadParameters

NO_SPEED_J_KG_M2 = 1e9  # as in tests/test_plant.py: the shaft does not move over the test


def drive(**sections: dict) -> PmsmDrive:
    return PmsmDrive(DriveParameters.from_mapping(sections))


def current_loop_inertia_kg_m2(p: DriveParameters) -> float:
    """dJ = kt lambda P / Ki: what the current PI's lag behind the back-EMF ramp adds to J."""
    m = p.motor
    return m.torque_constant_nm_per_a * m.magnet_flux_wb * m.pole_pairs / p.current_loop.ki_v_per_a_s


def current_loop_decay_per_s(p: DriveParameters) -> float:
    """sigma of L s^2 + (R + Kp) s + Ki (eq (5) with Lq): the current loop's transient decays as exp(-sigma t)."""
    return (p.motor.stator_resistance_ohm + p.current_loop.kp_v_per_a) / (2 * p.motor.q_inductance_h)


def coast(w0_rad_s: float, load_nm: float, j_kg_m2: float, b_nm_s: float, t_s: float) -> float:
    """w(t) of J dw/dt = -B w - T_load from w0 (eq (6) at zero electrical torque)."""
    decay = math.exp(-b_nm_s * t_s / j_kg_m2)
    return w0_rad_s * decay - load_nm / b_nm_s * (1.0 - decay)


# --------------------------------------------------------------------------
# (a) PmsmDrive alone


SETTLE_S, WINDOW_S = 5e-3, 20e-3


@pytest.mark.parametrize("inertia_factor", [1.0, 2.0, 0.5])
def test_load_step_decelerates_at_load_over_inertia(inertia_factor):
    # Zero torque command, a load dT: after the current loop's transient, w follows eq (6) with
    # J_eff = f J + dJ. The transient's share of the deceleration at SETTLE_S is at most
    # dJ / (f J) exp(-sigma SETTLE_S) (1.4e-5 at f = 1); RK4 adds nothing visible (the shaft is a
    # first-order mode of rate B / J_eff).
    d = drive()
    p, m = d.params, d.params.motor
    d.set_factors(inertia_factor=inertia_factor)
    load_nm = 0.5
    d.step(0.0, load_nm, SETTLE_S)
    w1 = d.speed_rad_s
    d.step(0.0, load_nm, WINDOW_S)
    j_kg_m2 = inertia_factor * m.inertia_kg_m2
    dj = current_loop_inertia_kg_m2(p)
    expected = coast(w1, load_nm, j_kg_m2 + dj, m.viscous_friction_nm_s, WINDOW_S)
    change = expected - w1
    rel = dj / j_kg_m2 * math.exp(-current_loop_decay_per_s(p) * SETTLE_S)
    assert d.speed_rad_s - w1 == pytest.approx(change, rel=rel)
    # the mean deceleration is -dT / (f J), to the current loop's and the friction's shares
    mean_rad_s2 = (d.speed_rad_s - w1) / WINDOW_S
    friction_share = m.viscous_friction_nm_s * abs(d.speed_rad_s) / load_nm
    assert mean_rad_s2 == pytest.approx(-load_nm / j_kg_m2, rel=dj / j_kg_m2 + friction_share + rel)
    assert d.inertia_kg_m2 == j_kg_m2


@pytest.mark.parametrize("inertia_factor", [2.0, 0.5, 10.0])
def test_inertia_step_mid_run_divides_the_deceleration(inertia_factor):
    # The same load before and after an inertia step taken at speed: the speed is continuous across
    # it, and each window follows eq (6) with its own J_eff; their mean decelerations are in the ratio
    # (J + dJ) / (f J + dJ) (1 / f but for the current loop's share).
    d = drive()
    p, m = d.params, d.params.motor
    dj, b = current_loop_inertia_kg_m2(p), m.viscous_friction_nm_s
    load_nm = 0.3
    d.step(0.0, load_nm, SETTLE_S)
    w0 = d.speed_rad_s
    d.step(0.0, load_nm, WINDOW_S)
    w1 = d.speed_rad_s
    d.set_factors(inertia_factor=inertia_factor)
    assert d.speed_rad_s == w1
    d.step(0.0, load_nm, WINDOW_S)
    w2 = d.speed_rad_s
    # At the step the iq lag behind the back-EMF ramp must go from lambda P a0 / Ki to lambda P a1 / Ki
    # (a0, a1 the decelerations before and after); the current loop gets there with the time integral
    # t_d = (R + Kp) / Ki of its error to a ramp (the final value theorem on
    # 1 / (s (L s^2 + (R + Kp) s + Ki))). Its share of the window's fall: dJ / J_eff1 |a1 - a0| / |a1|
    # t_d / WINDOW_S (1.3e-4 at f = 10), allowed 1.5 x for the terms of higher order.
    sigma = current_loop_decay_per_s(p)
    t_d = (m.stator_resistance_ohm + p.current_loop.kp_v_per_a) / p.current_loop.ki_v_per_a_s
    j0, j1 = m.inertia_kg_m2 + dj, inertia_factor * m.inertia_kg_m2 + dj
    rel_before = dj / m.inertia_kg_m2 * math.exp(-sigma * SETTLE_S)
    rel_after = 1.5 * dj / j1 * abs(j1 / j0 - 1) * t_d / WINDOW_S + rel_before
    assert w1 - w0 == pytest.approx(coast(w0, load_nm, m.inertia_kg_m2 + dj, b, WINDOW_S) - w0, rel=rel_before)
    assert w2 - w1 == pytest.approx(
        coast(w1, load_nm, inertia_factor * m.inertia_kg_m2 + dj, b, WINDOW_S) - w1, rel=rel_after)
    ratio = (w2 - w1) / (w1 - w0)
    # 1 / f, to the current loop's share of each J_eff and the friction's B WINDOW_S / J of each window
    assert ratio == pytest.approx(1 / inertia_factor, rel=dj / (inertia_factor * m.inertia_kg_m2) + dj / m.inertia_kg_m2
                                  + 2 * b * WINDOW_S / (inertia_factor * m.inertia_kg_m2) + rel_after)


def steady_voltage_v(p: DriveParameters, speed_rad_s: float, iq_a: float) -> float:
    """|v_dq| at id = 0, iq = I and speed w in steady state, eqs (1)-(2)."""
    m = p.motor
    we = m.pole_pairs * speed_rad_s
    return math.hypot(-m.q_inductance_h * we * iq_a, m.stator_resistance_ohm * iq_a + m.magnet_flux_wb * we)


def test_supply_dip_lowers_the_voltage_limit_and_limits_the_drive():
    # 150 rad/s (held: no-speed inertia) and iq = 1 A need 30.5 V, well inside Table I's converter
    # (84.9 V at 120 V line rms); a dip to 0.8 x that need puts the drive on its limit.
    d = drive(motor={"inertia_kg_m2": NO_SPEED_J_KG_M2})
    p = d.params
    speed_rad_s, iq_a = 150.0, 1.0
    need_v = steady_voltage_v(p, speed_rad_s, iq_a)
    nominal_v = p.converter.voltage_limit_v
    assert need_v < 0.5 * nominal_v
    torque_nm = iq_a * p.motor.torque_constant_nm_per_a
    d.reset(speed_rad_s)
    period_s = 1e-3
    for _ in range(20):  # 20 ms: the current loop's transient is gone (exp(-sigma t) < 1e-9)
        d.step(torque_nm, 0.0, period_s)
    assert not d.voltage_limited and d.voltage_limited_s == 0.0
    assert math.hypot(d.vd_v, d.vq_v) == pytest.approx(need_v, rel=1e-6)
    assert d.iq_a == pytest.approx(iq_a, rel=1e-6)

    factor = 0.8 * need_v / nominal_v
    d.set_factors(supply_factor=factor)
    assert d.voltage_limit_v == nominal_v * factor
    assert d.voltage_limited  # at once: the converter's output is the PI's, clipped at the new limit
    for _ in range(20):
        d.step(torque_nm, 0.0, period_s)
    assert d.voltage_limited and d.voltage_limited_s == pytest.approx(period_s, rel=1e-9)
    assert math.hypot(d.vd_v, d.vq_v) == pytest.approx(factor * nominal_v, rel=1e-12)
    assert d.iq_a < 0.9 * iq_a  # the torque it cannot make any more
    d.set_factors()
    for _ in range(20):
        d.step(torque_nm, 0.0, period_s)
    assert not d.voltage_limited and d.iq_a == pytest.approx(iq_a, rel=1e-6)


def test_supply_dip_is_the_converter_on_a_lower_input_voltage():
    # ConverterParameters derives the limit from the input line voltage: a drive dipped to f behaves
    # as one built on f x 120 V, to the rounding of the limit (one ulp, carried through the run).
    factor = 0.35
    dipped = drive()
    dipped.set_factors(supply_factor=factor)
    low = drive(converter={"input_line_voltage_rms_v": factor * 120.0})
    assert dipped.voltage_limit_v == pytest.approx(low.voltage_limit_v, rel=4 * np.finfo(float).eps)
    for d in (dipped, low):
        for _ in range(100):  # full torque from rest into the (lower) limit
            d.step(1.6, 0.1, 1e-3)
    assert dipped.voltage_limited_s > 0
    for name in ("speed_rad_s", "iq_a", "id_a", "vd_v", "vq_v"):
        assert getattr(dipped, name) == pytest.approx(getattr(low, name), rel=1e-9, abs=1e-9), name


def test_factors_of_one_give_the_drive_back_bit_for_bit():
    # The closure rebuilt for (1, 1) is the one the drive was built with: the same steps, the same bits.
    changed, untouched = drive(), drive()
    changed.set_factors(3.0, 0.2)
    changed.set_factors(1.0, 1.0)
    for d in (changed, untouched):
        d.reset(20.0)
        for _ in range(50):
            d.step(1.2, 0.2, 1e-3)
    assert (changed.speed_rad_s, changed.iq_a, changed.id_a, changed.angle_rad) == (
        untouched.speed_rad_s, untouched.iq_a, untouched.id_a, untouched.angle_rad)
    assert changed.energy() == untouched.energy()


def test_energy_balance_closes_across_inertia_steps():
    # The kinetic energy an inertia step makes at the speed of the moment is kept out of the balance:
    # converter out = copper + magnetic + friction + load + kinetic change, as without a step. Bound
    # as tests/test_plant.py's: RK4's (h|s|)^4 / 120 of the largest entry, |s| <= wn + P |w|max.
    d = drive(motor={"viscous_friction_nm_s": 1e-3})
    max_speed = 0.0
    for factor, torque_nm, load_nm in ((1.0, 0.8, 0.0), (3.0, 0.8, 0.2), (0.5, -0.4, 0.2), (1.0, 0.2, 0.0)):
        d.set_factors(inertia_factor=factor)
        for _ in range(100):
            d.step(torque_nm, load_nm, 1e-4)
            max_speed = max(max_speed, abs(d.speed_rad_s))
    e = d.energy()
    residual = e.converter_out_j - (e.copper_loss_j + e.friction_j + e.load_work_j
                                    + e.magnetic_change_j + e.kinetic_change_j)
    p = d.params
    s_max = math.sqrt(p.current_loop.ki_v_per_a_s / p.motor.q_inductance_h) + p.motor.pole_pairs * max_speed
    scale = max(abs(x) for x in (e.converter_out_j, e.copper_loss_j, e.friction_j, e.load_work_j))
    assert abs(residual) <= (p.integration.max_substep_s * s_max) ** 4 / 120 * scale


@pytest.mark.parametrize(("inertia_factor", "supply_factor"), [(0.0, 1.0), (-1.0, 1.0), (math.inf, 1.0),
                                                               (1.0, -0.1), (1.0, math.nan)])
def test_factors_out_of_range_are_refused(inertia_factor, supply_factor):
    with pytest.raises(ValueError, match="factor must be a finite number"):
        drive().set_factors(inertia_factor, supply_factor)


# --------------------------------------------------------------------------
# (b) RlInverterLoad


@pytest.mark.parametrize("factor", [0.5, 0.2, 0.0])
def test_rl_load_under_a_dip_is_clipped_at_the_dipped_half_bus(factor):
    params = RlLoadParameters()
    period_s = 1e-4
    load = RlInverterLoad(params, period_s)
    load.set_supply_factor(factor)
    limit_v = factor * params.dc_bus_v / 2
    assert load.phase_voltage_limit_v == limit_v
    commands_v = (250.0, -280.0, 0.5 * limit_v)   # beyond, beyond (negative), within
    applied_v = (limit_v, -limit_v, 0.5 * limit_v)
    a = math.exp(-period_s * params.resistance_ohm / params.inductance_h)
    for k in range(1, 61):
        load.step(commands_v)
        assert load.applied_v == list(applied_v)
        assert load.limited == [limit_v < 250.0, limit_v < 280.0, False]
        for n in range(3):
            expected_a = applied_v[n] / params.resistance_ohm * (1.0 - a**k)
            assert load.currents_a[n] == pytest.approx(expected_a, rel=1e-12, abs=1e-12)


def test_rl_load_dip_ends_and_the_bus_comes_back():
    load = RlInverterLoad(RlLoadParameters(), 1e-4)
    load.step((250.0, 0.0, 0.0))
    assert load.applied_v[0] == 250.0 and not load.limited[0]
    load.set_supply_factor(0.5)
    load.step((250.0, 0.0, 0.0))
    assert load.applied_v[0] == 150.0 and load.limited[0]
    load.set_supply_factor(1.0)
    load.step((250.0, 0.0, 0.0))
    assert load.applied_v[0] == 250.0 and not load.limited[0]
    with pytest.raises(ValueError, match="factor must be a finite number >= 0"):
        load.set_supply_factor(-0.5)


# --------------------------------------------------------------------------
# The schedule the sides share


def spec(index: int, kind: str, start_s: float, duration_s: float = math.inf, **params) -> FaultSpec:
    return FaultSpec(index, kind, (), start_s, duration_s, 0, 1.0, params)


def test_schedule_combines_the_faults_in_force_and_records_starts_and_ends(tmp_path):
    period_s = 1e-3
    specs = (
        spec(0, "load_step", 0.010, 0.010, load_nm=0.3),      # ticks [10, 20)
        spec(1, "load_step", 0.015, load_nm=-0.1),            # [15, end)
        spec(2, "inertia_step", 0.012, 0.004, factor=2.0),    # [12, 16)
        spec(3, "inertia_step", 0.014, 0.002, factor=3.0),    # [14, 16)
        spec(4, "dc_bus_dip", 0.015, 0.001, factor=0.5),      # [15, 16)
        spec(5, "dc_bus_dip", 0.015, 0.030, factor=0.8),      # [15, 45): beyond the run's last tick asked
        FaultSpec(6, "drop", ("Feedback",), 0.0, math.inf, 0, 1.0, {}),  # not a plant fault
    )
    record = FaultRecord(specs, period_s, 0, tmp_path / "faults.csv")
    schedule = PlantFaultSchedule(specs, period_s, record, "pmsm_drive")
    changes = {k: schedule.at(k) for k in range(30)}
    record.close()
    expected = {10: PlantChange(1.0, 0.3, 1.0), 12: PlantChange(2.0, 0.3, 1.0), 14: PlantChange(6.0, 0.3, 1.0),
                15: PlantChange(6.0, 0.2, 0.4), 16: PlantChange(1.0, 0.2, 0.8), 20: PlantChange(1.0, -0.1, 0.8)}
    assert sorted(k for k, c in changes.items() if c is not None) == sorted(expected)
    for k, change in expected.items():
        got = changes[k]
        assert (got.inertia_factor, got.supply_factor) == (change.inertia_factor, change.supply_factor), k
        assert got.load_nm == pytest.approx(change.load_nm, abs=1e-15), k
    # and in force between: the combination of every window that holds the tick, by brute force
    for k in range(30):
        active = [s for s in specs[:6] if s.ticks(period_s)[0] <= k < s.ticks(period_s)[1]]
        assert schedule.active(k) == active
    summary = record.summary()
    assert [(f["injected"], round(f["first_t_s"] / period_s), round(f["last_t_s"] / period_s))
            for f in summary[:6]] == [(2, 10, 20), (1, 15, 15), (2, 12, 16), (2, 14, 16), (2, 15, 16), (1, 15, 15)]
    assert (summary[6]["injected"], summary[6]["first_t_s"]) == (0, None)
    rows = list(csv.DictReader((tmp_path / "faults.csv").open()))
    assert [(r["tick"], r["fault"], r["direction"], r["frame"], r["action"]) for r in rows[:3]] == [
        ("10", "0", "plant", "pmsm_drive", "load +0.3 N.m from here"),
        ("12", "2", "plant", "pmsm_drive", "inertia x2 from here"),
        ("14", "3", "plant", "pmsm_drive", "inertia x3 from here")]
    assert ("16", "4", "ends") in [(r["tick"], r["fault"], r["action"]) for r in rows]
    assert ("15", "5", "supply x0.8 from here") in [(r["tick"], r["fault"], r["action"]) for r in rows]


def test_no_plant_fault_no_schedule():
    class Scenario:
        faults = (FaultSpec(0, "drop", ("Feedback",), 0.0, math.inf, 0, 1.0, {}),)
        control_period_s = 1e-3

    assert PlantFaultSchedule.of(Scenario, None, "pmsm_drive") is None


# --------------------------------------------------------------------------
# (c) Whole bench runs through hil run (lockstep, python-can's virtual bus)


LOAD_STEP = [{"kind": "load_step", "start_s": 0.15, "load_nm": 0.5}]

COMBINED = [
    {"kind": "load_step", "start_s": 0.1, "duration_s": 0.1, "load_nm": 0.3},
    {"kind": "load_step", "start_s": 0.15, "load_nm": 0.2},
    {"kind": "inertia_step", "start_s": 0.12, "duration_s": 0.05, "factor": 2.0},
    {"kind": "dc_bus_dip", "start_s": 0.14, "duration_s": 0.03, "factor": 0.5},
    {"kind": "dc_bus_dip", "start_s": 0.15, "duration_s": 0.01, "factor": 0.8},
]

DC_BUS_DIP = [{"kind": "dc_bus_dip", "start_s": 0.04, "duration_s": 0.03, "factor": 0.5}]


def read_trace(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, n] for n, name in enumerate(header)}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """``bench(name, bundled, faults, strategy, duration_s)``: the report and trace of ``hil run`` of a
    bundled scenario that lasts ``duration_s`` and has ``faults`` (its ``[[faults]]``, none if empty); each
    distinct run once per module."""
    runs: dict[tuple, tuple[dict, dict[str, np.ndarray], Path]] = {}

    def run(name: str, bundled: str, faults: list[dict], strategy: str, duration_s: float):
        key = (name, bundled, json.dumps(faults), strategy, duration_s)
        if key not in runs:
            folder = tmp_path_factory.mktemp(name)
            overrides = {"scenario.duration_s": duration_s, **({"faults": faults} if faults else {})}
            out = folder / "out"
            done = run_hil("run", bundled, *set_args(overrides), "--strategy", strategy, "--out", str(out))
            assert done.returncode == 0, done.stderr
            report = json.loads((out / "report.json").read_text())
            runs[key] = (report, read_trace(out / f"trace_{strategy}.csv"), out)
        return runs[key]

    return run


def speed_run(bench, name: str, faults: list[dict]):
    return bench(name, "espina_table2_1khz", faults, "conditioned", 0.3)


def test_bench_load_step_dips_the_speed_and_the_integral_action_recovers_it(bench):
    report, trace, out = speed_run(bench, "load_step", LOAD_STEP)
    _, clean, _ = speed_run(bench, "no_fault", [])
    result = report["results"]["conditioned"]
    assert result["complete"] and result["fault"] is None
    (fault,) = result["faults"]
    assert (fault["kind"], fault["load_nm"], fault["injected"]) == ("load_step", 0.5, 1)  # to the end: no "ends"
    assert fault["first_t_s"] == pytest.approx(0.15)
    rows = list(csv.DictReader((out / "faults_conditioned.csv").open()))
    assert [(r["tick"], r["kind"], r["direction"], r["action"]) for r in rows] == [
        ("150", "load_step", "plant", "load +0.5 N.m from here")]

    first, last = 150, len(trace["t_s"]) - 1  # the last row describes no period (NaN)
    assert trace["t_s"][first] == pytest.approx(0.15)
    np.testing.assert_array_equal(trace["load_torque_nm"][:first], clean["load_torque_nm"][:first])
    np.testing.assert_array_equal(trace["load_torque_nm"][first:last], clean["load_torque_nm"][first:last] + 0.5)
    # Up to the fault's tick the two runs are one (lockstep): the same speeds, the same commands.
    np.testing.assert_array_equal(trace["speed_rad_s"][:first + 1], clean["speed_rad_s"][:first + 1])
    np.testing.assert_array_equal(trace["torque_applied_nm"][:first + 2], clean["torque_applied_nm"][:first + 2])
    # Over its first period the torque applied is the same in both (the controller has not seen the
    # load yet): the speed falls by dT T / J more, to the current loop's share dJ / J and the friction's
    # B T / J of it.
    p = DriveParameters()
    period_s, j = 1e-3, p.motor.inertia_kg_m2
    extra_fall = clean["speed_rad_s"][first + 1] - trace["speed_rad_s"][first + 1]
    assert extra_fall == pytest.approx(0.5 * period_s / j, rel=current_loop_inertia_kg_m2(p) / j
                                       + p.motor.viscous_friction_nm_s * period_s / j)
    # The speed dips (more than that first period's fall, as the loop's delay lets it go on) ...
    window = slice(first, last)
    dip_rad_s = clean["speed_rad_s"][window].min() - trace["speed_rad_s"][window].min()
    assert dip_rad_s > 2 * 0.5 * period_s / j
    # ... and the PI's integral brings it back: within the scenario's settling band (0.5 % of 100 rad/s)
    # over the last 50 ms, with 0.5 N.m more torque applied than without the fault (to the TorqueRef LSB
    # and what the speed still moves: J |dw/dt| < 1e-4 N.m there).
    tail = slice(last - 50, last)
    assert np.all(np.abs(trace["speed_rad_s"][tail] - 100.0) < 0.5)
    extra_torque_nm = trace["torque_applied_nm"][tail].mean() - clean["torque_applied_nm"][tail].mean()
    assert extra_torque_nm == pytest.approx(0.5, abs=1e-3)


def test_bench_plant_faults_combine_and_runs_repeat(bench):
    report, trace, out = speed_run(bench, "combined", COMBINED)
    report_again, trace_again, _ = speed_run(bench, "combined_again", COMBINED)
    for name in trace:
        if name not in ("tick_lateness_s", "loop_latency_s"):  # wall-clock columns
            np.testing.assert_array_equal(trace[name], trace_again[name], err_msg=name)
    faults = report["results"]["conditioned"]["faults"]
    again = report_again["results"]["conditioned"]["faults"]
    assert faults == again
    assert [(f["kind"], f["injected"]) for f in faults] == [
        ("load_step", 2), ("load_step", 1), ("inertia_step", 2), ("dc_bus_dip", 2), ("dc_bus_dip", 2)]
    assert [(round(f["first_t_s"] / 1e-3), round(f["last_t_s"] / 1e-3)) for f in faults] == [
        (100, 200), (150, 150), (120, 170), (140, 170), (150, 160)]
    # the load applied over [k, k+1) is the sum of the loads in force; the converter's limit at tick
    # k + 1 the product of the dips in force over [k, k+1) (it is state, sampled after the period)
    k = np.arange(len(trace["t_s"]) - 1)
    load_nm = 0.3 * ((k >= 100) & (k < 200)) + 0.2 * (k >= 150)
    np.testing.assert_allclose(trace["load_torque_nm"][:-1], load_nm, rtol=0, atol=1e-15)
    supply = np.where((k >= 140) & (k < 170), 0.5, 1.0) * np.where((k >= 150) & (k < 160), 0.8, 1.0)
    nominal_v = DriveParameters().converter.voltage_limit_v
    np.testing.assert_allclose(trace["voltage_limit_v"][1:], nominal_v * supply, rtol=1e-15)
    assert trace["voltage_limit_v"][0] == nominal_v


def test_bench_dc_bus_dip_clips_the_phase_voltages(bench):
    report, trace, out = bench("dc_bus_dip", "ghoshal_fig13_current_tracking", DC_BUS_DIP, "pr_method2_fixed", 0.1)
    result = report["results"]["pr_method2_fixed"]
    assert result["complete"] and result["fault"] is None
    (fault,) = result["faults"]
    assert (fault["kind"], fault["factor"], fault["injected"]) == ("dc_bus_dip", 0.5, 2)
    assert (fault["first_t_s"], fault["last_t_s"]) == pytest.approx((0.04, 0.07))
    rows = list(csv.DictReader((out / "faults_pr_method2_fixed.csv").open()))
    assert [(r["tick"], r["frame"], r["action"]) for r in rows] == [
        ("400", "rl_load", "supply x0.5 from here"), ("700", "rl_load", "ends")]
    half_bus_v = RlLoadParameters().phase_voltage_limit_v
    ticks = len(trace["t_s"]) - 1
    k = np.arange(ticks)
    limit_v = np.where((k >= 400) & (k < 700), 0.5 * half_bus_v, half_bus_v)
    for phase in "abc":
        applied = trace[f"v{phase}_applied_v"][:ticks]
        # The command applied over [k, k+1) is the answer to tick k - 1 (command_delay_periods = 1;
        # zero volts before the first), clipped at the bus in force.
        command = np.concatenate(([0.0], trace[f"v{phase}_command_v"][:ticks - 1]))
        np.testing.assert_array_equal(applied, np.clip(command, -limit_v, limit_v))
        np.testing.assert_array_equal(trace[f"voltage_limited_{phase}"][:ticks], np.abs(command) > limit_v)
        # 4 A rms through |Z| = |35 + j 314 x 0.084| ohm needs 248 V peak: the dip's 150 V clips it,
        # the 300 V bus does not.
        assert np.abs(applied[400:700]).max() == 0.5 * half_bus_v
        assert np.abs(applied[:400]).max() < 0.9 * half_bus_v and np.abs(applied[:400]).max() > 0.5 * half_bus_v
        assert not trace[f"voltage_limited_{phase}"][:400].any()
