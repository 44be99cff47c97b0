"""A speed law of one's own: a PI with back-calculation anti-windup, with a gain of one's choosing.

``u = Kp e + I``, ``u' = clip(u, +-torque limit)``, and the integrator
``dI/dt = Ki e + K_b (u' - u)`` (forward Euler, as the bench's reference PIs):
the excess ``u - u'`` is fed back through ``K_b`` (1/s) while the output
saturates (Astrom and Hagglund's back-calculation; Espina et al. Fig. 11,
eq (13), with ``K_b = 1 / T_t``; with ``K_b = Ki`` it is eq (13) read
literally, the bench's ``tracking`` strategy). The reference goes through
eq (10)'s pre-filter, as the reference strategies' does.

Run it::

    hil run espina_table2_no_load --law examples.laws.back_calculation:from_scenario --out out/bc

or from Python (``docs/api.md``)::

    from harness.api import Bench, load_scenario
    from examples.laws.back_calculation import from_scenario

    scenario = load_scenario("espina_table2_no_load")
    result = Bench("out").run(scenario, from_scenario(scenario, back_gain_per_s=50.0))
"""

from __future__ import annotations

from harness.api import PiOutput, PreFilter


class BackCalculation:
    """The law (:class:`harness.api.SpeedLaw`): gains in N.m.s/rad and N.m/rad, ``back_gain_per_s`` K_b."""

    name = "back_calculation"

    def __init__(self, kp_nm_s_per_rad: float, ki_nm_per_rad: float, torque_limit_nm: float, period_s: float,
                 back_gain_per_s: float, prefilter: PreFilter | None = None) -> None:
        self.kp, self.ki, self.limit_nm, self.period_s = kp_nm_s_per_rad, ki_nm_per_rad, torque_limit_nm, period_s
        self.back_gain_per_s = back_gain_per_s
        self.prefilter = prefilter
        self.integrator_nm = 0.0

    def reset(self, speed_ref_rad_s: float) -> None:
        self.integrator_nm = 0.0
        if self.prefilter is not None:
            self.prefilter.reset(speed_ref_rad_s)

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> PiOutput:
        reference = self.prefilter.update(speed_ref_rad_s) if self.prefilter is not None else speed_ref_rad_s
        error = reference - speed_rad_s
        integrator = self.integrator_nm
        unsaturated = self.kp * error + integrator
        output = min(max(unsaturated, -self.limit_nm), self.limit_nm)
        self.integrator_nm = integrator + self.period_s * (self.ki * error + self.back_gain_per_s * (output - unsaturated))
        return PiOutput(output, unsaturated, integrator, output != unsaturated)


def from_scenario(scenario, back_gain_per_s: float | None = None) -> BackCalculation:
    """The law with the scenario's [controller] gains, torque limit, period and pre-filter; K_b as given,
    else 1 / [controller] tracking_time_constant_s, else Ki (eq (13) read literally)."""
    settings = scenario.controller
    gains = settings.gains
    if back_gain_per_s is None:
        time_constant_s = settings.tracking_time_constant_s
        back_gain_per_s = gains.ki_nm_per_rad if time_constant_s is None else 1.0 / time_constant_s
    return BackCalculation(gains.kp_nm_s_per_rad, gains.ki_nm_per_rad, settings.torque_limit_nm, settings.period_s,
                           back_gain_per_s, PreFilter(gains, settings.period_s, settings.prefilter))
