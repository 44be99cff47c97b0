"""Espina et al. Tables II and III (the 100 rad/s step at no load and at full load, Fig. 13's strategies):
every strategy's t_r, t_p, M_p and t_s(0.5 %) beside the paper's."""

from __future__ import annotations

from harness.kinds.speed_loop.scores import TABLE_ROWS
from harness.reproduce.items import ESPINA, Comparison, Reproduction, StudyContext

#: (scenario, the paper's item, title, the measured cause of the differences)
TABLES = (
    ("espina_table2_no_load", "Table II", "the 100 rad/s step at no load", ""),
    ("espina_table3_full_load", "Table III", "the 100 rad/s step at full load (0.64 N.m)", ""),
)
#: Tolerances of the comparison, in the paper's units: half a unit of the paper's last printed digit for the
#: times would be 0.05 ms; the paper's loops are continuous and the bench's sampled at 100 us with one period
#: of command delay, so a time is accepted within 2 periods (0.2 ms) and M_p within 0.5 rad/s.
TOLERANCE = {"rise_time_ms": 0.2, "peak_time_ms": 0.2, "overshoot_rad_s": 0.5, "settling_time_ms": 0.2}


def study(context: StudyContext) -> list[Reproduction]:
    found = []
    for name, item, title, cause in TABLES:
        report = context.bench("tables").compare(name)
        paper = report.data["paper"].get("results", {})
        comparisons = []
        for strategy, result in report.results.items():
            for label, key, scale, paper_key in TABLE_ROWS:
                paper_value = paper.get(strategy, {}).get(paper_key)
                comparisons.append(Comparison(
                    f"{strategy} {label.split(' ')[0]}", label.split(" ")[-1].strip("()"),
                    float(result.scores[key]) * scale, paper_value,
                    TOLERANCE[paper_key] if paper_value is not None else None, cause))
        found.append(Reproduction(ESPINA, item, title, tuple(comparisons), runs=(report.folder,)))
    return found
