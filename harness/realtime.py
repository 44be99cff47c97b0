"""Realtime timing: the plant ticks on the wall clock, as a real drive does.

Ticks fall on absolute deadlines ``start + k * Ts`` of the monotonic clock, so
lateness never accumulates into drift. Between ticks the bench serves the bus;
at each tick it sends ``Feedback`` k at once and then applies, over [k, k+1),
the command that answered tick k - d (d = ``command_delay_periods``, the same
delay lockstep models), or holds the last applied command if that answer has
not come. A controller that answers every feedback within the period is
applied exactly as in lockstep, so the two modes give the same trace.

Between ticks the loop either blocks in the bus's receive or, with
``busy_poll`` on a CPU of its own (``harness.affinity``), polls it without
ever sleeping, as a realtime target does: a blocked process wakes up late by
up to milliseconds on a busy or virtualised machine. On this 2-core build
machine busy polling took the 1 kHz run's p99 tick lateness from about 1 ms
to 70 us (benchmarks/README.md). It is off when the controller is a thread of
this process, which a polling loop would starve of the GIL.

The bench measures what a bench measures (``harness.timing``): tick
lateness and overruns, loop latency, late, missing, duplicate and
out-of-order commands. The watchdog: once no ``Command`` has arrived for
``watchdog_periods`` periods the plant applies zero torque for the rest of the
run, reports PlantFault CONTROLLER_TIMEOUT, and the report says when and why.
"""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from harness.errors import ControllerError
from harness.plant_side import PlantSide

START_LEAD_S = 0.005  # first deadline after the handshake


class RealtimeRunner(PlantSide):
    mode = "realtime"

    def __init__(self, *args, busy_poll: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.busy_poll = busy_poll
        self._decided = -1       # the newest tick whose applied command has been chosen
        self._newest = -1        # the newest tick answered so far
        self._last_heard = 0     # the tick during which the last Command arrived

    def run(self) -> None:
        self.handshake()
        delay = self.scenario.command_delay_periods
        watchdog = self.scenario.watchdog_periods
        commands = self.trace.columns["torque_command_nm"]
        lateness = self.timing.lateness_s
        clock = time.monotonic
        applied_nm = 0.0
        gc.collect()
        gc.freeze()  # what exists now is never scanned again: a full collection costs ms otherwise
        start = clock() + START_LEAD_S
        started = time.perf_counter()
        try:
            for k in range(self.ticks):
                deadline = start + k * self.period_s
                self._serve_until(deadline, blocking=not self.busy_poll)
                late_s = clock() - deadline
                lateness[k] = late_s
                if late_s >= self.period_s:
                    self.timing.overruns += 1
                self.send_feedback(k)
                self.record_tick(k)
                if k == self.ticks - 1:
                    break
                self._serve_until(0.0, blocking=False)  # what came in while we sent
                due = k - delay
                self._decided = k
                if due >= 0 and not math.isnan(commands[due]):
                    applied_nm = commands[due]
                if self.fault is None and k - self._last_heard > watchdog:
                    self.trip("CONTROLLER_TIMEOUT", k, f"controller timeout: no Command for {watchdog} periods")
                self.advance(k, applied_nm)
        finally:
            self.timing.wall_s = time.perf_counter() - started
            gc.unfreeze()
            self.stop()

    def missing_commands(self) -> int:
        """Answers that were due (applied at a tick before the last) and never came."""
        due = max(self.trace.length - 1 - self.scenario.command_delay_periods, 0)
        return int(np.isnan(self.trace.columns["torque_command_nm"][:due]).sum())

    def _serve_until(self, until: float, blocking: bool) -> None:
        """Handle frames until the monotonic time ``until``: block in recv, or poll."""
        while True:
            remaining = until - time.monotonic()
            if remaining <= 0 and blocking:
                return
            answer = self.receive(max(remaining, 0.0) if blocking else 0.0)
            if answer is not None:
                self._on_command(*answer)
            elif not blocking and remaining <= 0:
                return

    def _on_command(self, received_s: float, command: dict[str, float]) -> None:
        tick = self.tick_of(command["CounterEcho"])
        if tick < 0:
            return
        if command["ControllerState"] != self.controller_running:
            raise ControllerError(f"the controller answered tick {tick} in state "
                                  f"{int(command['ControllerState'])} instead of RUNNING")
        self._last_heard = self.tick
        commands = self.trace.columns["torque_command_nm"]
        if not math.isnan(commands[tick]):
            self.timing.duplicate_commands += 1
            return
        if tick < self._newest:
            self.timing.out_of_order_commands += 1
        self._newest = max(self._newest, tick)
        if tick + self.scenario.command_delay_periods <= self._decided:
            self.timing.late_commands += 1
        commands[tick] = command["TorqueRef"]
        self.timing.latency_s[tick] = received_s - self.feedback_sent_s[tick]
        self.commands_received += 1
