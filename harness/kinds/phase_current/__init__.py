"""The phase-current loop of Ghoshal and John: three PI or PR current controllers, in floating or fixed
point, against the RL-load inverter (``phase_current``) or driven open loop by a stimulus (``open_loop``).

``PhaseCurrentReference`` and ``PhaseCurrents`` go to the controller,
``PhaseVoltageCommand`` and ``PhaseControllerTelemetry`` come back. Scored on
AC tracking (the fundamental's amplitude and phase, THD) and on what
saturation and a 16-bit word did (rollover, windup, time to leave saturation).
"""

from __future__ import annotations

from typing import Any

from harness.controllers.current import STRATEGIES, PhaseCurrentController
from harness.kinds.phase_current import scores, views
from harness.kinds.phase_current.layout import COLUMNS, FRAMES
from harness.kinds.phase_current.node import PhaseControllerNode, PhaseLawNode
from harness.kinds.phase_current.scenario import PhaseParser, PhaseScenario
from harness.kinds.phase_current.side import PhaseCurrentSide
from harness.controllers.interface import PhaseCurrentLaw
from harness.loop.kind import LoopKind

SUMMARY_NOTE = ("Phase a; y is the controller's output before saturation, in its own unit (its telemetry; '>=' "
                "where y reached the telemetry frame's range). Sat. exit: from the scenario's event until y is "
                "first inside its limits; sat. end: until its last saturated period ends.")


class PhaseCurrent(LoopKind):
    """``phase_current``: the closed loop around the RL-load inverter of Section IV."""

    name = "phase_current"
    frames = FRAMES
    columns = COLUMNS
    law_interface = PhaseCurrentLaw
    strategies = STRATEGIES
    metric_units = scores.PHASE_METRIC_UNITS
    series_views = views.VIEWS
    end_marks = views.MARKS

    def parse(self, path, raw, sha256) -> PhaseScenario:
        return PhaseParser(path, raw, sha256).scenario()

    def default_strategies(self, scenario) -> list[str]:
        return list(scenario.strategies)

    def make_side(self, scenario, bus, codec, frame_log, trace, **hooks: Any) -> PhaseCurrentSide:
        return PhaseCurrentSide(scenario, bus, codec, frame_log, trace, **hooks)

    def make_node(self, bus, codec, scenario, strategy, **options: Any) -> PhaseControllerNode:
        return PhaseControllerNode(bus, codec, PhaseCurrentController(strategy, scenario.controller), **options)

    def make_law_node(self, bus, codec, scenario, law, **options: Any) -> PhaseLawNode:
        return PhaseLawNode(bus, codec, law, scenario.control_period_s, **options)

    def score(self, scenario, strategy, columns, codec) -> dict[str, Any]:
        telemetry_limit_v = codec.bounds(FRAMES.telemetry, "OutputA")[1]
        return scores.score_phase_trace(scenario, strategy, columns, telemetry_limit_v)

    def paper(self, scenario) -> dict[str, Any]:
        return {"figure": scenario.paper_figure, "shows": scenario.paper_shows}

    def table_rows(self, results, paper):
        return scores.table_rows(results)

    def summary_lines(self, report, table: str) -> list[str]:
        paper = report["paper"]
        return [f"## {paper['figure'] or 'Results'}", "",
                *([f"The paper shows: {paper['shows']}", ""] if paper["shows"] else []),
                table, "", SUMMARY_NOTE, ""]

    def result_lines(self, result) -> list[str]:
        rows = result.get("frequency_response")
        return scores.frequency_response_lines(rows) if rows else []

    def headline(self, scenario, mode: str) -> str:
        return f"{scenario.paper_figure or scenario.name}: {scenario.description} ({mode}, phase a)"

    def mark_values(self, scenario, metrics, t_end_s):
        return views.mark_values(scenario, metrics, t_end_s)

    def page_figures(self, scenario, report, traces):
        from harness.kinds.phase_current import page  # loaded only when a page is drawn

        return page.page_figures(scenario, report, traces)


class OpenLoop(PhaseCurrent):
    """``open_loop``: no plant; a stimulus drives the controller (the paper's Figs. 2-12)."""

    name = "open_loop"
    series_views = views.OPEN_LOOP_VIEWS


PHASE_CURRENT = PhaseCurrent()
OPEN_LOOP = OpenLoop()
