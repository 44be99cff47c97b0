"""The lockstep clock: deterministic, as fast as the bus allows, for any kind of loop.

Each tick k the plant sends its feedback frame k and waits for the answer that
echoes its counter before it sends frame k + 1. The answer to tick k is applied
from tick k + d, d = ``command_delay_periods`` (1 by default: what a real drive
sees when the controller answers within the period and the drive applies the
newest command at its next tick). With d >= 1 the command of the period
[k, k+1) is known before answer k comes, so the plant steps while it waits, as
the realtime clock does: across processes the plant's work overlaps the
controller's instead of adding to the round trip, and feedback k + 1 is
encoded before answer k comes. With d = 0 it steps once answer k is in.
Whatever else the next feedback does not need (filing answer k's telemetry,
spilling the trace) comes after that feedback is sent, while the controller
works. No answer within ``answer_timeout_s`` ends the run with an error
listing the last frames seen. An answer to an earlier tick is a duplicate, or
a second node's if it disagrees (:meth:`LoopSide.file_answer`).
"""

from __future__ import annotations

import time
from collections import deque

from harness.errors import LockstepTimeout
from harness.loop.heap import frozen_heap
from harness.loop.side import POLL_S, LoopSide


class LockstepClock:
    mode = "lockstep"
    #: a trace row is final one tick later: its answer comes before the next feedback is sent, its
    #: telemetry is filed right after that send, before the next row is recorded
    settled_ticks = 1

    def __init__(self, side: LoopSide) -> None:
        self.side = side
        side.timing.mode = self.mode

    def run(self) -> None:
        side = self.side
        side.handshake()
        side.telemetry_deferred = True  # filed after the next feedback goes out (see below)
        pending = deque([side.idle_command] * side.scenario.command_delay_periods)
        ahead = side.scenario.command_delay_periods >= 1  # step before answer k comes (see above)
        keep = side.trace.keep
        with frozen_heap():
            started = time.perf_counter()
            interrupted = False
            try:
                for k in range(side.ticks):
                    side.send_feedback(k)
                    # From an answer to the next feedback is the loop's critical path: what is not needed
                    # to send the feedback comes after it, while the controller works.
                    try:
                        side.file_received_telemetry()  # answer k - 1's
                    finally:  # tick k's state is recorded even if that telemetry was malformed
                        keep(k, k)  # every tick before k is final
                        side.record_tick(k)
                    last = k == side.ticks - 1
                    if ahead and not last:
                        side.step(k, pending.popleft())
                        side.prepare_feedback(k + 1)
                    command = side.command_value(self._await_answer(k))
                    side.file_answer(k, command)
                    side.record_command(k, command)
                    if last:
                        break
                    pending.append(command)
                    if not ahead:
                        side.step(k, pending.popleft())
                side.file_received_telemetry()
            except KeyboardInterrupt:
                interrupted = True
                raise
            finally:
                side.timing.wall_s = time.perf_counter() - started
                side.end_run(interrupted)

    def missing_commands(self) -> int:
        """Lockstep waits for every answer: none is ever missing."""
        return 0

    def _await_answer(self, k: int) -> dict[str, float]:
        side = self.side
        counter = k % side.counter_modulus
        timeout_s = side.scenario.answer_timeout_s
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            answer = side.receive(min(POLL_S, remaining))
            if answer is None:
                side.liveness()
                continue
            received_s, command = answer
            echo = side.echo_of(command)
            if echo != counter:  # not the awaited answer: a repeat, or not from our controller
                tick = side.tick_of(echo)
                if tick < 0:
                    side.unexpected_echo(command)
                else:
                    side.file_answer(tick, side.command_value(command))
                continue
            side.check_running(k, command)
            side.record_latency(k, received_s)
            return command
        raise LockstepTimeout(
            f"no {side.answer_name} answering {side.feedback_name} counter {counter} "
            f"(tick {k}, t = {k * side.period_s * 1e3:.1f} ms) within {timeout_s:g} s{side.seen()}")
