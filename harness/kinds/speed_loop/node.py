"""The speed loop's reference controller node: ``SpeedReference`` and ``Feedback`` in, ``Command`` out.

Each ``Feedback`` is one sample of the speed PI (behind the pre-filter of
eq (10)), answered with ``ControllerTelemetry`` (integrator, unsaturated
output, saturated, the strategy) and then the ``Command`` (torque reference).
START starts the pre-filter at the newest reference. BenchControl and the
fault injections are :class:`~harness.loop.node.NodeBase`'s.
"""

from __future__ import annotations

import copy
from types import MappingProxyType

import can

from harness.controllers.interface import SpeedLaw, check_law, speed_telemetry, torque_command_nm
from harness.controllers.speed import PiOutput, SpeedLoopController
from harness.kinds.speed_loop.layout import FRAMES
from harness.loop.node import NodeBase
from harness.wire.codec import Codec


class SpeedControllerNode(NodeBase):
    roles = FRAMES
    idle_answer = MappingProxyType({"TorqueRef": 0.0})

    def __init__(self, bus: can.BusABC, codec: Codec, controller: SpeedLoopController, strategy_id: int,
                 period_s: float, **options) -> None:
        super().__init__(bus, codec, period_s, **options)
        self.controller = controller
        self.strategy_id = strategy_id
        self.speed_ref_rad_s = 0.0
        self._telemetry = codec.frame("ControllerTelemetry")

    def _on_reference(self, reference: dict[str, float]) -> None:
        self.speed_ref_rad_s = reference["SpeedRef"]

    def _reset_controller(self) -> None:
        self.controller.reset(self.speed_ref_rad_s)

    def _on_feedback(self, feedback: dict[str, float]) -> list[can.Message]:
        return self._answer(self.controller, feedback["Speed"], feedback["Counter"])

    def _answer(self, controller: SpeedLoopController, speed_rad_s: float, counter: float) -> list[can.Message]:
        out = controller.update(self.speed_ref_rad_s, speed_rad_s)
        return [
            self._telemetry.encode({
                "Integrator": out.integrator, "UnsaturatedOutput": out.unsaturated_output,
                "Saturated": int(out.saturated), "Strategy": self.strategy_id, "CounterEcho": counter,
            }),
            self._command({"TorqueRef": out.output}, counter),
        ]

    def _warm_up(self) -> None:
        probe = self._feedback.encode({"Speed": 0.0, "Iq": 0.0, "Id": 0.0, "Counter": 0})
        self._answer(copy.deepcopy(self.controller), self._feedback.decode(probe)["Speed"], 0)


class SpeedLawNode(SpeedControllerNode):
    """Your own speed law (:class:`~harness.controllers.interface.SpeedLaw`) behind the same node: its
    answer a float (the command alone) or a PiOutput (with the telemetry), reported as strategy
    ``external``. No warm-up: a law of yours need not be copyable."""

    def __init__(self, bus: can.BusABC, codec: Codec, law: SpeedLaw, period_s: float, **options) -> None:
        check_law(law, SpeedLaw)
        super().__init__(bus, codec, law, codec.frame("ControllerTelemetry").choice("Strategy", "external"),
                         period_s, **options)

    def _answer(self, controller, speed_rad_s: float, counter: float) -> list[can.Message]:
        out = controller.update(self.speed_ref_rad_s, speed_rad_s)
        if isinstance(out, PiOutput):
            torque_nm, unsaturated_nm, integrator_nm, saturated = speed_telemetry(out)
            return [
                self._telemetry.encode({
                    "Integrator": integrator_nm, "UnsaturatedOutput": unsaturated_nm,
                    "Saturated": int(saturated), "Strategy": self.strategy_id, "CounterEcho": counter,
                }),
                self._command({"TorqueRef": torque_nm}, counter),
            ]
        return [self._command({"TorqueRef": torque_command_nm(out)}, counter)]

    def _warm_up(self) -> None:
        pass
