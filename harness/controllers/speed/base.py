"""The speed PI's one small interface.

A strategy is a discrete PI, sampled every ``period_s``, whose output is
saturated to ``+-output_limit`` (the torque limit e_sat of Espina et al.);
strategies differ only in how the integrator is updated. The public
:meth:`AntiWindupPI.update` owns the PI law and the saturation; a subclass
implements one protected hook, :meth:`AntiWindupPI._next_integrator`
(the split of python-can's ``BusABC.recv`` / ``_recv_internal``).

The integrator is forward Euler, as firmware runs it:
``u[k] = Kp e[k] + I[k]``, ``I[k+1] = I[k] + Ts * (dI/dt at k)``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, NamedTuple


@dataclass(frozen=True, slots=True)
class PiGains:
    """PI gains of the speed loop: output N.m, input rad/s (eq (7))."""

    kp_nm_s_per_rad: float
    ki_nm_per_rad: float

    def __post_init__(self) -> None:
        for name in ("kp_nm_s_per_rad", "ki_nm_per_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


class PiOutput(NamedTuple):
    """One sample of a strategy: what goes on the bus as Command and Telemetry.

    A NamedTuple, not a frozen dataclass: one is made every period on the loop's path, and a
    frozen dataclass's ``__init__`` costs about twice as much (benchmarks/README.md, issue 10).
    """

    output: float               # saturated output, the torque reference (N.m)
    unsaturated_output: float   # Kp e + I before saturation (N.m)
    integrator: float           # I[k] that produced this output (N.m)
    saturated: bool


class AntiWindupPI(ABC):
    """Discrete PI with output saturation; subclasses choose the anti-windup."""

    name: ClassVar[str]
    telemetry_id: ClassVar[int]  # value of the DBC's ControllerTelemetry.Strategy

    def __init__(self, gains: PiGains, output_limit: float, period_s: float) -> None:
        if not (math.isfinite(output_limit) and output_limit > 0):
            raise ValueError(f"output_limit must be a finite number > 0, got {output_limit!r}")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {period_s!r}")
        self.gains = gains
        self.output_limit = float(output_limit)
        self.period_s = float(period_s)
        self.integrator = 0.0

    def reset(self, integrator: float = 0.0) -> None:
        self.integrator = float(integrator)

    def update(self, error: float, achieved_output: float | None = None) -> PiOutput:
        """One sample: output for ``error`` now, then advance the integrator.

        ``achieved_output``: what the plant actually follows when a limit further down holds it below the
        saturated output (the full-FOC mode's converter voltage limit: the torque the q current makes);
        the strategies that look at the saturation (conditioned, tracking) then see it in place of the
        saturated output. None: the output's own saturation only (Espina et al. Figs. 10-12).
        """
        integrator = self.integrator
        unsaturated = self.gains.kp_nm_s_per_rad * error + integrator
        output = min(max(unsaturated, -self.output_limit), self.output_limit)
        saturated = output != unsaturated
        self.integrator = self._next_integrator(
            error, unsaturated, output if achieved_output is None else achieved_output)
        return PiOutput(output, unsaturated, integrator, saturated)

    @abstractmethod
    def _next_integrator(self, error: float, unsaturated: float, saturated_output: float) -> float:
        """I[k+1] from I[k] = ``self.integrator`` and this sample's signals."""
