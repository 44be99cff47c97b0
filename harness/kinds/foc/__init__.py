"""The full-FOC loop of Espina et al. Fig. 1: the controller under test runs the speed PI (every anti-windup
strategy) in cascade with the d and q current PIs of eq (5), and sends the dq voltage reference.

``FocReference`` and ``FocFeedback`` go to the controller, ``VoltageCommand`` and ``FocTelemetry`` come back;
the plant is the matrix converter's voltage limit and the motor only (``plant/pmsm_motor.py``, eqs (1)-(3) and
(6)). So the speed anti-windup meets the converter's voltage saturation (Fig. 6), and the current loop can be
stepped on its own (Fig. 3). The kind, the scenario's parser, the plant side and the speed scores build on
the speed-loop kind's, by import.
"""

from __future__ import annotations

from typing import Any

from harness.controllers.foc import FocController
from harness.controllers.interface import FocLaw
from harness.controllers.speed import STRATEGIES
from harness.errors import LawError
from harness.kinds.foc import scores
from harness.kinds.foc.layout import COLUMNS, FRAMES
from harness.kinds.foc.node import FocControllerNode, FocLawNode
from harness.kinds.foc.scenario import KIND, FocParser, FocScenario
from harness.kinds.foc.side import FocPlantSide
from harness.kinds.speed_loop import SpeedLoop
from harness.kinds.speed_loop import views as speed_views
from harness.view.series import Series

#: The speed loop's views (the series whose columns this trace has), with the cascade's voltage references and
#: integrators beside them.
VIEWS = {
    **{name: tuple(s for s in series if s.column in COLUMNS) for name, series in speed_views.VIEWS.items()
       if name not in ("voltages (V)", "speed PI (N.m)")},
    "voltages (V)": (
        Series("controller/vd_command", "vd_command_v", "vd*", "V", compare_shown=False),
        Series("controller/vq_command", "vq_command_v", "vq*", "V", compare_shown=False),
        Series("plant/vd", "vd_v", "vd", "V", compare_shown=False),
        Series("plant/vq", "vq_v", "vq", "V", compare_shown=False),
        Series("plant/voltage_limit", "voltage_limit_v", "limit", "V", compare_shown=False),
    ),
    "speed PI (N.m)": (Series("controller/integrator", "integrator_nm", "integrator", "N.m", compare_share=3),),
    "current PIs (V)": (
        Series("controller/id_integrator", "id_integrator_v", "d integrator", "V", compare_shown=False),
        Series("controller/iq_integrator", "iq_integrator_v", "q integrator", "V", compare_shown=False),
    ),
    "voltage saturated": (
        Series("controller/voltage_saturated", "voltage_saturated", "voltage saturated", "", compare_shown=False),),
}

#: Current mode (Fig. 3): the q current in the compare, over the reference in force; the speed (0) hidden.
CURRENT_MODE_VIEWS = {
    **{name: series for name, series in VIEWS.items() if name not in ("speed (rad/s)", "currents (A)")},
    "currents (A)": (
        Series("controller/iq_ref", "iq_ref_a", "iq reference", "A", in_compare=False, common=True,
               drawn_on="plant/iq"),
        Series("plant/iq", "iq_a", "iq", "A", compare_share=5),
        Series("plant/id", "id_a", "id", "A", compare_shown=False),
    ),
    "speed (rad/s)": (Series("plant/speed", "speed_rad_s", "speed", "rad/s", compare_shown=False),),
}


class Foc(SpeedLoop):
    """The speed loop's kind (its strategies, its paper values and event tables, its ECU motor) with the cascade's
    frames, columns, controller, scores and views; no ECU mapping (``ecu_roles`` None)."""

    name = KIND
    frames = FRAMES
    ecu_roles = None
    columns = COLUMNS
    law_interface = FocLaw
    metric_units = scores.METRIC_UNITS
    series_views = VIEWS

    def parse(self, path, raw, sha256) -> FocScenario:
        return FocParser(path, raw, sha256).scenario()

    def make_side(self, scenario, bus, codec, frame_log, trace, **hooks: Any) -> FocPlantSide:
        return FocPlantSide(scenario, bus, codec, frame_log, trace, **hooks)

    def make_node(self, bus, codec, scenario, strategy, **options: Any) -> FocControllerNode:
        controller = FocController.from_settings(strategy, scenario.foc)
        return FocControllerNode(bus, codec, controller, STRATEGIES[strategy].telemetry_id,
                                 scenario.control_period_s, **options)

    def make_law_node(self, bus, codec, scenario, law, **options: Any) -> FocLawNode:
        if scenario.mode != "speed":
            raise LawError("a controller of your own runs the whole cascade from the speed reference (FocLaw): "
                           "a current-mode scenario (reference mode \"current\") runs the reference controllers only")
        return FocLawNode(bus, codec, law, scenario.control_period_s, **options)

    def score(self, scenario, strategy, columns, codec) -> dict[str, Any]:
        return {**scores.score_trace(scenario, columns), "events": scores.score_events(scenario, columns)}

    def table_rows(self, results, paper):
        return scores.table_rows(results, paper)

    def summary_lines(self, report, table: str) -> list[str]:
        load = scores.bus_load(report["scenario"]["control_period_s"])
        return [
            f"## Full FOC, ours ({report['paper']['table'] or 'paper'} in brackets)",
            "",
            table,
            "",
            "The controller runs the speed PI and both current PIs (Espina et al. Fig. 1) and sends the dq "
            "voltage; the plant is the converter's voltage limit and the motor. M_p is the absolute overshoot "
            "(rad/s for the speed, % of the step for iq).",
            "",
            f"Bus load at this loop's rate on a real bus: {load['frames_per_period']} frames a period x "
            f"{load['bits_per_frame']} bits a frame (worst-case stuffing) x {load['rate_hz']:g} Hz = "
            f"{load['bits_per_s'] / 1e3:.0f} kbit/s: {load['load_pct_at_1000_kbit_s']:.0f} % of 1 Mbit/s, "
            f"{load['load_pct_at_500_kbit_s']:.0f} % of 500 kbit/s classic CAN.",
            "",
        ]

    def headline(self, scenario, mode: str) -> str:
        return (f"{scenario.paper_table or scenario.name}: {scenario.description} ({mode}, full FOC; ours, paper in "
                "brackets)")

    def event_log(self, scenario, strategy, metrics):
        return speed_views.event_log(scenario, strategy, metrics) if scenario.mode == "speed" else []

    def views(self, scenario):
        return VIEWS if scenario.mode == "speed" else CURRENT_MODE_VIEWS

    def marks(self, scenario):
        return speed_views.marks(scenario) if scenario.mode == "speed" else ()

    def mark_values(self, scenario, metrics, t_end_s):
        return speed_views.mark_values(scenario, metrics, t_end_s) if scenario.mode == "speed" else {}

    def zoom(self, scenario, results):
        return speed_views.zoom(scenario, results) if scenario.mode == "speed" else None

    def page_figures(self, scenario, report, traces):
        """The speed loop's figures (the step, the torque command, the integrator) in speed mode; none in
        current mode (Fig. 3's is the study's, ``hil reproduce``)."""
        if scenario.mode != "speed":
            return []
        from harness.kinds.speed_loop import page  # loaded only when a page is drawn

        return page.page_figures(scenario, report, traces)


FOC = Foc()
