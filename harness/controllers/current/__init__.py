"""Reference phase-current controllers of Ghoshal and John: PI and PR laws with their
anti-windup schemes (:mod:`.laws`), in floating or fixed point (:mod:`.arithmetic`),
one per phase, between the bus's amperes and volts and the controller's own unit.

A strategy name is ``LAW_ARITHMETIC``: ``pi_fixed``, ``pr_method2_float``, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from harness.controllers.current.arithmetic import ARITHMETICS, FixedPointFormat, make_arithmetic
from harness.controllers.current.laws import LAWS, LawGains, LawOutput

STRATEGIES = tuple(f"{law}_{arithmetic}" for law in LAWS for arithmetic in ARITHMETICS)


def split_strategy(strategy: str) -> tuple[str, str]:
    """``"pr_method1_fixed"`` -> ``("pr_method1", "fixed")``; ValueError naming the allowed ones."""
    law, _, arithmetic = strategy.rpartition("_")
    if law not in LAWS or arithmetic not in ARITHMETICS:
        raise ValueError(f"unknown phase-current strategy {strategy!r}; allowed: {', '.join(STRATEGIES)}")
    return law, arithmetic


@dataclass(frozen=True)
class SignalScaling:
    """Between the bus's physical values and the controller's unit (volts, 1 pu = ``one_pu_v``).

    =================  ====  ==================================================
    field              unit  source of the default
    =================  ====  ==================================================
    current_base_a     A     10 A = 1 pu of measured current: the paper does
                             not print its current scaling (docs/decisions.md)
    voltage_base_v     V     300 V = 1 pu of output = Vdc / 2 of Section IV:
                             a full-scale output commands the whole phase
                             voltage the bus has
    =================  ====  ==================================================
    """

    current_base_a: float = 10.0
    voltage_base_v: float = 300.0

    def __post_init__(self) -> None:
        for name in ("current_base_a", "voltage_base_v"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class PhaseControllerSettings:
    """A phase-current scenario's [controller] table."""

    gains: LawGains
    period_s: float
    fixed_point: FixedPointFormat = field(default_factory=FixedPointFormat)
    scaling: SignalScaling = field(default_factory=SignalScaling)

    def error_v(self, current_error_a: float) -> float:
        """A current error in the controller's unit."""
        return current_error_a / self.scaling.current_base_a * self.fixed_point.one_pu_v

    def current_a(self, error_v: float) -> float:
        """The current error that the controller sees as ``error_v`` (the inverse of :meth:`error_v`)."""
        return error_v / self.fixed_point.one_pu_v * self.scaling.current_base_a

    def phase_voltage_v(self, output_v: float) -> float:
        """A controller output as the phase voltage it commands."""
        return output_v / self.fixed_point.one_pu_v * self.scaling.voltage_base_v


class PhaseCurrentController:
    """Three independent per-phase controllers of one strategy (Section IV: "three individual
    current controller for each phase")."""

    def __init__(self, strategy: str, settings: PhaseControllerSettings) -> None:
        law, arithmetic = split_strategy(strategy)
        self.strategy = strategy
        self.settings = settings
        self.law_id = LAWS[law].law_id
        self.fixed_point = arithmetic == "fixed"
        self.phases = [LAWS[law](settings.gains, settings.period_s, make_arithmetic(arithmetic, settings.fixed_point))
                       for _ in range(3)]

    def reset(self) -> None:
        for phase in self.phases:
            phase.reset()

    def update(self, references_a: tuple[float, float, float],
               currents_a: tuple[float, float, float]) -> tuple[list[LawOutput], list[float]]:
        """One sample of all three phases: their outputs and the phase voltage commands."""
        settings = self.settings
        outputs = [phase.update(settings.error_v(ref - meas))
                   for phase, ref, meas in zip(self.phases, references_a, currents_a)]
        return outputs, [settings.phase_voltage_v(out.output_v) for out in outputs]


__all__ = ["STRATEGIES", "FixedPointFormat", "LawGains", "PhaseControllerSettings", "PhaseCurrentController",
           "SignalScaling", "split_strategy"]
