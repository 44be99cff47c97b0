"""Espina et al. Fig. 2 and eqs (5), (7): the root-locus tuning of the current PI and of the speed PI, in
closed form (:mod:`harness.analysis.tuning`): where the printed gains place each closed loop, against the
design the paper states (damping 0.707, settling time T = 5 L/R), and eq (5)'s printed transfer function
against its printed gains. No run: the numbers are the plant's parameters and the gains."""

from __future__ import annotations

from harness.analysis.tuning import second_order_from_pi
from harness.reproduce.items import ESPINA, Comparison, Reproduction, StudyContext
from plant.presets import load_preset

#: The gains Espina et al. print: eq (5) (current PI, V/A and V/(A s)) and eq (7) (speed PI, N.m s/rad, N.m/rad).
CURRENT_KP, CURRENT_KI = 16.06, 20200.0
SPEED_KP, SPEED_KI = 0.393, 123.0
#: eq (5)'s printed zero, ``20200 (1 + 0.0081 s) / s``: Kp = 20200 x 0.0081.
EQ5_ZERO_S = 0.0081
#: Table I's friction as printed, which eq (7) was tuned with (docs/decisions.md).
TABLE_I_FRICTION_NM_S = 0.05
#: The paper's design: damping 0.707 (Sec. II).
DESIGN_ZETA = 0.707


def settling_2pct_s(zeta: float, wn_rad_s: float) -> float:
    """The 2 % settling time of a second-order loop, 4 / (zeta wn) (eq (8))."""
    return 4.0 / (zeta * wn_rad_s)


def rounding(kp: float, ki: float, loss: float, kp_half_digit: float, ki_half_digit: float) -> float:
    """The largest relative change of zeta = (loss + Kp) / (2 sqrt(Ki storage)) that half a unit of the last
    printed digit of Kp and of Ki makes (to first order)."""
    return kp_half_digit / (loss + kp) + 0.5 * ki_half_digit / ki


def study(context: StudyContext) -> list[Reproduction]:
    motor = load_preset("espina_table1").motor
    inductance_h, resistance_ohm = motor.q_inductance_h, motor.stator_resistance_ohm
    current = second_order_from_pi(CURRENT_KP, CURRENT_KI, inductance_h, resistance_ohm)
    speed = second_order_from_pi(SPEED_KP, SPEED_KI, motor.inertia_kg_m2, TABLE_I_FRICTION_NM_S)
    electrical_s = inductance_h / resistance_ohm
    mechanical_s = motor.inertia_kg_m2 / TABLE_I_FRICTION_NM_S
    current_settling_s = settling_2pct_s(current.zeta, current.wn_rad_s)
    speed_settling_s = settling_2pct_s(speed.zeta, speed.wn_rad_s)
    comparisons = (
        Comparison("current loop damping (eq (5), Lq, R)", "", current.zeta, DESIGN_ZETA, cause=(
            f"{current.zeta / DESIGN_ZETA - 1:+.1%} of the design, more than the printed gains' rounding moves "
            f"it (at most {rounding(CURRENT_KP, CURRENT_KI, resistance_ohm, 0.005, 50):.2%})")),
        Comparison("current loop wn (eq (5))", "rad/s", current.wn_rad_s),
        Comparison("current loop 2 % settling time", "ms", 1e3 * current_settling_s, 1e3 * 5 * electrical_s,
                   cause=f"the printed criterion T = 5 L/R ({1e3 * 5 * electrical_s:.1f} ms) does not give the "
                         f"printed gains: they settle in {current_settling_s / electrical_s:.2f} L/R"),
        Comparison("eq (5)'s Kp from its printed 20200 (1 + 0.0081 s)/s", "V/A", CURRENT_KI * EQ5_ZERO_S, CURRENT_KP,
                   cause=f"the printed zero is ten times Kp/Ki = {CURRENT_KP / CURRENT_KI:.5f} s (a decimal slip, "
                         "0.00081 for 0.0081, would give Kp = 16.4); the bench takes Kp = 16.06, Ki = 20200 "
                         "(docs/decisions.md)"),
        Comparison("speed loop damping (eq (7), J, Table I's B = 0.05)", "", speed.zeta, DESIGN_ZETA, cause=(
            f"{speed.zeta / DESIGN_ZETA - 1:+.1%} of the design, within what the printed gains' rounding moves it "
            f"({rounding(SPEED_KP, SPEED_KI, TABLE_I_FRICTION_NM_S, 0.0005, 0.5):.2%})")),
        Comparison("speed loop wn (eq (7))", "rad/s", speed.wn_rad_s),
        Comparison("speed loop 2 % settling time", "ms", 1e3 * speed_settling_s, cause=(
            f"{speed_settling_s / mechanical_s:.2f} J/B: the speed loop is tuned as the current loop, to settle "
            "in about the plant's own time constant")),
    )
    return [Reproduction(
        ESPINA, "Fig. 2", "root locus tuning of the current PI (eq (5)) and of the speed PI (eq (7))",
        comparisons,
        notes="Closed form (harness.analysis.tuning): each PI on its first-order plant (eqs (4), (6)) is the "
              "second-order loop of eq (8); the printed gains give its damping and natural frequency. The "
              "speed loop's damping with the bench's friction (5e-5 N.m.s) is in the espina_fits study.")]
