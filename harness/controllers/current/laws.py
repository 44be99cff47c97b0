"""Ghoshal and John's controllers, one phase each, in any :mod:`arithmetic`.

Every law takes the error ``e`` in the controller's own unit (volts at the
DAC, 1 pu = 5 V) once a sample and returns its output ``y`` and the
saturated output ``y'`` (eq (3), limits +-Y_max). The public
:meth:`CurrentController.update` converts to and from the arithmetic and
saturates; a law implements one protected hook, :meth:`_unsaturated`, which
advances its states (the split of the speed PIs in
:mod:`harness.controllers.base`).

PI laws, eq (2) sampled with forward Euler at T (x is the integrator):

* ``pi``: y = Kp e + x, x += Ki T e. Saturated, it winds up; in fixed point
  it rolls over (Fig. 2).
* ``pi_conditional``: conditional integration (Fig. 3): x holds while the
  next output would be beyond a limit in the direction the error drives it,
  so y never leaves the limits (Fig. 4) and x stays near Y_max - Kp E.
* ``pi_tracking``: tracking (Fig. 5), x += Ki T (e - K_lim (y - y')). This is
  the form of eqs (6)-(9) and of the text ("to reduce the amount of error
  input e going into integrator"); eq (4) as printed drops the Ki from the
  feedback term, which contradicts eq (6) (docs/decisions.md). Saturated
  under a constant E, y -> Y_max + E/K_lim (eq (9)) with time constant
  1/(Ki K_lim) (eq (7)).

PR laws, eq (10) realised by the modified Euler eqs (11)-(13) (p, q are the
resonant part's states):

* ``pr``: p[n+1] = p[n] + Ki T e[n] + w T q[n]; q[n+1] = q[n] - w T p[n+1];
  y[n+1] = Kp e[n] + p[n+1]. A sustained error at w makes p grow linearly
  (eq (14)).
* ``pr_method1``: Method 1 (Fig. 9): once y leaves [Y_min, Y_max] the
  resonant part is withdrawn and p, q are forced to zero; it stays withdrawn
  (y = Kp e) until the controller is reset, as the paper leaves re-enabling
  to "a higher level master control system, or a manual reset".
* ``pr_method2``: Method 2 (Fig. 11): the previous sample's excess y - y' is
  fed back through K_lim into the resonant part's input,
  p[n+1] = p[n] + Ki T (e[n] - K_lim (y[n] - y'[n])) + w T q[n].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar, NamedTuple

from harness.controllers.current.arithmetic import Arithmetic


@dataclass(frozen=True)
class LawGains:
    """Gains of one law in the controller's units (e and y in volts at the DAC).

    ==============  =====  =================================================
    field           unit   source of the default
    ==============  =====  =================================================
    kp              V/V    Kp of eqs (1), (10); required
    ki_per_s        1/s    Ki of eqs (1), (10); required
    output_limit_v  V      Y_max = -Y_min of eq (3); required
    resonant_rad_s  rad/s  w of eq (10): 314, Figs. 7-13 (unused by the PIs)
    k_lim           V/V    K_lim of Figs. 5, 11: 1, Fig. 6 (tracking only)
    ==============  =====  =================================================
    """

    kp: float
    ki_per_s: float
    output_limit_v: float
    resonant_rad_s: float = 314.0
    k_lim: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki_per_s", "output_limit_v", "resonant_rad_s", "k_lim"):
            value = getattr(self, name)
            low_ok = value >= 0 if name == "kp" else value > 0
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not low_ok:
                raise ValueError(f"{name} must be a finite number {'>= 0' if name == 'kp' else '> 0'}, got {value!r}")


class LawOutput(NamedTuple):
    """One sample, in volts: ``output_v`` (y', what is commanded) and ``unsaturated_v`` (y).

    A NamedTuple, not a frozen dataclass: three are made every period on the loop's path, and a
    frozen dataclass's ``__init__`` costs about twice as much (benchmarks/README.md, issue 10).
    """

    output_v: float
    unsaturated_v: float
    saturated: bool


class CurrentController(ABC):
    """One phase's controller; subclasses implement the law's state update."""

    name: ClassVar[str]
    law_id: ClassVar[int]  # value of the DBC's PhaseControllerTelemetry.Law

    def __init__(self, gains: LawGains, period_s: float, arithmetic: Arithmetic) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s!r}")
        self.gains = gains
        self.period_s = period_s
        self.arithmetic = a = arithmetic
        if gains.output_limit_v > a.max_volts:
            raise ValueError(f"output_limit_v {gains.output_limit_v:g} V does not fit the "
                             f"{a.format.word_bits}-bit word, which holds at most {a.max_volts:.6g} V")
        # In the arithmetic's own units (codes and coefficients in fixed point):
        self.y_max = a.from_volts(gains.output_limit_v)
        self.y_min = a.from_volts(-gains.output_limit_v)
        self.coef_kp = a.coefficient(gains.kp)
        self.coef_ki_t = a.coefficient(gains.ki_per_s * period_s)
        self.coef_w_t = a.coefficient(gains.resonant_rad_s * period_s)
        self.coef_k_lim = a.coefficient(gains.k_lim)
        self.reset()

    @abstractmethod
    def reset(self) -> None:
        """States to zero (BenchControl RESET or START)."""

    def update(self, error_v: float) -> LawOutput:
        a = self.arithmetic
        y = self._unsaturated(a.from_volts(error_v))
        y_sat = min(max(y, self.y_min), self.y_max)
        self._saturated_output(y, y_sat)
        return LawOutput(a.to_volts(y_sat), a.to_volts(y), y_sat != y)

    @abstractmethod
    def _unsaturated(self, e):
        """This sample's y from e (in the arithmetic's units), advancing the states."""

    def _saturated_output(self, y, y_sat) -> None:
        """Told y and y' once they are known (for the laws that feed back y - y')."""


class PlainPI(CurrentController):
    name = "pi"
    law_id = 0

    def reset(self) -> None:
        self.x = self.arithmetic.from_volts(0.0)

    def _unsaturated(self, e):
        a = self.arithmetic
        y = a.add(a.mul(self.coef_kp, e), self.x)
        self.x = a.add(self.x, a.mul(self.coef_ki_t, e))
        return y


class ConditionalPI(PlainPI):
    name = "pi_conditional"
    law_id = 1

    def _unsaturated(self, e):
        a = self.arithmetic
        proportional = a.mul(self.coef_kp, e)
        y = a.add(proportional, self.x)
        x_next = a.add(self.x, a.mul(self.coef_ki_t, e))
        y_next = proportional + x_next  # compared unwrapped: the hold must see an overflow coming
        if not ((y_next > self.y_max and e > 0) or (y_next < self.y_min and e < 0)):
            self.x = x_next
        return y


class TrackingPI(PlainPI):
    name = "pi_tracking"
    law_id = 2

    def _unsaturated(self, e):
        a = self.arithmetic
        self._e = e
        return a.add(a.mul(self.coef_kp, e), self.x)

    def _saturated_output(self, y, y_sat) -> None:
        a = self.arithmetic
        tracked = a.sub(self._e, a.mul(self.coef_k_lim, a.sub(y, y_sat)))
        self.x = a.add(self.x, a.mul(self.coef_ki_t, tracked))


class PR(CurrentController):
    name = "pr"
    law_id = 3

    def reset(self) -> None:
        zero = self.arithmetic.from_volts(0.0)
        self.p = self.q = zero
        self.excess = zero  # y - y' of the previous sample (Method 2)

    def _resonant_input(self, e):
        return e

    def _unsaturated(self, e):
        a = self.arithmetic
        driven = a.add(self.p, a.mul(self.coef_ki_t, self._resonant_input(e)))
        self.p = a.add(driven, a.mul(self.coef_w_t, self.q))      # (11)
        self.q = a.sub(self.q, a.mul(self.coef_w_t, self.p))      # (12)
        return a.add(a.mul(self.coef_kp, e), self.p)              # (13)


class PRMethod1(PR):
    name = "pr_method1"
    law_id = 4

    def reset(self) -> None:
        super().reset()
        self.withdrawn = False

    def _unsaturated(self, e):
        if self.withdrawn:
            return self.arithmetic.mul(self.coef_kp, e)
        y = super()._unsaturated(e)
        if self.y_min <= y <= self.y_max:
            return y
        self.withdrawn = True
        self.p = self.q = self.arithmetic.from_volts(0.0)
        return self.arithmetic.mul(self.coef_kp, e)


class PRMethod2(PR):
    name = "pr_method2"
    law_id = 5

    def _resonant_input(self, e):
        a = self.arithmetic
        return a.sub(e, a.mul(self.coef_k_lim, self.excess))

    def _saturated_output(self, y, y_sat) -> None:
        self.excess = self.arithmetic.sub(y, y_sat)


LAWS: MappingProxyType[str, type[CurrentController]] = MappingProxyType({
    cls.name: cls for cls in (PlainPI, ConditionalPI, TrackingPI, PR, PRMethod1, PRMethod2)
})
