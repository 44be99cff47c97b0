"""Every table, figure and numbered result of both papers, and what the bench does with each: a result is
reproduced by a study of ``hil reproduce``; a diagram or a datum is implemented by a part of the bench.

The page's index (:mod:`harness.reproduce.page`) lists them all, so that what is not reproduced shows.
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.reproduce.items import ESPINA, GHOSHAL


@dataclass(frozen=True)
class PaperItem:
    """A table or figure of a paper: ``not_run`` is empty for a result (a study reproduces it), else why
    nothing is run for it (a diagram or a datum: the part of the bench that implements it)."""

    paper: str
    item: str
    what: str
    not_run: str = ""


ITEMS = (
    PaperItem(ESPINA, "Table I", "the Yaskawa 200 W PMSM",
              "implemented by plant/presets/espina_table1.toml (friction: docs/decisions.md)"),
    PaperItem(ESPINA, "Fig. 1", "FOC with the anti-windup speed PI (scheme)",
              "implemented by the speed loop (harness/kinds/speed_loop/) and the full-FOC loop"),
    PaperItem(ESPINA, "Fig. 2", "root locus tuning of the current PI, eq (5)"),
    PaperItem(ESPINA, "Fig. 3", "the current control loop"),
    PaperItem(ESPINA, "Fig. 4", "the speed loop with the pre-filter of eq (10) (scheme)",
              "implemented by harness/controllers/speed/prefilter.py"),
    PaperItem(ESPINA, "Fig. 5", "the effect of the current limitation"),
    PaperItem(ESPINA, "Fig. 6", "the effect of the D.C. voltage limitation"),
    PaperItem(ESPINA, "Fig. 7", "AW PI-limited (scheme)",
              "implemented by harness/controllers/speed/strategies.py: IntegratorClamp"),
    PaperItem(ESPINA, "Fig. 8", "ideal and AW speed responses"),
    PaperItem(ESPINA, "Fig. 9", "AW PI with dead zone, eq (11) (scheme)",
              "implemented by harness/controllers/speed/strategies.py: DeadZone"),
    PaperItem(ESPINA, "Fig. 10", "AW PI conditioned, eq (12) (scheme)",
              "implemented by harness/controllers/speed/strategies.py: Conditioned"),
    PaperItem(ESPINA, "Fig. 11", "AW PI tracking, eq (13) (scheme)",
              "implemented by harness/controllers/speed/strategies.py: Tracking"),
    PaperItem(ESPINA, "Fig. 12", "PI tracking with gain, eq (14) (scheme)",
              "implemented by harness/controllers/speed/strategies.py: TrackingWithGain"),
    PaperItem(ESPINA, "Fig. 13", "the 100 rad/s step at no load, zoomed"),
    PaperItem(ESPINA, "Fig. 14", "the speed reversal"),
    PaperItem(ESPINA, "Fig. 15", "the speed reversal: the positive step and the load change"),
    PaperItem(ESPINA, "Fig. 16", "the speed reversal: the negative step"),
    PaperItem(ESPINA, "Fig. 17", "the load impact of 2.5 x rated torque"),
    PaperItem(ESPINA, "Table II", "the 100 rad/s step at no load"),
    PaperItem(ESPINA, "Table III", "the 100 rad/s step at full load"),
    PaperItem(ESPINA, "Sec. VI", "the conclusion: tracking depends strongly on the plant parameters, the "
              "conditioned PI less"),
    PaperItem(ESPINA, "Sec. VII", "the experiment's larger overshoot: the simulation had no sampling and no delay"),
    PaperItem(ESPINA, "Fig. 18", "the experiment (dead zone and conditioned)",
              "nothing to run: the experiment's traces and its sampling period are not printed; Sec. VII's "
              "explanation of it is"),
    PaperItem(GHOSHAL, "Fig. 1", "PI with saturation (scheme)",
              "implemented by harness/controllers/current/laws.py: PlainPI"),
    PaperItem(GHOSHAL, "Fig. 2", "PI with saturation rolling over in 16 bits"),
    PaperItem(GHOSHAL, "Fig. 3", "conditional integration (scheme)",
              "implemented by harness/controllers/current/laws.py: ConditionalPI"),
    PaperItem(GHOSHAL, "Fig. 4", "PI with conditional integration"),
    PaperItem(GHOSHAL, "Fig. 5", "tracking anti-windup (scheme)",
              "implemented by harness/controllers/current/laws.py: TrackingPI"),
    PaperItem(GHOSHAL, "Fig. 6", "PI with tracking anti-windup"),
    PaperItem(GHOSHAL, "eq (9)", "the tracking PI's steady state, Y_ss = Y_max + E/K_lim"),
    PaperItem(GHOSHAL, "Fig. 7", "frequency response of the PR controller's resonant part"),
    PaperItem(GHOSHAL, "Fig. 8", "PR controller (scheme), eqs (11)-(13)",
              "implemented by harness/controllers/current/laws.py: PR"),
    PaperItem(GHOSHAL, "Fig. 9", "PR with Method 1 (scheme)",
              "implemented by harness/controllers/current/laws.py: PRMethod1"),
    PaperItem(GHOSHAL, "Fig. 10", "PR with Method 1"),
    PaperItem(GHOSHAL, "Fig. 11", "PR with Method 2 (scheme)",
              "implemented by harness/controllers/current/laws.py: PRMethod2"),
    PaperItem(GHOSHAL, "Fig. 12", "PR with Method 2"),
    PaperItem(GHOSHAL, "Fig. 13", "phase current tracking with the PR controller"),
)


def results() -> list[PaperItem]:
    """The items a study must reproduce (not a diagram or a datum)."""
    return [item for item in ITEMS if not item.not_run]
