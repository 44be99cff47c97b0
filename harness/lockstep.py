"""Lockstep timing (../shared/design.md): deterministic, as fast as the bus allows.

Each tick k the plant sends ``Feedback`` k and waits for the ``Command`` that
echoes its counter; only then does it advance one control period. The command
answering tick k is applied from tick k + d, d = ``command_delay_periods`` (1
by default: what a real drive sees when the controller answers within the
period and the drive applies the newest command at its next tick). No answer
within ``answer_timeout_s`` ends the run with an error listing the last frames
seen.
"""

from __future__ import annotations

import time
from collections import deque

from harness.errors import LockstepTimeout
from harness.plant_side import POLL_S, PlantSide


class LockstepRunner(PlantSide):
    mode = "lockstep"

    def run(self) -> None:
        self.handshake()
        pending = deque([0.0] * self.scenario.command_delay_periods)
        command_column = self.trace.columns["torque_command_nm"]
        started = time.perf_counter()
        try:
            for k in range(self.ticks):
                self.send_feedback(k)
                command_nm = self._await_command(k)
                command_column[k] = command_nm
                self.record_tick(k)
                if k == self.ticks - 1:
                    break
                pending.append(command_nm)
                self.advance(k, pending.popleft())
        finally:
            self.timing.wall_s = time.perf_counter() - started
            self.stop()

    def _await_command(self, k: int) -> float:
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
            return command["TorqueRef"]
        raise LockstepTimeout(
            f"no Command answering Feedback counter {counter} (tick {k}, t = {k * self.period_s * 1e3:.1f} ms) "
            f"within {timeout_s:g} s{self.seen()}")
