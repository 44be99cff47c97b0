"""The second paper's experimental load: a three-phase four-wire inverter on an RL load.

Ghoshal and John, Section IV: DC bus 600 V held constant, the load neutral
tied to the DC bus mid-point, 35 ohm in series with 84 mH in each phase. With
the neutral on the mid-point every phase is its own circuit, and an averaged
(switching-cycle mean) leg can put any voltage in [-Vdc/2, +Vdc/2] across it:

    L di/dt = v - R i,    v = clip(v_command, -Vdc/2, +Vdc/2)

The voltage is held over each control period (the inverter's PWM updates
once a sample), so each period is integrated exactly (zero-order hold):
``i[k+1] = a i[k] + (1 - a) v[k] / R`` with ``a = exp(-R T / L)``.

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
    """Three independent phases, stepped one control period at a time."""

    def __init__(self, params: RlLoadParameters, period_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s!r}")
        self.params = params
        self.period_s = period_s
        self._decay = math.exp(-period_s / params.time_constant_s)
        self.currents_a = [0.0, 0.0, 0.0]
        self.applied_v = [0.0, 0.0, 0.0]
        self.limited = [False, False, False]

    def reset(self, currents_a: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.currents_a = [float(i) for i in currents_a]
        self.applied_v = [0.0, 0.0, 0.0]
        self.limited = [False, False, False]

    def step(self, commands_v: tuple[float, float, float]) -> None:
        """Apply the phase voltage commands over one period (clipped to the bus)."""
        limit_v = self.params.phase_voltage_limit_v
        gain = (1.0 - self._decay) / self.params.resistance_ohm
        for n, command_v in enumerate(commands_v):
            applied_v = min(max(command_v, -limit_v), limit_v)
            self.applied_v[n] = applied_v
            self.limited[n] = applied_v != command_v
            self.currents_a[n] = self._decay * self.currents_a[n] + gain * applied_v
