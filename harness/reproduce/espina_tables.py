"""Espina et al. Tables II and III (the 100 rad/s step at no load and at full load, Fig. 13's strategies):
every strategy's t_r, t_p, M_p and t_s(0.5 %) beside the paper's, and how much of each difference the
bench's sampling causes.

The paper's loops are continuous; the bench's speed loop is sampled at 100 us with one period of command
delay, and its torque limit (1.6 N.m, one drive for both tables) is not printed. Each table is run twice
more: at 20 us without delay (the near-continuous loop), and with the torque limit the espina_fits study fits
to that table's rise times. Each difference to the paper is split into what the sampling makes (the first
against the near-continuous run), what the torque limit makes (the first against the fitted-limit run) and
the rest: the model and the strategies' own readings (also fitted by espina_fits).
"""

from __future__ import annotations

import math

from harness.reproduce.espina_fits import FITTED
from harness.reproduce.items import ESPINA, Comparison, Reproduction, StudyContext

#: (scenario, the paper's item, title, the torque limit fitted to the table's rise times in N.m)
TABLES = (
    ("espina_table2_no_load", "Table II", "the 100 rad/s step at no load", FITTED.torque_limit_table2_nm),
    ("espina_table3_full_load", "Table III", "the 100 rad/s step at full load (0.64 N.m)",
     FITTED.torque_limit_table3_nm),
)
#: The tables' rows: (the paper's symbol, the score, its scale to the paper's unit, the paper's unit).
ROWS = (("t_r", "rise_time_s", 1e3, "ms"), ("t_p", "peak_time_s", 1e3, "ms"), ("M_p", "overshoot", 1.0, "rad/s"),
        ("t_s", "settling_time_s", 1e3, "ms"))
#: The near-continuous loop: a fifth of the scenarios' 100 us period, no command delay.
CONTINUOUS = {"scenario.control_period_s": 2e-5, "scenario.command_delay_periods": 0}
#: What the paper leaves unprinted for each strategy, which the rest of a difference comes from.
READINGS = {
    "dead_zone": "the dead zone's limit and gain, not printed (espina_fits)",
    "tracking": "the tracking time constant T_t, not printed (espina_fits)",
    "tracking_gain": "T_t and eq (14)'s gain G, not printed (espina_fits)",
    "conditioned": "the model (no reading of its own)",
}


def study(context: StudyContext) -> list[Reproduction]:
    found = []
    for name, item, title, limit_nm in TABLES:
        bench = context.bench("tables")
        report = bench.compare(name)
        strategies = [s for s, result in report.results.items() if result.paper.rise_time_s.defined]
        continuous = bench.compare(name, strategies, overrides=CONTINUOUS, folder=report.folder.with_name(
            report.folder.name + "-20us"))
        at_limit = bench.compare(name, strategies, overrides={
            "plant.limits.torque_limit_nm": limit_nm, "controller.torque_limit_nm": limit_nm},
            folder=report.folder.with_name(report.folder.name + "-fitted-limit"))
        comparisons = []
        for strategy, result in report.results.items():
            for symbol, key, scale, unit in ROWS:
                ours = float(result.scores[key]) * scale
                paper_value = float(result.paper[key]) * scale if result.paper[key].defined else None
                cause = ""
                if paper_value is not None:
                    near = float(continuous.results[strategy].scores[key]) * scale
                    limited = float(at_limit.results[strategy].scores[key]) * scale
                    cause = _cause(ours, near, limited, limit_nm, paper_value, READINGS[strategy])
                comparisons.append(Comparison(f"{strategy} {symbol}", unit, ours, paper_value, cause=cause))
        found.append(Reproduction(
            ESPINA, item, title, tuple(comparisons), runs=(report.folder, continuous.folder, at_limit.folder),
            notes="Scored as the paper's table: t_r from 0 to 100 % of the step, t_s into the 0.5 % band of the "
                  "commanded 100 rad/s. 'none' and 'clamp' are not in the paper's table. Each cause splits the "
                  "difference into the part the bench's 100 us sampling with one period of delay makes (the "
                  "same step at 20 us without delay), the part the 1.6 N.m torque limit makes (the same step "
                  f"with the {limit_nm:g} N.m this table's rise times imply) and the rest."))
    return found


def _cause(ours: float, near_continuous: float, at_limit: float, limit_nm: float, paper: float,
           reading: str) -> str:
    """The difference ours - paper in three parts: the sampling's, the torque limit's, and the rest."""
    if not all(math.isfinite(v) for v in (ours, near_continuous, at_limit)):
        return ""
    sampling, limit = ours - near_continuous, ours - at_limit
    return (f"{sampling:+.2f} from the sampling (at 20 us, no delay: {near_continuous:.2f}); {limit:+.2f} from "
            f"the torque limit (at {limit_nm:g} N.m: {at_limit:.2f}); {ours - paper - sampling - limit:+.2f} from "
            f"{reading}")
