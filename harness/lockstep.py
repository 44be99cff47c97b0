"""Lockstep timing (../shared/design.md): deterministic, as fast as the bus allows.

Each tick k the plant sends its feedback frame (``Feedback`` k, or
``PhaseCurrents`` k) and waits for the answer that echoes its counter; only
then does it advance one control period. The command answering tick k is
applied from tick k + d, d = ``command_delay_periods`` (1 by default: what a
real drive sees when the controller answers within the period and the drive
applies the newest command at its next tick). No answer
within ``answer_timeout_s`` ends the run with an error listing the last frames
seen.
"""

from __future__ import annotations

import time
from collections import deque

from harness.errors import LockstepTimeout
from harness.plant_side import POLL_S, PlantSide


class LockstepLoop:
    """The lockstep clock, for any loop side (a mixin before a :class:`~harness.plant_side.LoopSide`)."""

    mode = "lockstep"

    def run(self) -> None:
        self.handshake()
        pending = deque([self.idle_command] * self.scenario.command_delay_periods)
        started = time.perf_counter()
        try:
            for k in range(self.ticks):
                self.send_feedback(k)
                command = self.command_value(self._await_command(k))
                self.record_command(k, command)
                self.record_tick(k)
                if k == self.ticks - 1:
                    break
                pending.append(command)
                self.advance(k, pending.popleft())
        finally:
            self.timing.wall_s = time.perf_counter() - started
            self.stop()

    def _await_command(self, k: int) -> dict[str, float]:
        counter = k & 0xFF
        timeout_s = self.scenario.answer_timeout_s
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            answer = self.receive(min(POLL_S, remaining))
            if answer is None:
                self.liveness()
                continue
            received_s, command = answer
            if command["CounterEcho"] != counter:
                continue
            self.check_running(k, command)
            self.record_latency(k, received_s)
            return command
        raise LockstepTimeout(
            f"no {self.answer_name} answering {self.feedback_name} counter {counter} "
            f"(tick {k}, t = {k * self.period_s * 1e3:.1f} ms) "
            f"within {timeout_s:g} s{self.seen()}")


class LockstepRunner(LockstepLoop, PlantSide):
    """The speed loop in lockstep."""
