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
works. An answer to an earlier tick is a duplicate, or
a second node's if it disagrees (:meth:`LoopSide.file_answer`).

The watchdog: no answer within ``answer_timeout_s`` latches the fault
CONTROLLER_TIMEOUT at that tick (its message lists the last frames seen);
the plant applies its idle command and the run goes on to its end without
waiting for answers any more (those that still come are read and counted),
so a dead controller leaves a whole trace and a fault, not an incomplete
run. A controller process the bench started that has died is an error at
once. An exchange a fault of the scenario lost (``LoopSide.exchange_lost``:
the fault layer dropped or spoiled tick k's feedback or its answer) is not
waited for: the plant holds its command, as a drive does and as realtime
does, and latches CONTROLLER_TIMEOUT only once more than
``watchdog_periods`` exchanges in a row were lost; an answer that still
comes for such a tick is late (counted, never applied).
"""

from __future__ import annotations

import time
from collections import deque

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
        self._timed_out = False   # the watchdog tripped: no more waiting for answers
        self._missing = 0         # ticks never answered
        self._silent = 0          # exchanges lost in a row

    def run(self) -> None:
        side = self.side
        side.handshake()
        side.telemetry_deferred = True  # filed after the next feedback goes out (see below)
        pending = deque([side.idle_command] * side.scenario.command_delay_periods)
        ahead = side.scenario.command_delay_periods >= 1  # step before answer k comes (see above)
        keep = side.trace.keep
        held = side.idle_command  # what the plant applies for an answer that does not come
        with frozen_heap():
            started = time.perf_counter()
            interrupted = False
            try:
                for k in range(side.ticks):
                    side.send_feedback(k)
                    # From an answer to the next feedback is the loop's critical path: what is not needed
                    # to send the feedback comes after it, while the controller works.
                    side.file_received_telemetry()  # answer k - 1's
                    keep(k, k)  # every tick before k is final
                    side.record_tick(k)
                    last = k == side.ticks - 1
                    if ahead and not last:
                        side.step(k, pending.popleft())
                        side.prepare_feedback(k + 1)
                    answer = self._await_answer(k)
                    if answer is None:  # lost, or none comes any more: the command held (idle once faulted)
                        command = held
                    else:
                        command = held = side.command_value(answer)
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
        """Lockstep waits for every answer: only those lost to a fault or after the watchdog tripped are
        missing."""
        return self._missing

    def _await_answer(self, k: int) -> dict[str, float] | None:
        """The answer to tick k; None once the watchdog has tripped (the plant applies its idle command)."""
        side = self.side
        counter = k % side.counter_modulus
        timeout_s = 0.0 if self._timed_out else side.scenario.answer_timeout_s
        deadline = time.monotonic() + timeout_s
        while True:  # at least one receive: once timed out, or the exchange lost, what is there is still read
            remaining = deadline - time.monotonic()
            lost = side.exchange_lost(k)
            answer = side.receive(0.0 if lost else min(POLL_S, max(remaining, 0.0)))
            if answer is None:
                if remaining <= 0 or lost:
                    break
                side.liveness()
                continue
            received_s, command = answer
            echo = side.echo_of(command)
            if echo != counter:  # not the awaited answer: a repeat, a late one, or not from our controller
                tick = side.tick_of(echo)
                if tick < 0:
                    side.unexpected_echo()
                elif side.check_running(tick, command) and side.file_answer(tick, side.command_value(command)):
                    side.timing.late_commands += 1  # its tick's exchange was lost: the plant held its command
                    side.detected("bench", "late_command", k)
                continue
            self._silent = 0
            side.check_running(k, command)
            side.record_latency(k, received_s)
            return command
        self._missing += 1
        if lost and not self._timed_out:  # a fault lost the exchange: held, as in realtime, up to the watchdog
            self._silent += 1
            side.detected("bench", "command_held", k)
            watchdog = side.scenario.watchdog_periods
            if self._silent > watchdog:
                self._timed_out = True
                side.trip("CONTROLLER_TIMEOUT", k, f"controller timeout: no {side.answer_name} for {watchdog} periods")
            return None
        if not self._timed_out:
            side.liveness()  # a dead controller process is an error, not a timeout
            self._timed_out = True
            side.trip("CONTROLLER_TIMEOUT", k, f"controller timeout: no {side.answer_name} answering "
                      f"{side.feedback_name} counter {counter} within {timeout_s:g} s{side.seen()}")
        return None
