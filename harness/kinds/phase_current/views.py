"""The phase-current loop in rerun: each phase's series, and the controller's output limits once a run ends."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.view.series import Mark, Series

OUTPUT_VIEW = "controller output y (V)"


def _per_phase(path: str, column: str, label: str, unit: str, compare_share: int = 1,
               drawn_on: str = "", compare_shown: bool = True) -> tuple[Series, ...]:
    """``path/a`` etc. from ``column`` with its phase letter at ``{}``; phase a is compared: in a view of its
    own (shown, or at hand), or, the scenario's (a reference), once in the view of ``drawn_on``'s phase a."""
    return tuple(Series(f"{path}/{p}", column.format(p), f"{label} {p}", unit, in_compare=p == "a" and not drawn_on,
                        compare_share=compare_share, compare_shown=compare_shown, common=bool(drawn_on),
                        drawn_on=f"{drawn_on}/a" if drawn_on and p == "a" else "")
                 for p in "abc")


#: The phase-current loop's views (Ghoshal & John): y is the controller's output before saturation. (In a
#: compare the applied voltage and the saturation flags are at hand, not shown.)
VIEWS: dict[str, tuple[Series, ...]] = {
    OUTPUT_VIEW: _per_phase("controller/output", "y{}_v", "y", "V", compare_share=5),
    "error e (V)": _per_phase("controller/error", "e{}_v", "e", "V"),
    "phase voltage (V)": (*_per_phase("controller/voltage_command", "v{}_command_v", "command", "V", compare_share=2),
                          *_per_phase("plant/voltage_applied", "v{}_applied_v", "applied", "V", compare_shown=False)),
    "phase current (A)": (*_per_phase("reference/current", "i{}_ref_a", "reference", "A", drawn_on="plant/current"),
                          *_per_phase("plant/current", "i{}_a", "current", "A", compare_share=2)),
    "saturated": (*_per_phase("controller/saturated", "saturated_{}", "saturated", "", compare_shown=False),
                  *_per_phase("plant/voltage_limited", "voltage_limited_{}", "bus limit", "", compare_shown=False)),
}

#: Open loop has no plant, and its stimulus is the error view.
OPEN_LOOP_VIEWS: dict[str, tuple[Series, ...]] = {
    name: kept for name, group in VIEWS.items()
    if (kept := tuple(s for s in group if not s.path.startswith(("plant/", "reference/"))))
}

MARKS = (Mark("controller/output_limit/upper", "output limit", "thin", OUTPUT_VIEW, drawn_on="controller/output/a",
              common=True),
         Mark("controller/output_limit/lower", "output limit", "thin", OUTPUT_VIEW, drawn_on="controller/output/a",
              common=True))


def mark_values(scenario, metrics: Mapping[str, Any], t_end_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    limit_v = scenario.controller.gains.output_limit_v
    window = np.array([0.0, t_end_s])
    return {MARKS[0].path: (window, np.full(2, limit_v)), MARKS[1].path: (window, np.full(2, -limit_v))}
