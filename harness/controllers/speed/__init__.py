"""Reference speed controllers: the discrete speed PI with each anti-windup
strategy of Espina et al., behind the pre-filter of eq (10)."""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from harness.controllers.speed.base import AntiWindupPI, PiGains, PiOutput
from harness.controllers.speed.prefilter import PreFilter
from harness.controllers.speed.strategies import (
    Conditioned,
    DeadZone,
    IntegratorClamp,
    NoAntiWindup,
    Tracking,
    TrackingWithGain,
)

STRATEGIES: MappingProxyType[str, type[AntiWindupPI]] = MappingProxyType(
    {cls.name: cls for cls in (NoAntiWindup, IntegratorClamp, DeadZone, Conditioned, Tracking, TrackingWithGain)}
)


@dataclass(frozen=True)
class SpeedControllerSettings:
    """What a reference controller needs; a scenario's [controller] table.

    The gains (eq (7) in the paper scenarios), e_sat (the drive's torque
    limit, 1.6 N.m) and the period come from the scenario. The pre-filter of
    eq (10) is on by default; strategy parameters left None take the
    strategy's own default (documented on each class).
    """

    gains: PiGains
    torque_limit_nm: float
    period_s: float
    prefilter: bool = True
    clamp_limit_nm: float | None = None
    dead_zone_limit_nm: float | None = None
    dead_zone_gain: float | None = None
    tracking_time_constant_s: float | None = None
    tracking_gain: float = TrackingWithGain.DEFAULT_GAIN


def build_strategy(name: str, settings: SpeedControllerSettings) -> AntiWindupPI:
    """The strategy called ``name`` (one of STRATEGIES) configured from ``settings``."""
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; allowed: {', '.join(STRATEGIES)}")
    common = (settings.gains, settings.torque_limit_nm, settings.period_s)
    if name == "clamp":
        return IntegratorClamp(*common, integrator_limit=settings.clamp_limit_nm)
    if name == "dead_zone":
        return DeadZone(*common, dead_zone_limit=settings.dead_zone_limit_nm, feedback_gain=settings.dead_zone_gain)
    if name == "tracking":
        return Tracking(*common, tracking_time_constant_s=settings.tracking_time_constant_s)
    if name == "tracking_gain":
        return TrackingWithGain(
            *common, gain=settings.tracking_gain, tracking_time_constant_s=settings.tracking_time_constant_s
        )
    return STRATEGIES[name](*common)


class SpeedLoopController:
    """Pre-filter (eq (10)) + anti-windup speed PI: one controller sample a call."""

    def __init__(self, strategy: AntiWindupPI, prefilter: PreFilter) -> None:
        self.strategy = strategy
        self.prefilter = prefilter

    @classmethod
    def from_settings(cls, name: str, settings: SpeedControllerSettings) -> SpeedLoopController:
        return cls(build_strategy(name, settings), PreFilter(settings.gains, settings.period_s, settings.prefilter))

    def reset(self, speed_ref_rad_s: float = 0.0) -> None:
        self.strategy.reset()
        self.prefilter.reset(speed_ref_rad_s)

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> PiOutput:
        return self.strategy.update(self.prefilter.update(speed_ref_rad_s) - speed_rad_s)


__all__ = [
    "STRATEGIES", "AntiWindupPI", "PiGains", "PiOutput", "PreFilter", "SpeedControllerSettings",
    "SpeedLoopController", "build_strategy",
]
