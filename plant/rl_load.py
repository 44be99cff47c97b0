"""The second paper's experimental load: a three-phase four-wire inverter on an RL load.

Ghoshal and John, Section IV: DC bus 600 V held constant, the load neutral
tied to the DC bus mid-point, 35 ohm in series with 84 mH in each phase. With
the neutral on the mid-point every phase is its own circuit, and an averaged
(switching-cycle mean) leg can put any voltage in [-Vdc/2, +Vdc/2] across it:

    L di/dt = v - R i,    v = clip(v_command, -Vdc/2, +Vdc/2)

The voltage is held over each control period (the inverter's PWM updates
once a sample), so each period is integrated exactly (zero-order hold):
``i[k+1] = a i[k] + (1 - a) v[k] / R`` with ``a = exp(-R T / L)``.

A dip of the DC bus (the bench's ``dc_bus_dip`` fault) is set between steps
(:meth:`RlInverterLoad.set_supply_factor`): the bus is factor x Vdc, and the
clip above factor x Vdc/2.

=====================  =====  ==============================================
field                  unit   source of the default
=====================  =====  ==============================================
dc_bus_v               V      Section IV, "DC bus was held constant at 600V"
resistance_ohm         ohm    Section IV, 35 ohm per phase
inductance_h           H      Section IV, 84 mH per phase
=====================  =====  ==============================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any



@dataclass(frozen=True)
class RlLoadParameters:
    """One phase of the load and the bus that feeds all three (Ghoshal & John, Section IV)."""

    dc_bus_v: float = 600.0
    resistance_ohm: float = 35.0
    inductance_h: float = 84e-3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (number and math.isfinite(value) and value > 0):
                raise ValueError(f"rl_load.{f.name} must be a finite number > 0, got {value!r}")

    @property
    def phase_voltage_limit_v(self) -> float:
        """The most a leg can put across its phase with the neutral on the mid-point: Vdc / 2."""
        return self.dc_bus_v / 2

    @property
    def time_constant_s(self) -> float:
        return self.inductance_h / self.resistance_ohm

    def impedance_ohm(self, omega_rad_s: float) -> complex:
        return complex(self.resistance_ohm, omega_rad_s * self.inductance_h)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], base: RlLoadParameters | None = None) -> RlLoadParameters:
        """``{"dc_bus_v": ..., ...}`` over ``base``; ValueError naming the key and the allowed ones."""
        allowed = [f.name for f in fields(cls)]
        for key in table:
            if key not in allowed:
                raise ValueError(f"unknown key rl_load.{key}; allowed: {', '.join(allowed)}")
        return replace(base or cls(), **table)


class RlInverterLoad:
    """Three independent phases, stepped one control period at a time.

    :meth:`set_supply_factor` dips the bus for the steps that follow (``phase_voltage_limit_v``).
    """

    def __init__(self, params: RlLoadParameters, period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s!r}")
        self.params = params
        self.period_s = period_s
        self._decay = math.exp(-period_s / params.time_constant_s)
        self._gain_a_per_v = (1.0 - self._decay) / params.resistance_ohm
        self._supply_factor = 1.0
        self._limit_v = params.phase_voltage_limit_v
        self.currents_a = [0.0, 0.0, 0.0]
        self.applied_v = [0.0, 0.0, 0.0]
        self.limited = [False, False, False]

    def reset(self, currents_a: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.currents_a = [float(i) for i in currents_a]
        self.applied_v = [0.0, 0.0, 0.0]
        self.limited = [False, False, False]

    @property
    def supply_factor(self) -> float:
        """The DC bus in force, as a fraction of ``params.dc_bus_v``."""
        return self._supply_factor

    @property
    def phase_voltage_limit_v(self) -> float:
        """The most a leg can put across its phase now: Vdc/2 x the supply factor."""
        return self._limit_v

    def set_supply_factor(self, factor: float) -> None:
        """From the next step on, the DC bus is ``factor`` x its own (a dip: 0 <= factor < 1), and each
        leg's voltage is clipped at ``factor`` x Vdc/2; 1 restores it. The currents are kept."""
        if not (math.isfinite(factor) and factor >= 0):
            raise ValueError(f"factor must be a finite number >= 0, got {factor!r}")
        self._supply_factor = float(factor)
        self._limit_v = self.params.phase_voltage_limit_v * self._supply_factor

    def step(self, commands_v: tuple[float, float, float]) -> None:
        """Apply the phase voltage commands over one period (clipped to the bus in force)."""
        limit_v = self._limit_v
        gain = self._gain_a_per_v
        for n, command_v in enumerate(commands_v):
            applied_v = min(max(command_v, -limit_v), limit_v)
            self.applied_v[n] = applied_v
            self.limited[n] = applied_v != command_v
            self.currents_a[n] = self._decay * self.currents_a[n] + gain * applied_v
