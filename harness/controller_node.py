"""The reference controller nodes: a controller on the far side of the bus.

:class:`NodeBase` is what every node does with the bench's ``BenchControl``
and the fault injections; :class:`ControllerNode` is the speed loop's node,
``harness.current_control.node`` the phase-current loop's. A node knows the
bench only through the DBC's frames (``docs/protocol.md``); the speed node's:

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
from collections.abc import Mapping
from types import MappingProxyType
from typing import TextIO

import can

from harness.codec import BenchCodec
from harness.controllers import SpeedLoopController

POLL_S = 0.1  # how often a blocked recv looks at the stop event


class NodeBase:
    """Serve one controller on ``bus`` until STOP (or until ``stop`` is set).

    A loop's node names its frames (``feedback``, ``reference``, ``answer``
    attributes naming BenchCodec frames) and implements the control law in
    :meth:`_on_feedback`, the reference in :meth:`_on_reference` and
    :meth:`_reset_controller`.
    """

    feedback = reference = answer = ""
    idle_answer: Mapping[str, float] = MappingProxyType({})

    def __init__(self, bus: can.BusABC, codec: BenchCodec, period_s: float, *, answer_lag_periods: int = 0,
                 silent_after_periods: int | None = None, log: TextIO = sys.stderr) -> None:
        self.bus = bus
        self.codec = codec
        self.period_us = round(period_s * 1e6)
        self.answer_lag_periods = answer_lag_periods
        self.silent_after_periods = silent_after_periods
        self.log = log
        self._feedback = getattr(codec, self.feedback)
        self._reference = getattr(codec, self.reference)
        self._answer_frame = getattr(codec, self.answer)
        value = codec.choice
        answer_name = self._answer_frame.message.name
        self._idle = value(answer_name, "ControllerState", "IDLE")
        self._running = value(answer_name, "ControllerState", "RUNNING")
        self._fault = value(answer_name, "ControllerState", "FAULT")
        self._reset = value("BenchControl", "BenchCommand", "RESET")
        self._start = value("BenchControl", "BenchCommand", "START")
        self._stop = value("BenchControl", "BenchCommand", "STOP")
        self._feedback_id = self._feedback.frame_id
        self._reference_id = self._reference.frame_id
        self._control_id = codec.bench_control.frame_id
        self.state = self._idle
        self.answered = 0
        self._held: deque[list[can.Message]] = deque()

    @classmethod
    def frame_ids(cls, codec: BenchCodec) -> list[int]:
        return [codec.bench_control.frame_id, getattr(codec, cls.reference).frame_id,
                getattr(codec, cls.feedback).frame_id]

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
            feedback = self._feedback.decode(msg)
            if self.state != self._running:
                self._send([self._command(self.idle_answer, feedback["Counter"])])
            else:
                self._send(self._on_feedback(feedback))
        elif frame_id == self._reference_id:
            self._on_reference(self._reference.decode(msg))
        elif frame_id == self._control_id:
            return self._bench_control(self.codec.bench_control.decode(msg))
        return None

    def _on_feedback(self, feedback: dict[str, float]) -> list[can.Message]:
        """One controller sample: the frames that answer it (telemetry first, then the answer)."""
        raise NotImplementedError

    def _on_reference(self, reference: dict[str, float]) -> None:
        raise NotImplementedError

    def _reset_controller(self) -> None:
        raise NotImplementedError

    def _warm_up(self) -> None:
        """Run the answer path once on copies: the first real answer must not pay for cold code
        (measured: the first realtime answer came 1.1 ms late, the next ones in 0.5 ms)."""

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
            self._reset_controller()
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
        self.bus.send(self._command(self.idle_answer, frame["Sequence"]))
        return command

    def _command(self, values: Mapping[str, float], counter: float) -> can.Message:
        return self._answer_frame.encode({**values, "ControllerState": self.state, "CounterEcho": counter})


class ControllerNode(NodeBase):
    """The speed loop's node: ``SpeedReference`` and ``Feedback`` in, ``Command`` out."""

    feedback, reference, answer = "feedback", "speed_reference", "command"
    idle_answer = MappingProxyType({"TorqueRef": 0.0})

    def __init__(self, bus: can.BusABC, codec: BenchCodec, controller: SpeedLoopController, strategy_id: int,
                 period_s: float, **options) -> None:
        super().__init__(bus, codec, period_s, **options)
        self.controller = controller
        self.strategy_id = strategy_id
        self.speed_ref_rad_s = 0.0

    def _on_reference(self, reference: dict[str, float]) -> None:
        self.speed_ref_rad_s = reference["SpeedRef"]

    def _reset_controller(self) -> None:
        self.controller.reset(self.speed_ref_rad_s)

    def _on_feedback(self, feedback: dict[str, float]) -> list[can.Message]:
        out = self.controller.update(self.speed_ref_rad_s, feedback["Speed"])
        return [
            self.codec.telemetry.encode({
                "Integrator": out.integrator, "UnsaturatedOutput": out.unsaturated_output,
                "Saturated": int(out.saturated), "Strategy": self.strategy_id, "CounterEcho": feedback["Counter"],
            }),
            self._command({"TorqueRef": out.output}, feedback["Counter"]),
        ]

    def _warm_up(self) -> None:
        spare = copy.deepcopy(self.controller)
        probe = self.codec.feedback.encode({"Speed": 0.0, "Iq": 0.0, "Id": 0.0, "Counter": 0})
        out = spare.update(self.speed_ref_rad_s, self.codec.feedback.decode(probe)["Speed"])
        self.codec.telemetry.encode({"Integrator": out.integrator, "UnsaturatedOutput": out.unsaturated_output,
                                     "Saturated": int(out.saturated), "Strategy": self.strategy_id, "CounterEcho": 0})
        self._command({"TorqueRef": out.output}, 0)
