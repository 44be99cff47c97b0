"""The anti-windup strategies of Espina et al. (Section IV-V), one class each.

Notation: ``e`` speed error (rad/s), ``u = Kp e + I`` the unsaturated output,
``u_sat`` the output after the +-e_sat saturation (N.m), Ts the period.
"""

from __future__ import annotations

import math

from harness.controllers.speed.base import AntiWindupPI, PiGains


class NoAntiWindup(AntiWindupPI):
    """Saturated output, free integrator: winds up (Figs. 5 and 8)."""

    name = "none"
    telemetry_id = 0

    def _next_integrator(self, error, unsaturated, saturated_output):
        return self.integrator + self.period_s * self.gains.ki_nm_per_rad * error


class IntegratorClamp(AntiWindupPI):
    """PI-limited (Fig. 7): the integrator is clamped to +-``integrator_limit``.

    The clamp does not look at the output saturation; by default its limit is
    the output limit.
    """

    name = "clamp"
    telemetry_id = 1

    def __init__(self, gains: PiGains, output_limit: float, period_s: float,
                 integrator_limit: float | None = None) -> None:
        super().__init__(gains, output_limit, period_s)
        self.integrator_limit = output_limit if integrator_limit is None else float(integrator_limit)
        if not self.integrator_limit > 0:
            raise ValueError(f"integrator_limit must be > 0, got {integrator_limit!r}")

    def _next_integrator(self, error, unsaturated, saturated_output):
        candidate = self.integrator + self.period_s * self.gains.ki_nm_per_rad * error
        return min(max(candidate, -self.integrator_limit), self.integrator_limit)


class DeadZone(AntiWindupPI):
    """PI with a dead zone on the integrator (Fig. 9, eq (11)).

    Eq (11) is garbled in print. Implemented reading: the integrator's own
    output beyond the dead-zone limit, ``dz(I) = I - sign(I) I_dead`` for
    ``|I| > I_dead`` (else 0), is fed back to reduce the integrator's input:
    ``dI/dt = Ki (e - G_dz dz(I))``, with ``G_dz = Ki`` numerically by default,
    the ``K_i e_int`` term of (11) read literally (unit rad/(s N.m)).
    Like the paper's, it works independently of the output saturation. Its
    default limit, the output limit, makes it the clamp; the Table II/III
    scenarios set the limit fitted to those tables (``espina_fits``).

    ``Ki G_dz`` is about 1.5e4 1/s with the paper's gains: explicit Euler would
    overshoot the dead-zone limit at 10 kHz, so the leak is integrated
    implicitly (backward Euler), stable for any period.
    """

    name = "dead_zone"
    telemetry_id = 2

    def __init__(self, gains: PiGains, output_limit: float, period_s: float,
                 dead_zone_limit: float | None = None, feedback_gain: float | None = None) -> None:
        super().__init__(gains, output_limit, period_s)
        self.dead_zone_limit = output_limit if dead_zone_limit is None else float(dead_zone_limit)
        self.feedback_gain = gains.ki_nm_per_rad if feedback_gain is None else float(feedback_gain)
        if not self.dead_zone_limit > 0:
            raise ValueError(f"dead_zone_limit must be > 0, got {dead_zone_limit!r}")
        if not self.feedback_gain > 0:
            raise ValueError(f"feedback_gain must be > 0, got {feedback_gain!r}")

    def _next_integrator(self, error, unsaturated, saturated_output):
        candidate = self.integrator + self.period_s * self.gains.ki_nm_per_rad * error
        excess = abs(candidate) - self.dead_zone_limit
        if excess <= 0.0:
            return candidate
        leak = self.period_s * self.gains.ki_nm_per_rad * self.feedback_gain
        return math.copysign(self.dead_zone_limit + excess / (1.0 + leak), candidate)


class Conditioned(AntiWindupPI):
    """Conditioned PI (Fig. 10, eq (12)): the integrator holds while u != u_sat."""

    name = "conditioned"
    telemetry_id = 3

    def _next_integrator(self, error, unsaturated, saturated_output):
        if unsaturated != saturated_output:
            return self.integrator
        return self.integrator + self.period_s * self.gains.ki_nm_per_rad * error


class Tracking(AntiWindupPI):
    """Tracking / back-calculation (Fig. 11, eq (13)).

    ``dI/dt = Ki e - (u - u_sat) / T_t``. Eq (13) read literally feeds
    ``u - u_sat`` back through Ki with unit gain: ``T_t = 1 / Ki`` (8.1 ms with
    the paper's Ki), the default. The second paper's K_lim (Ghoshal and John,
    eq (4)) is ``1 / (Ki T_t)``.
    """

    name = "tracking"
    telemetry_id = 4

    def __init__(self, gains: PiGains, output_limit: float, period_s: float,
                 tracking_time_constant_s: float | None = None) -> None:
        super().__init__(gains, output_limit, period_s)
        self.tracking_time_constant_s = (
            1.0 / gains.ki_nm_per_rad if tracking_time_constant_s is None else float(tracking_time_constant_s)
        )
        if not self.tracking_time_constant_s > 0:
            raise ValueError(f"tracking_time_constant_s must be > 0, got {tracking_time_constant_s!r}")

    def _next_integrator(self, error, unsaturated, saturated_output):
        rate = self.gains.ki_nm_per_rad * error - (unsaturated - saturated_output) / self.tracking_time_constant_s
        return self.integrator + self.period_s * rate


class TrackingWithGain(Tracking):
    """Tracking with gain 0 < G <= 1 (Fig. 12, eq (14)).

    ``dI/dt = Ki e - G (u - u_sat) / T_t``: the tracking law of :class:`Tracking`
    with its feedback scaled by G, i.e. a time constant ``T_t / G``. G plays the
    part of the second paper's K_lim (Ghoshal and John, eqs (4)-(9)). The
    default G = 0.5 is our choice: the paper does not print the G behind
    Tables II and III. The Table II/III scenarios set G and T_t as fitted
    to those tables (``harness/reproduce/espina_fits.py``, docs/decisions.md).
    """

    name = "tracking_gain"
    telemetry_id = 5
    DEFAULT_GAIN = 0.5

    def __init__(self, gains: PiGains, output_limit: float, period_s: float, gain: float = DEFAULT_GAIN,
                 tracking_time_constant_s: float | None = None) -> None:
        if not 0 < gain <= 1:  # also refuses nan
            raise ValueError(f"tracking gain G must be in (0, 1] (eq (14)), got {gain!r}")
        base = 1.0 / gains.ki_nm_per_rad if tracking_time_constant_s is None else float(tracking_time_constant_s)
        if not base > 0:
            raise ValueError(f"tracking_time_constant_s must be > 0, got {tracking_time_constant_s!r}")
        super().__init__(gains, output_limit, period_s, tracking_time_constant_s=base / gain)
        self.gain = float(gain)
