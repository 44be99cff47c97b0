"""The phase-current loop's reference controller node (Ghoshal & John, Section IV).

``PhaseCurrentReference`` is kept as the newest reference; each
``PhaseCurrents`` frame is one sample of the three phase controllers,
answered with ``PhaseControllerTelemetry`` (each phase's output y before
saturation, in the controller's unit) and then ``PhaseVoltageCommand``
(y' as phase voltages), the counter echoed. BenchControl and the fault
injections are :class:`~harness.loop.node.NodeBase`'s.
"""

from __future__ import annotations

from types import MappingProxyType

import can

from harness.controllers.current import PhaseCurrentController
from harness.controllers.interface import PhaseCurrentLaw, PhaseOutput, check_law, phase_commands_v, phase_telemetry
from harness.kinds.phase_current.layout import FRAMES
from harness.loop.node import NodeBase
from harness.wire.codec import Codec


class PhaseControllerNode(NodeBase):
    roles = FRAMES
    idle_answer = MappingProxyType({"Va": 0.0, "Vb": 0.0, "Vc": 0.0})

    def __init__(self, bus: can.BusABC, codec: Codec, controller: PhaseCurrentController, **options) -> None:
        super().__init__(bus, codec, controller.settings.period_s, **options)
        self.controller = controller
        self.references_a = (0.0, 0.0, 0.0)
        self._telemetry = codec.frame("PhaseControllerTelemetry")

    def _on_reference(self, reference: dict[str, float]) -> None:
        self.references_a = (reference["IaRef"], reference["IbRef"], reference["IcRef"])

    def _reset_controller(self) -> None:
        self.controller.reset()

    def _on_feedback(self, feedback: dict[str, float]) -> list[can.Message]:
        currents_a = (feedback["Ia"], feedback["Ib"], feedback["Ic"])
        outputs, commands_v = self.controller.update(self.references_a, currents_a)
        a, b, c = outputs
        counter = feedback["Counter"]
        return [
            self._telemetry.encode({
                "OutputA": a.unsaturated_v, "OutputB": b.unsaturated_v, "OutputC": c.unsaturated_v,
                "SaturatedA": int(a.saturated), "SaturatedB": int(b.saturated), "SaturatedC": int(c.saturated),
                "Law": self.controller.law_id, "FixedPoint": int(self.controller.fixed_point), "CounterEcho": counter,
            }),
            self._command({"Va": commands_v[0], "Vb": commands_v[1], "Vc": commands_v[2]}, counter),
        ]


class PhaseLawNode(PhaseControllerNode):
    """Your own phase-current law (:class:`~harness.controllers.interface.PhaseCurrentLaw`) behind the same
    node: its answer three voltages (the command alone) or a PhaseOutput (with the telemetry), reported as
    law ``external`` in floating point."""

    def __init__(self, bus: can.BusABC, codec: Codec, law: PhaseCurrentLaw, period_s: float, **options) -> None:
        check_law(law, PhaseCurrentLaw)
        NodeBase.__init__(self, bus, codec, period_s, **options)
        self.controller = law
        self.references_a = (0.0, 0.0, 0.0)
        self._telemetry = codec.frame("PhaseControllerTelemetry")
        self._law_id = self._telemetry.choice("Law", "external")

    def _on_feedback(self, feedback: dict[str, float]) -> list[can.Message]:
        out = self.controller.update(self.references_a, (feedback["Ia"], feedback["Ib"], feedback["Ic"]))
        counter = feedback["Counter"]
        if not isinstance(out, PhaseOutput):
            va, vb, vc = phase_commands_v(out)
            return [self._command({"Va": va, "Vb": vb, "Vc": vc}, counter)]
        (va, vb, vc), (ya, yb, yc), (sa, sb, sc) = phase_telemetry(out)
        return [
            self._telemetry.encode({
                "OutputA": ya, "OutputB": yb, "OutputC": yc, "SaturatedA": int(sa), "SaturatedB": int(sb),
                "SaturatedC": int(sc), "Law": self._law_id, "FixedPoint": 0, "CounterEcho": counter,
            }),
            self._command({"Va": va, "Vb": vb, "Vc": vc}, counter),
        ]
