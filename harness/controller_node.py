"""The reference controller node: a speed controller on the far side of the bus.

It knows the bench only through the DBC's frames (``docs/protocol.md``):

* ``SpeedReference``: the newest reference is kept;
* ``Feedback``: one controller sample, answered with ``ControllerTelemetry``
  and then the ``Command`` (torque reference, the feedback's counter echoed).
  Telemetry goes first so that, in lockstep, a period's telemetry is on the
  bench's side of the bus when its command arrives;
* ``BenchControl``: RESET clears the controller, START clears it and starts
  (the pre-filter starts at the newest reference; the bench's
  ``ControlPeriod`` must match ours, or we answer FAULT), STOP stops. Each is
  acknowledged with a ``Command`` whose ``CounterEcho`` is the BenchControl
  ``Sequence`` and whose ``ControllerState`` is the new state.

Two fault injections make the node a deliberately bad controller for testing
a bench's timing reports: ``answer_lag_periods`` holds each answer back until
that many later feedback frames have arrived (a late controller, with no
sleeping), and ``silent_after_periods`` stops answering after that many
feedback frames (a dead one).
"""

from __future__ import annotations

import copy
import sys
import threading
from collections import deque
from typing import TextIO

import can

from harness.codec import BenchCodec
from harness.controllers import SpeedLoopController

POLL_S = 0.1  # how often a blocked recv looks at the stop event


class ControllerNode:
    """Serve one controller on ``bus`` until STOP (or until ``stop`` is set)."""

    def __init__(self, bus: can.BusABC, codec: BenchCodec, controller: SpeedLoopController, strategy_id: int,
                 period_s: float, *, answer_lag_periods: int = 0, silent_after_periods: int | None = None,
                 log: TextIO = sys.stderr) -> None:
        self.bus = bus
        self.codec = codec
        self.controller = controller
        self.strategy_id = strategy_id
        self.period_us = round(period_s * 1e6)
        self.answer_lag_periods = answer_lag_periods
        self.silent_after_periods = silent_after_periods
        self.log = log
        value = codec.choice
        self._idle = value("Command", "ControllerState", "IDLE")
        self._running = value("Command", "ControllerState", "RUNNING")
        self._fault = value("Command", "ControllerState", "FAULT")
        self._reset = value("BenchControl", "BenchCommand", "RESET")
        self._start = value("BenchControl", "BenchCommand", "START")
        self._stop = value("BenchControl", "BenchCommand", "STOP")
        self._feedback_id = codec.feedback.frame_id
        self._reference_id = codec.speed_reference.frame_id
        self._control_id = codec.bench_control.frame_id
        self.state = self._idle
        self.speed_ref_rad_s = 0.0
        self.answered = 0
        self._held: deque[list[can.Message]] = deque()

    @staticmethod
    def frame_ids(codec: BenchCodec) -> list[int]:
        return [codec.bench_control.frame_id, codec.speed_reference.frame_id, codec.feedback.frame_id]

    def serve(self, exit_on_stop: bool = True, stop: threading.Event | None = None, busy_poll: bool = False) -> None:
        """Answer until STOP (if ``exit_on_stop``) or ``stop`` is set.

        ``busy_poll`` never sleeps in the bus's receive (for a CPU of its own:
        a blocked process wakes up late on a busy or virtualised machine).
        """
        timeout_s = 0.0 if busy_poll else POLL_S
        while stop is None or not stop.is_set():
            msg = self.bus.recv(timeout=timeout_s)
            if msg is not None and self.handle(msg) == self._stop and exit_on_stop:
                return

    def pump(self) -> None:
        """Answer every frame already waiting, without blocking (the bench's inline scheduling)."""
        while (msg := self.bus.recv(timeout=0)) is not None:
            self.handle(msg)

    def handle(self, msg: can.Message) -> int | None:
        """Act on one frame; returns the BenchCommand for BenchControl frames."""
        frame_id = msg.arbitration_id
        if frame_id == self._feedback_id:
            self._answer(self.codec.feedback.decode(msg))
        elif frame_id == self._reference_id:
            self.speed_ref_rad_s = self.codec.speed_reference.decode(msg)["SpeedRef"]
        elif frame_id == self._control_id:
            return self._bench_control(self.codec.bench_control.decode(msg))
        return None

    def _answer(self, feedback: dict[str, float]) -> None:
        counter = feedback["Counter"]
        if self.state != self._running:
            self._send([self._command(0.0, counter)])
            return
        out = self.controller.update(self.speed_ref_rad_s, feedback["Speed"])
        self._send([
            self.codec.telemetry.encode({
                "Integrator": out.integrator, "UnsaturatedOutput": out.unsaturated_output,
                "Saturated": int(out.saturated), "Strategy": self.strategy_id, "CounterEcho": counter,
            }),
            self._command(out.output, counter),
        ])

    def _send(self, frames: list[can.Message]) -> None:
        """Send an answer now, or after ``answer_lag_periods`` more feedback frames."""
        if self.silent_after_periods is not None and self.answered >= self.silent_after_periods:
            return
        self.answered += 1
        self._held.append(frames)
        while len(self._held) > self.answer_lag_periods:
            for msg in self._held.popleft():
                self.bus.send(msg)

    def _bench_control(self, frame: dict[str, float]) -> int:
        command = frame["BenchCommand"]
        if command in (self._reset, self._start):
            self.controller.reset(self.speed_ref_rad_s)
            self._held.clear()
            self.answered = 0
            self.state = self._idle
            if command == self._start:
                if frame["ControlPeriod"] == self.period_us:
                    self.state = self._running
                    self._warm_up()
                else:
                    self.state = self._fault
                    print(f"hil controller: refusing START: the bench runs a {int(frame['ControlPeriod'])} us "
                          f"control period, this controller is configured for {self.period_us} us",
                          file=self.log, flush=True)
        elif command == self._stop:
            self.state = self._idle
        self.bus.send(self._command(0.0, frame["Sequence"]))
        return command

    def _warm_up(self) -> None:
        """Run the answer path once on copies: the first real answer must not pay for cold code
        (measured: the first realtime answer came 1.1 ms late, the next ones in 0.5 ms)."""
        spare = copy.deepcopy(self.controller)
        probe = self.codec.feedback.encode({"Speed": 0.0, "Iq": 0.0, "Id": 0.0, "Counter": 0})
        out = spare.update(self.speed_ref_rad_s, self.codec.feedback.decode(probe)["Speed"])
        self.codec.telemetry.encode({"Integrator": out.integrator, "UnsaturatedOutput": out.unsaturated_output,
                                     "Saturated": int(out.saturated), "Strategy": self.strategy_id, "CounterEcho": 0})
        self._command(out.output, 0)

    def _command(self, torque_nm: float, counter: float) -> can.Message:
        return self.codec.command.encode({"TorqueRef": torque_nm, "ControllerState": self.state,
                                          "CounterEcho": counter})
