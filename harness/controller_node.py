"""The reference controller node: a speed controller on the far side of the bus.

It knows the bench only through the DBC's frames:

* ``SpeedReference``: the newest reference is kept;
* ``Feedback``: one controller sample, answered with ``Command`` (torque
  reference, the feedback's counter echoed) and then ``ControllerTelemetry``;
* ``BenchControl``: RESET clears the controller, START clears it and starts
  (the pre-filter starts at the newest reference; the bench's ``ControlPeriod``
  must match ours), STOP stops. Each is acknowledged with a ``Command`` frame
  whose ``CounterEcho`` is the BenchControl ``Sequence`` and whose
  ``ControllerState`` is the new state: the bench's start-up handshake.

Firmware that wants to stand in for this node implements the same contract
(examples/ and docs/ describe it).
"""

from __future__ import annotations

import threading

import can

from harness.codec import BenchCodec
from harness.controllers import SpeedLoopController
from harness.errors import ControllerError

IDLE, RUNNING, FAULT = 0, 1, 2
RESET, START, STOP = 1, 2, 3
POLL_S = 0.1  # how often a blocked recv looks at the stop event


class ControllerNode:
    """Serve one controller on ``bus`` until STOP (or until ``stop`` is set)."""

    def __init__(self, bus: can.BusABC, codec: BenchCodec, controller: SpeedLoopController,
                 strategy_id: int, period_s: float) -> None:
        self.bus = bus
        self.codec = codec
        self.controller = controller
        self.strategy_id = strategy_id
        self.period_us = round(period_s * 1e6)
        self.state = IDLE
        self.speed_ref_rad_s = 0.0
        self.fault = ""

    @staticmethod
    def frame_ids(codec: BenchCodec) -> list[int]:
        return [codec.bench_control.frame_id, codec.speed_reference.frame_id, codec.feedback.frame_id]

    def serve(self, exit_on_stop: bool = True, stop: threading.Event | None = None) -> None:
        feedback_id = self.codec.feedback.frame_id
        reference_id = self.codec.speed_reference.frame_id
        control_id = self.codec.bench_control.frame_id
        while stop is None or not stop.is_set():
            msg = self.bus.recv(timeout=POLL_S)
            if msg is None:
                continue
            frame_id = msg.arbitration_id
            if frame_id == feedback_id:
                self._answer(self.codec.feedback.decode(msg))
            elif frame_id == reference_id:
                self.speed_ref_rad_s = self.codec.speed_reference.decode(msg)["SpeedRef"]
            elif frame_id == control_id:
                if self._bench_control(self.codec.bench_control.decode(msg)) == STOP and exit_on_stop:
                    return

    def _answer(self, feedback: dict[str, float]) -> None:
        counter = feedback["Counter"]
        if self.state != RUNNING:
            self._send_command(0.0, counter)
            return
        out = self.controller.update(self.speed_ref_rad_s, feedback["Speed"])
        self._send_command(out.output, counter)
        self.bus.send(self.codec.telemetry.encode({
            "Integrator": out.integrator,
            "UnsaturatedOutput": out.unsaturated_output,
            "Saturated": int(out.saturated),
            "Strategy": self.strategy_id,
            "CounterEcho": counter,
        }))

    def _bench_control(self, frame: dict[str, float]) -> int:
        command = frame["BenchCommand"]
        if command in (RESET, START):
            self.controller.reset(self.speed_ref_rad_s)
            self.state = IDLE
            if command == START:
                if frame["ControlPeriod"] != self.period_us:
                    self.state = FAULT
                    self.fault = (f"the bench runs a {frame['ControlPeriod']} us control period, "
                                  f"this controller was configured for {self.period_us} us")
                else:
                    self.state = RUNNING
        elif command == STOP:
            self.state = IDLE
        self._send_command(0.0, frame["Sequence"])
        return command

    def _send_command(self, torque_nm: float, counter: float) -> None:
        self.bus.send(self.codec.command.encode(
            {"TorqueRef": torque_nm, "ControllerState": self.state, "CounterEcho": counter}
        ))

    def raise_if_faulted(self) -> None:
        if self.state == FAULT:
            raise ControllerError(self.fault)
