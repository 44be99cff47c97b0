"""The realtime clock: the plant ticks on the wall clock, as a real drive does, for any kind of loop.

Ticks fall on absolute deadlines ``start + k * Ts`` of a monotonic clock
(``perf_counter``), so lateness never accumulates into drift. Between ticks
the bench serves the bus; at each tick it sends its feedback frame k at once and
then applies, over [k, k+1), the answer to tick k - d (d =
``command_delay_periods``, the same delay lockstep models), or, if that
answer has not come, the newest answer to an earlier tick (the newest command
held). A controller that answers every feedback within the period is
applied exactly as in lockstep, so the two modes give the same trace.

Between ticks the loop either blocks in the bus's receive or, with
``busy_poll`` on a CPU of its own (:mod:`harness.affinity`), polls it without
ever sleeping, as a realtime target does: a blocked process wakes up late by
up to milliseconds on a busy or virtualised machine. On this 2-core build
machine busy polling took the 1 kHz run's p99 tick lateness from about 1 ms
to 9-184 us (benchmarks/README.md). It is off when the controller is a thread of
this process, which a polling loop would starve of the GIL.

The bench measures what a bench measures (:mod:`harness.record.timing`): tick
lateness and overruns (a period whose work ended after the next deadline),
loop latency, late, missing, duplicate and
out-of-order commands. The watchdog: once no answer has arrived for
``watchdog_periods`` periods the plant latches the fault CONTROLLER_TIMEOUT
and applies its idle command for the rest of the run (zero torque, zero
volts), and the report says when and why.
"""

from __future__ import annotations

import time

from harness.errors import HilError, ScenarioError
from harness.loop.heap import frozen_heap
from harness.loop.side import POLL_S, LoopSide

START_LEAD_S = 0.005  # first deadline after the handshake
#: Periods of feedback exchanged at the initial state before the run, then START again (which resets
#: the controller): a cold controller process answers its first frames up to several periods late,
#: which would show in the run as a step response delayed by those periods.
WARM_UP_PERIODS = 100


class RealtimeClock:
    mode = "realtime"

    def __init__(self, side: LoopSide, busy_poll: bool = False) -> None:
        self.side = side
        side.timing.mode = self.mode
        self.busy_poll = busy_poll
        modulus = side.counter_modulus
        #: a trace row is final this many ticks later: no answer can still name its tick
        self.settled_ticks = modulus + side.scenario.command_delay_periods
        trace = side.trace
        if trace.capacity < trace.ticks and self.settled_ticks + 2 * trace.SPILL_ROWS > trace.capacity:
            raise HilError(f"a feedback counter of {modulus} values needs a trace ring of at least "
                           f"{self.settled_ticks + 2 * trace.SPILL_ROWS} rows in realtime, not {trace.capacity}")
        self._answered = 0       # ticks answered (once each)
        self._decided = -1       # the newest tick whose applied command has been chosen
        self._newest = -1        # the newest tick answered so far
        self._last_heard = 0     # the tick during which the last answer arrived

    def run(self) -> None:
        side = self.side
        delay = side.scenario.command_delay_periods
        if delay < 1:
            raise ScenarioError(f"{side.scenario.path}: [scenario] command_delay_periods: realtime needs >= 1 (the "
                                "answer to tick k cannot arrive before the plant steps past k), got 0")
        side.handshake()
        self._warm_up()
        side.handshake()  # START again: the controller forgets the warm-up; its answers are drained
        watchdog = side.scenario.watchdog_periods
        lateness, keep, rows = side.timing.lateness_s, side.trace.keep, side.trace.capacity
        answer_tick, answers, modulus = side.answer_tick, side.answer_command, side.counter_modulus
        period_s, ticks, settled = side.period_s, side.ticks, self.settled_ticks
        clock = time.perf_counter
        applied, applied_tick = side.idle_command, -1
        with frozen_heap():  # from before the first deadline: the collection takes milliseconds
            start = clock() + START_LEAD_S
            next_liveness = start + POLL_S
            interrupted = False
            try:
                for k in range(ticks):
                    deadline = start + k * period_s
                    keep(k, k - settled)  # before the deadline: a spill (~1 ms a chunk) uses the period's slack
                    self._serve_until(deadline, blocking=not self.busy_poll)
                    lateness[k % rows] = clock() - deadline
                    side.send_feedback(k)
                    side.record_tick(k)
                    if k == ticks - 1:
                        break
                    self._serve_until(0.0, blocking=False)  # what came in while we sent
                    self._decided = k
                    # The newest answer to a tick <= k - d (a late one too); else hold what is applied.
                    for tick in range(k - delay, max(applied_tick, k - modulus), -1):
                        if answer_tick[tick % modulus] == tick:
                            applied, applied_tick = answers[tick % modulus], tick
                            break
                    if applied_tick != k - delay and k >= delay:
                        side.detected("bench", "command_held", k)  # the answer due was not in
                    if clock() >= next_liveness:
                        side.liveness()
                        next_liveness = clock() + POLL_S
                    if side.fault is None and k - self._last_heard > watchdog:
                        side.liveness()  # a dead controller process is an error, not a timeout
                        side.trip("CONTROLLER_TIMEOUT", k,
                                  f"controller timeout: no {side.answer_name} for {watchdog} periods")
                    side.step(k, applied)
                    if clock() > deadline + period_s:
                        side.timing.overruns += 1  # the period's work ended after the next deadline
            except KeyboardInterrupt:
                interrupted = True
                raise
            finally:
                side.timing.wall_s = clock() - start
                side.end_run(interrupted)

    def _warm_up(self) -> None:
        """Exchange WARM_UP_PERIODS feedback frames of the initial state at the run's pace; answers discarded."""
        side = self.side
        start = time.perf_counter() + START_LEAD_S
        for w in range(WARM_UP_PERIODS):
            deadline = start + w * side.period_s
            while (remaining := deadline - time.perf_counter()) > 0:
                side.receive(remaining if not self.busy_poll else 0.0)
            side.send(side.feedback_frame(w % side.counter_modulus))

    def missing_commands(self) -> int:
        """Answers that were due (applied at a tick before the last) and never came."""
        side = self.side
        length = side.trace.length
        due = max(length - 1 - side.scenario.command_delay_periods, 0)
        answered_later = sum(side.answer_tick[t % side.counter_modulus] == t for t in range(due, length))
        return due - (self._answered - answered_later)

    def _serve_until(self, until: float, blocking: bool) -> None:
        """Handle frames until ``until`` (perf_counter): block in recv, or poll."""
        receive = self.side.receive
        while True:
            remaining = until - time.perf_counter()
            if remaining <= 0 and blocking:
                return
            answer = receive(max(remaining, 0.0) if blocking else 0.0)
            if answer is not None:
                self._on_answer(*answer)
            elif not blocking and remaining <= 0:
                return

    def _on_answer(self, received_s: float, answer: dict[str, float]) -> None:
        side = self.side
        tick = side.tick_of(side.echo_of(answer))
        if tick < 0:
            side.unexpected_echo()
            return
        filed = side.check_running(tick, answer)
        self._last_heard = side.tick
        if not filed:  # the controller's FAULT report of a tick already answered
            return
        command = side.command_value(answer)
        if not side.file_answer(tick, command):  # a duplicate, or a second node's
            return
        if tick < self._newest:
            side.timing.out_of_order_commands += 1
            side.detected("bench", "out_of_order_command", side.tick)
        self._newest = max(self._newest, tick)
        if tick + side.scenario.command_delay_periods <= self._decided:
            side.timing.late_commands += 1
            side.detected("bench", "late_command", side.tick)
        self._answered += 1
        side.record_command(tick, command)
        side.record_latency(tick, received_s)
