"""The fits of Espina et al.'s unprinted parameters (harness/reproduce/espina_fits.py): the minimisers on
functions whose minimum is known, eq (9)'s damping against the roots of its characteristic polynomial, and
the stored fitted values against the bench."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.analysis.fitting import golden_section, grid_then_golden, nelder_mead, relative_least_squares
from harness.analysis.tuning import SecondOrder, step_overshoot
from harness.reproduce import STUDIES, espina_fits
from harness.reproduce.items import StudyContext
from harness.reproduce.runner import make_bench


def test_golden_section_finds_a_parabola_s_vertex():
    calls = []

    def f(x):
        calls.append(x)
        return (x - 0.3) ** 2 + 1.0

    found = golden_section(f, 0.0, 1.0, tolerance=1e-6)
    # The bracket shrinks by 0.618 an evaluation: 1e-6 from 1 takes ln(1e6)/ln(1.618) = 28.7, plus the two first.
    assert abs(found.x[0] - 0.3) < 1e-6
    assert found.value == pytest.approx(1.0, abs=1e-12)
    assert found.evaluations == len(calls) <= 31


def test_golden_section_returns_the_best_point_evaluated_on_a_step_function():
    # A unimodal staircase (the bench's peak time moves by whole periods): the lowest step, |x - 0.42| < 0.01.
    found = golden_section(lambda x: math.floor(abs(x - 0.42) * 100.0), 0.0, 1.0, tolerance=1e-4)
    assert abs(found.x[0] - 0.42) < 0.01 and found.value == 0.0


def test_grid_then_golden_escapes_the_local_minimum_golden_alone_falls_into():
    def f(x):  # two wells: a wide shallow one at 0.8, a narrow deep one at 3.6
        return min((x - 0.8) ** 2 + 0.5, 50.0 * (x - 3.6) ** 2 - 1.0)

    assert abs(golden_section(f, 0.0, 4.0, tolerance=1e-6).x[0] - 0.8) < 1e-5  # the trap
    found = grid_then_golden(f, np.linspace(0.0, 4.0, 9), tolerance=1e-6)
    assert abs(found.x[0] - 3.6) < 1e-6 and found.value == pytest.approx(-1.0, abs=1e-9)


def test_nelder_mead_finds_rosenbrock_s_minimum():
    def rosenbrock(x):
        return (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2

    found = nelder_mead(rosenbrock, [-1.2, 1.0], [0.5, 0.5], tolerance=1e-8, max_evaluations=2000)
    assert np.allclose(found.x, [1.0, 1.0], atol=1e-5)
    assert found.value < 1e-9


def test_nelder_mead_treats_nan_as_worst():
    def f(x):  # undefined (a run that never settled) beyond x0 > 2
        return math.nan if x[0] > 2.0 else (x[0] - 1.5) ** 2 + (x[1] + 0.5) ** 2

    found = nelder_mead(f, [0.0, 0.0], [1.0, 1.0], tolerance=1e-7, max_evaluations=500)
    assert np.allclose(found.x, [1.5, -0.5], atol=1e-5)


def test_relative_least_squares():
    assert relative_least_squares([2.0, 110.0], [1.0, 100.0]) == pytest.approx(1.0 + 0.01)
    assert math.isnan(relative_least_squares([math.nan], [1.0]))


def _step_from_roots(numerator, denominator, t_s):
    """The step response of numerator(s) / denominator(s) by partial fractions over numpy.roots (simple
    poles): y = N(0)/D(0) + sum over poles p of N(p) / (p D'(p)) exp(p t)."""
    poles = np.roots(denominator)
    derivative = np.polyder(denominator)
    y = np.full(t_s.shape, np.polyval(numerator, 0.0) / np.polyval(denominator, 0.0), dtype=complex)
    for p in poles:
        y += np.polyval(numerator, p) / (p * np.polyval(derivative, p)) * np.exp(p * t_s)
    return y.real


@pytest.mark.parametrize("friction_nm_s", [0.05, 5e-5])
def test_damping_against_the_roots_of_eq_9(friction_nm_s):
    kp, ki, inertia = 0.393, 123.0, 0.8e-3  # eq (7), Table I
    d = espina_fits.damping(kp, ki, inertia, friction_nm_s)
    denominator = [inertia, friction_nm_s + kp, ki]  # eq (9) times J
    root = np.roots(denominator)[0]
    assert d.wn_rad_s == pytest.approx(abs(root), rel=1e-12)
    assert d.zeta == pytest.approx(-root.real / abs(root), rel=1e-12)
    # The peak of a 1e-7 s grid is within y''/2 (dt/2)^2 < wn^2 (5e-8)^2 = 4e-10 of the true peak.
    t_s = np.arange(0.0, 0.02, 1e-7)
    with_prefilter = _step_from_roots([ki], denominator, t_s)
    without = _step_from_roots([kp, ki], denominator, t_s)
    assert d.overshoot_prefilter_pct == pytest.approx(100.0 * (with_prefilter.max() - 1.0), abs=1e-6)
    assert d.overshoot_no_prefilter_pct == pytest.approx(100.0 * (without.max() - 1.0), abs=1e-6)


def test_the_damping_shift_of_the_bench_s_friction():
    # The figures: zeta 0.707 -> 0.627, the linear overshoot with the pre-filter 4.4 % -> 8.0 %.
    table1, bench = espina_fits.bench_dampings()
    assert (table1.friction_nm_s, bench.friction_nm_s) == (0.05, 5e-5)
    assert table1.zeta == pytest.approx(0.707, abs=1e-3) and bench.zeta == pytest.approx(0.627, abs=1e-3)
    assert round(table1.overshoot_prefilter_pct, 1) == 4.4 and round(bench.overshoot_prefilter_pct, 1) == 8.0
    assert table1.wn_rad_s == pytest.approx(math.sqrt(123.0 / 0.8e-3))


def test_step_overshoot_without_a_zero_is_the_textbook_one():
    overshoot, t_p = step_overshoot(SecondOrder(zeta=0.5, wn_rad_s=100.0))
    assert overshoot == pytest.approx(math.exp(-math.pi * 0.5 / math.sqrt(0.75)), rel=1e-12)
    assert t_p == pytest.approx(math.pi / (100.0 * math.sqrt(0.75)), rel=1e-12)
    with pytest.raises(ValueError):
        step_overshoot(SecondOrder(zeta=1.0, wn_rad_s=100.0))


def test_the_study_is_registered_after_the_tables():
    assert STUDIES.index("espina_fits") == STUDIES.index("espina_tables") + 1


@pytest.mark.parametrize("fit", espina_fits.FITS, ids=lambda fit: fit.name)
def test_the_stored_fits_reproduce_their_objective_on_the_bench(fit, tmp_path):
    # Lockstep is deterministic: the same runs give the same scores to the last bit on this platform; the
    # stored objective is printed to 6 significant digits, so 1e-5 relative is ten times its rounding.
    runner = espina_fits.Runner(StudyContext(out=tmp_path, quick=True, make_bench=make_bench))
    rows = espina_fits.residuals(runner, fit, espina_fits.FITTED)
    assert espina_fits.objective(rows) == pytest.approx(espina_fits.FITTED_OBJECTIVES[fit.name], rel=1e-5)
    chosen = espina_fits.objective(espina_fits.residuals(runner, fit, espina_fits.CHOSEN))
    assert espina_fits.objective(rows) <= chosen


def test_the_scenarios_hold_the_readings_the_study_says():
    from harness.api import load_scenario

    for name in (espina_fits.TABLE2, espina_fits.TABLE3):
        settings = load_scenario(name).controller
        held = {
            "torque_limit_table2_nm" if name == espina_fits.TABLE2 else "torque_limit_table3_nm":
                settings.torque_limit_nm,
            "tracking_time_constant_s": settings.tracking_time_constant_s,
            "tracking_gain": settings.tracking_gain,
            "dead_zone_limit_nm": settings.dead_zone_limit_nm or settings.torque_limit_nm,
            "dead_zone_gain": settings.dead_zone_gain or settings.gains.ki_nm_per_rad,
        }
        for field, value in held.items():
            source = espina_fits.FITTED if espina_fits.SCENARIO_HOLDS[field] == "fitted" else espina_fits.CHOSEN
            assert value == getattr(source, field), (name, field)
