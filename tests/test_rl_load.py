"""Tests of plant/rl_load.py (Ghoshal & John, Section IV) against closed forms.

Each period is integrated exactly (zero-order hold), so a held voltage V
from rest gives i(kT) = V / R (1 - exp(-k T R / L)) at every sample, to
rounding.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.presets import load_preset, load_rl_preset
from plant.rl_load import RlInverterLoad, RlLoadParameters

PERIOD_S = 1e-4


def test_the_preset_is_section_iv():
    params = load_rl_preset("ghoshal_rl_load")
    assert (params.dc_bus_v, params.resistance_ohm, params.inductance_h) == (600.0, 35.0, 0.084)
    assert params.phase_voltage_limit_v == 300.0        # the neutral on the DC mid-point
    assert params.time_constant_s == pytest.approx(2.4e-3)


def test_preset_kinds_do_not_mix():
    with pytest.raises(ValueError, match="not an RL-load preset"):
        load_rl_preset("espina_table1")
    with pytest.raises(ValueError, match="unknown section 'rl_load'"):
        load_preset("ghoshal_rl_load")


@pytest.mark.parametrize(("table", "message"), [
    ({"resistance_ohm": -1.0}, r"rl_load.resistance_ohm must be a finite number > 0, got -1.0"),
    ({"capacitance_f": 1.0}, r"unknown key rl_load.capacitance_f; allowed: dc_bus_v, resistance_ohm"),
    ({"dc_bus_v": True}, r"rl_load.dc_bus_v must be a finite number > 0, got True"),
])
def test_parameters_are_validated(table, message):
    with pytest.raises(ValueError, match=message):
        RlLoadParameters.from_mapping(table)


def test_a_held_voltage_gives_the_exact_exponential():
    params = RlLoadParameters()
    load = RlInverterLoad(params, PERIOD_S)
    volts = (100.0, -50.0, 0.0)
    currents = []
    for _ in range(200):
        load.step(volts)
        currents.append(list(load.currents_a))
    t = np.arange(1, 201)[:, None] * PERIOD_S
    expected = np.array(volts) / params.resistance_ohm * (1 - np.exp(-t / params.time_constant_s))
    np.testing.assert_allclose(currents, expected, rtol=0, atol=1e-12)


def test_the_bus_clips_each_phase_at_half_the_dc_voltage():
    load = RlInverterLoad(RlLoadParameters(), PERIOD_S)
    load.step((450.0, -301.0, 299.0))
    assert load.applied_v == [300.0, -300.0, 299.0]
    assert load.limited == [True, True, False]


def test_sinusoidal_steady_state_is_v_over_z():
    """A sampled sine held each period: the current's fundamental is V/|Z| within the hold's
    sinc and half-period lag (|1 - sinc(wT/2)| < (wT)^2 / 24, lag wT/2)."""
    params = RlLoadParameters()
    omega, amplitude_v = 314.0, 200.0
    load = RlInverterLoad(params, PERIOD_S)
    samples = 20000
    ia = []
    for k in range(samples):
        ia.append(load.currents_a[0])
        load.step((amplitude_v * math.sin(omega * k * PERIOD_S), 0.0, 0.0))
    t = np.arange(samples) * PERIOD_S
    window = t >= 0.2                          # 80 time constants: the transient is gone
    basis = np.column_stack([np.sin(omega * t[window]), np.cos(omega * t[window])])
    fit, *_ = np.linalg.lstsq(basis, np.array(ia)[window], rcond=None)
    measured = complex(fit[0], fit[1])
    expected = amplitude_v / params.impedance_ohm(omega) * np.exp(-1j * omega * PERIOD_S / 2)
    theta = omega * PERIOD_S
    assert abs(measured) == pytest.approx(abs(expected), rel=theta ** 2 / 24 + 1e-6)
    assert np.angle(measured / expected) == pytest.approx(0.0, abs=theta ** 2)
