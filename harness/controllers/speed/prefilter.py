"""Reference pre-filter F(s) = 1 / ((Kp/Ki) s + 1), Espina et al. eq (10).

It cancels the zero of the closed speed loop, eq (9), so that the loop with
the pre-filter is the pure second-order system of eq (8) (Fig. 4).

Discretised exactly for a reference held between samples:
``y[k] = y[k-1] + (1 - exp(-Ts/tau)) (r[k] - y[k-1])``, i.e. the filter's
step response at the samples, 1 - exp(-k Ts / tau) on the k-th sample after
the step. It reacts to r[k] in the same sample: it leaves out the one-sample
delay of the strictly proper ZOH equivalent, which the bench's command delay
already models.
"""

from __future__ import annotations

import math

from harness.controllers.speed.base import PiGains


class PreFilter:
    def __init__(self, gains: PiGains, period_s: float, enabled: bool = True) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s!r}")
        self.time_constant_s = gains.kp_nm_s_per_rad / gains.ki_nm_per_rad
        self.enabled = enabled
        self._alpha = 1.0 - math.exp(-period_s / self.time_constant_s)
        self.output = 0.0

    def reset(self, value: float = 0.0) -> None:
        self.output = float(value)

    def update(self, reference: float) -> float:
        if not self.enabled:
            self.output = reference
        else:
            self.output += self._alpha * (reference - self.output)
        return self.output
