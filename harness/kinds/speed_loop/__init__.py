"""The speed loop of Espina et al.: a speed controller against the PMSM drive fed by a matrix converter.

``SpeedReference`` and ``Feedback`` go to the controller, ``Command`` (a
torque reference) and ``ControllerTelemetry`` come back; the plant is
``plant/pmsm_drive.py`` (eqs (1)-(3), the current PIs of eq (5), the
converter's voltage limit, the torque limit). Scored as Tables II and III.
"""

from __future__ import annotations

from typing import Any

from harness.controllers.speed import STRATEGIES, SpeedLoopController
from harness.kinds.speed_loop import scores, views
from harness.kinds.speed_loop.layout import COLUMNS, ECU_ROLES, FRAMES
from harness.kinds.speed_loop.node import SpeedControllerNode, SpeedLawNode
from harness.kinds.speed_loop.scenario import KIND, Scenario, SpeedLoopParser
from harness.kinds.speed_loop.side import SpeedPlantSide
from harness.ecu.quantities import Motor
from harness.controllers.interface import SpeedLaw
from harness.loop.kind import LoopKind


class SpeedLoop(LoopKind):
    name = KIND
    frames = FRAMES
    ecu_roles = ECU_ROLES
    columns = COLUMNS
    law_interface = SpeedLaw
    strategies = tuple(STRATEGIES)
    metric_units = scores.METRIC_UNITS
    series_views = views.VIEWS
    end_marks = views.MARKS

    def parse(self, path, raw, sha256) -> Scenario:
        return SpeedLoopParser(path, raw, sha256).scenario()

    def default_strategies(self, scenario) -> list[str]:
        return list(scenario.strategies or self.strategies)

    def ecu_motor(self, scenario) -> Motor:
        motor = scenario.plant.motor
        return Motor(motor.pole_pairs, motor.torque_constant_nm_per_a)

    def make_side(self, scenario, bus, codec, frame_log, trace, **hooks: Any) -> SpeedPlantSide:
        return SpeedPlantSide(scenario, bus, codec, frame_log, trace, **hooks)

    def make_node(self, bus, codec, scenario, strategy, **options: Any) -> SpeedControllerNode:
        controller = SpeedLoopController.from_settings(strategy, scenario.controller)
        return SpeedControllerNode(bus, codec, controller, STRATEGIES[strategy].telemetry_id,
                                   scenario.control_period_s, **options)

    def make_law_node(self, bus, codec, scenario, law, **options: Any) -> SpeedLawNode:
        return SpeedLawNode(bus, codec, law, scenario.control_period_s, **options)

    def score(self, scenario, strategy, columns, codec) -> dict[str, Any]:
        return {**scores.score_trace(scenario, columns), "events": scores.score_events(scenario, columns)}

    def paper(self, scenario) -> dict[str, Any]:
        return {"table": scenario.paper_table, "results": scenario.paper_results}

    def paper_scores(self, scenario, strategy) -> dict[str, float]:
        return scores.paper_scores(scenario.paper_results, strategy)

    def table_rows(self, results, paper):
        return scores.table_rows(results, paper)

    def summary_lines(self, report, table: str) -> list[str]:
        return [
            f"## Step response, ours ({report['paper']['table'] or 'paper'} in brackets)",
            "",
            table,
            "",
            "M_p is the absolute overshoot in rad/s; t_r runs between the crossings of the scenario's rise "
            "limits (from the step itself when the lower limit is 0); t_s is the last exit from the settling band.",
            "",
        ]

    def event_tables(self, report):
        return scores.event_tables(report["results"])

    def event_log(self, scenario, strategy, metrics):
        return views.event_log(scenario, strategy, metrics)

    def headline(self, scenario, mode: str) -> str:
        return f"{scenario.paper_table or scenario.name}: {scenario.description} ({mode}; ours, paper in brackets)"

    def marks(self, scenario):
        return views.marks(scenario)

    def mark_values(self, scenario, metrics, t_end_s):
        return views.mark_values(scenario, metrics, t_end_s)

    def zoom(self, scenario, results):
        return views.zoom(scenario, results)

    def page_figures(self, scenario, report, traces):
        from harness.kinds.speed_loop import page  # loaded only when a page is drawn

        return page.page_figures(scenario, report, traces)


SPEED_LOOP = SpeedLoop()
