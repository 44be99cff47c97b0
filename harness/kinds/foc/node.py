"""The full-FOC loop's reference controller node: ``FocReference`` and ``FocFeedback`` in, ``VoltageCommand``
out.

Each ``FocFeedback`` is one sample of the current PIs (and, every ``speed_every_ticks``, of the speed PI behind
the pre-filter of eq (10)), answered with ``FocTelemetry`` (the three integrators, iq*, the saturation
flags, the strategy) and then the ``VoltageCommand`` (the dq voltage reference). ``FocReference``'s
``LoopMode`` says whether the speed PI runs (SPEED) or the bench's current references go to the current PIs
(CURRENT). START starts the pre-filter at the newest speed reference. BenchControl and the fault injections
are :class:`~harness.loop.node.NodeBase`'s.
"""

from __future__ import annotations

import copy
from types import MappingProxyType

import can

from harness.controllers.foc import FocController, FocOutput
from harness.controllers.interface import FocLaw, check_law, dq_commands_v, foc_telemetry
from harness.kinds.foc.layout import FRAMES
from harness.loop.node import NodeBase
from harness.wire.codec import Codec


class FocControllerNode(NodeBase):
    roles = FRAMES
    idle_answer = MappingProxyType({"Vd": 0.0, "Vq": 0.0})

    def __init__(self, bus: can.BusABC, codec: Codec, controller: FocController, strategy_id: int,
                 period_s: float, **options) -> None:
        super().__init__(bus, codec, period_s, **options)
        self.controller = controller
        self.strategy_id = strategy_id
        self.speed_ref_rad_s = 0.0
        self.current_refs_a: tuple[float, float] | None = None
        self._telemetry = codec.frame("FocTelemetry")
        self._current_mode = codec.frame("FocReference").choice("LoopMode", "CURRENT")

    def _on_reference(self, reference: dict[str, float]) -> None:
        self.speed_ref_rad_s = reference["SpeedRef"]
        current = reference["LoopMode"] == self._current_mode
        self.current_refs_a = (reference["IdRef"], reference["IqRef"]) if current else None

    def _reset_controller(self) -> None:
        self.controller.reset(self.speed_ref_rad_s)

    def _on_feedback(self, feedback: dict[str, float]) -> list[can.Message]:
        return self._answer(self.controller, feedback, feedback["Counter"])

    def _answer(self, controller: FocController, feedback: dict[str, float], counter: float) -> list[can.Message]:
        out = controller.update(self.speed_ref_rad_s, feedback["Speed"], feedback["Id"], feedback["Iq"],
                                self.current_refs_a)
        return self._frames(out, counter)

    def _frames(self, out: FocOutput, counter: float) -> list[can.Message]:
        return [
            self._telemetry.encode({
                "SpeedIntegrator": out.speed_integrator_nm, "IqRef": out.iq_ref_a,
                "IdIntegrator": out.id_integrator_v, "IqIntegrator": out.iq_integrator_v,
                "TorqueSaturated": int(out.torque_saturated), "VoltageSaturated": int(out.voltage_saturated),
                "Strategy": self.strategy_id, "CounterEcho": counter,
            }),
            self._command({"Vd": out.vd_v, "Vq": out.vq_v}, counter),
        ]

    def _warm_up(self) -> None:
        probe = self._feedback.encode({"Speed": 0.0, "Iq": 0.0, "Id": 0.0, "Counter": 0})
        self._answer(copy.deepcopy(self.controller), self._feedback.decode(probe), 0)


class FocLawNode(FocControllerNode):
    """Your own cascade (:class:`~harness.controllers.interface.FocLaw`) behind the same node: its answer two
    floats (the dq voltage alone) or a FocOutput (with the telemetry), reported as strategy ``external``. No
    warm-up: a law of yours need not be copyable."""

    def __init__(self, bus: can.BusABC, codec: Codec, law: FocLaw, period_s: float, **options) -> None:
        check_law(law, FocLaw)
        super().__init__(bus, codec, law, codec.frame("FocTelemetry").choice("Strategy", "external"), period_s,
                         **options)

    def _answer(self, controller, feedback: dict[str, float], counter: float) -> list[can.Message]:
        out = controller.update(self.speed_ref_rad_s, feedback["Speed"], feedback["Id"], feedback["Iq"])
        if isinstance(out, FocOutput):
            return self._frames(foc_telemetry(out), counter)
        vd_v, vq_v = dq_commands_v(out)
        return [self._command({"Vd": vd_v, "Vq": vq_v}, counter)]

    def _warm_up(self) -> None:
        pass
