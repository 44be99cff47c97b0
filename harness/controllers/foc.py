"""The full-FOC cascade of Espina et al. Fig. 1: the speed PI (any anti-windup strategy) over the d and q
current PIs of eq (5), whose output is the dq voltage reference to the converter.

Sampled as firmware runs it: the current PIs every control period (the bench's tick), the speed PI every
``speed_every_ticks`` of them (the inner loop faster than the outer, Fig. 1; the speed PI's own period is
``speed_every_ticks`` x the tick). Both current PIs are forward-Euler PIs, ``v = Kp e + x``,
``x[k+1] = x[k] + T Ki e[k]``, with no decoupling terms (as Fig. 1 draws them), and with conditioned
integration (eq (12) on both axes) on the converter's voltage limit: the dq vector beyond ``voltage_limit_v``
is scaled onto it, its angle kept, and both integrators hold while it is. That is what the drive's own current
loop does in the speed-loop kind (``plant/pmsm_drive.py``), here sampled and on the controller's side.

How the speed PI learns of the voltage saturation (Fig. 6) is :attr:`FocSettings.speed_sees_voltage_limit`:

* False (the default, Fig. 1 as drawn): the speed PI's output ``T* = k_t iq*`` is saturated at the torque
  limit only; with the converter at its voltage limit the q current cannot follow iq*, and the speed PI,
  not saturated itself, integrates the error it cannot act on: it winds up;
* True: while the current PIs' voltage is at the limit, the speed PI's strategies that use the saturation
  (conditioned, tracking, tracking with gain) are told the torque the q current actually makes,
  ``k_t iq`` (:meth:`~harness.controllers.speed.base.AntiWindupPI.update`'s ``achieved_output``) in place
  of their saturated output; the others (none, clamp, dead zone) do not look at the saturation anyway.

In ``current`` mode (Fig. 3) the speed PI is bypassed: the references are the bench's iq* and id*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from harness.controllers.speed import AntiWindupPI, PiOutput, PreFilter, SpeedControllerSettings, build_strategy


@dataclass(frozen=True)
class FocSettings:
    """The cascade's settings; a foc scenario's [controller] table.

    ==========================  ========  =====================================================
    field                       unit      source of the default (harness.kinds.foc.scenario)
    ==========================  ========  =====================================================
    speed                       -         the speed PI's, as the speed-loop kind's (eq (7))
    current_kp_v_per_a          V/A       eq (5), Kp = 16.06 (the plant's current_loop)
    current_ki_v_per_a_s        V/(A s)   eq (5), Ki = 20200
    voltage_limit_v             V         the converter's |v_dq| limit (plant.params)
    torque_constant_nm_per_a    N.m/A     eq (3) at id = 0, 1.5 P lambda_m = 0.276
    period_s                    s         the scenario's control period (the current loop's)
    speed_every_ticks           -         2: the speed PI at 10 kHz over a 20 kHz current loop
    speed_sees_voltage_limit    -         False: Fig. 1 as drawn (see the module)
    ==========================  ========  =====================================================
    """

    speed: SpeedControllerSettings
    current_kp_v_per_a: float
    current_ki_v_per_a_s: float
    voltage_limit_v: float
    torque_constant_nm_per_a: float
    period_s: float
    speed_every_ticks: int = 2
    speed_sees_voltage_limit: bool = False

    def __post_init__(self) -> None:
        for name in ("current_kp_v_per_a", "current_ki_v_per_a_s", "voltage_limit_v", "torque_constant_nm_per_a",
                     "period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if isinstance(self.speed_every_ticks, bool) or not isinstance(self.speed_every_ticks, int) \
                or self.speed_every_ticks < 1:
            raise ValueError(f"speed_every_ticks must be an integer >= 1, got {self.speed_every_ticks!r}")


class FocOutput(NamedTuple):
    """One sample of the cascade: the VoltageCommand and the FocTelemetry."""

    vd_v: float
    vq_v: float
    iq_ref_a: float
    speed_integrator_nm: float
    id_integrator_v: float
    iq_integrator_v: float
    torque_saturated: bool
    voltage_saturated: bool


class DqCurrentPI:
    """The d and q current PIs of eq (5), sampled, with conditioned integration on the voltage vector limit."""

    def __init__(self, kp_v_per_a: float, ki_v_per_a_s: float, voltage_limit_v: float, period_s: float) -> None:
        self.kp = kp_v_per_a
        self.ki_t = ki_v_per_a_s * period_s
        self.voltage_limit_v = voltage_limit_v
        self.reset()

    def reset(self) -> None:
        self.xd_v = 0.0
        self.xq_v = 0.0

    def update(self, id_ref_a: float, iq_ref_a: float, id_a: float, iq_a: float) -> tuple[float, float, bool]:
        """(vd, vq, limited) for this sample; then the integrators advance unless the vector was limited."""
        ed, eq = id_ref_a - id_a, iq_ref_a - iq_a
        vd, vq = self.kp * ed + self.xd_v, self.kp * eq + self.xq_v
        magnitude = math.hypot(vd, vq)
        if magnitude > self.voltage_limit_v:
            scale = self.voltage_limit_v / magnitude
            return vd * scale, vq * scale, True
        self.xd_v += self.ki_t * ed
        self.xq_v += self.ki_t * eq
        return vd, vq, False


class FocController:
    """Pre-filter (eq (10)) + the speed PI of one strategy every ``speed_every_ticks``, then the current PIs."""

    def __init__(self, strategy: AntiWindupPI, prefilter: PreFilter, current: DqCurrentPI,
                 settings: FocSettings) -> None:
        self.strategy = strategy
        self.prefilter = prefilter
        self.current = current
        self.settings = settings
        self._kt = settings.torque_constant_nm_per_a
        self._every = settings.speed_every_ticks
        self._aware = settings.speed_sees_voltage_limit
        self.reset()

    @classmethod
    def from_settings(cls, name: str, settings: FocSettings) -> FocController:
        speed = settings.speed
        return cls(build_strategy(name, speed), PreFilter(speed.gains, speed.period_s, speed.prefilter),
                   DqCurrentPI(settings.current_kp_v_per_a, settings.current_ki_v_per_a_s, settings.voltage_limit_v,
                               settings.period_s), settings)

    def reset(self, speed_ref_rad_s: float = 0.0) -> None:
        self.strategy.reset()
        self.prefilter.reset(speed_ref_rad_s)
        self.current.reset()
        self._ticks = 0
        self._speed_out = PiOutput(0.0, 0.0, 0.0, False)
        self._voltage_limited = False

    def update(self, speed_ref_rad_s: float, speed_rad_s: float, id_a: float, iq_a: float,
               current_refs_a: tuple[float, float] | None = None) -> FocOutput:
        """One control period: the speed PI if it is its tick (``current_refs_a`` None), the current PIs always.

        ``current_refs_a``: (id*, iq*) given directly (``current`` mode, the speed PI bypassed)."""
        if current_refs_a is None:
            if self._ticks % self._every == 0:
                error = self.prefilter.update(speed_ref_rad_s) - speed_rad_s
                achieved = self._kt * iq_a if self._aware and self._voltage_limited else None
                self._speed_out = self.strategy.update(error, achieved)
            id_ref, iq_ref = 0.0, self._speed_out.output / self._kt
        else:
            id_ref, iq_ref = current_refs_a
        self._ticks += 1
        vd, vq, limited = self.current.update(id_ref, iq_ref, id_a, iq_a)
        self._voltage_limited = limited
        out = self._speed_out
        return FocOutput(vd, vq, iq_ref, out.integrator, self.current.xd_v, self.current.xq_v, out.saturated, limited)
