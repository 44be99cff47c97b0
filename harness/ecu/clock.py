"""The free-running clock: the plant on the wall clock against an ECU that runs on its own timer.

A real drive ECU (ODrive, VESC, moteus and most production drives) runs its
speed loop on its own timer and sends its newest command; there is no echo to
wait for, so this is the one way to run it. After the ECU's enable sequence
(:meth:`EcuLink.enable`) the plant ticks on absolute deadlines ``start + k * Ts``
as the realtime clock's do (:mod:`harness.loop.realtime`); at each tick it
sends the feedback due (each message at its mapping's cycle), then applies,
over [k, k+1), the newest command received *before* tick k's feedback went
out: a command computed from feedback k - 1 by an ECU whose timer falls
between two plant ticks is applied at k, one period of delay as in lockstep.
What the plant applies never depends on how fast the host answers within a
period.

It measures what a bench measures on an ECU: tick lateness and overruns; the
loop latency from each feedback frame to the first command received after it
(the report's ``timing.latency_definition``: with no echo, the bench cannot
tell which feedback a command answered); the periods without a command
(``missing_commands``). The ECU's heartbeat state and error go into the trace
(:data:`~harness.ecu.link.ECU_COLUMNS`). The ECU reporting an error, leaving its
running state or falling silent latches CONTROLLER_FAULT or CONTROLLER_TIMEOUT
with the reason, and the disable sequence goes out at once; no command for
``watchdog_periods`` periods latches CONTROLLER_TIMEOUT as in realtime. From a
fault on the plant applies its idle command to the end of the run.
"""

from __future__ import annotations

import math
import time
from collections import deque

from harness.ecu.link import EcuLink
from harness.loop.heap import frozen_heap
from harness.loop.realtime import START_LEAD_S, WARM_UP_PERIODS
from harness.loop.side import POLL_S, LoopSide

LATENCY_DEFINITION = "from each feedback frame to the first command received after it (free-running: no echo)"


class FreeRunningClock:
    mode = "realtime"
    #: a trace row is final once the next tick's feedback is out: no later command names it
    settled_ticks = 2

    def __init__(self, side: LoopSide, link: EcuLink, busy_poll: bool = False) -> None:
        self.side = side
        self.link = link
        self.busy_poll = busy_poll
        side.timing.mode = "free_running"
        side.timing.latency_definition = LATENCY_DEFINITION
        self._missing = 0
        self._first_after = False  # whether the first command after the newest feedback has come
        self._sent_tick = -1       # the tick of the newest feedback sent (a feedback cycle may be longer)
        command = link.mapping.command
        #: a command is due every this many periods (its cycle, the DBC's or the mapping's; else every period)
        self.command_every = max(1, round(command.cycle_s / side.period_s)) if command.cycle_s else 1

    def run(self) -> None:
        side, link = self.side, self.link
        trace = side.trace
        watchdog = side.scenario.watchdog_periods
        lateness, latency, keep, rows = side.timing.lateness_s, side.timing.latency_s, trace.keep, trace.capacity
        state_column, error_column = trace.columns["ecu_state"], trace.columns["ecu_error"]
        period_s, ticks, settled = side.period_s, side.ticks, self.settled_ticks
        clock = time.perf_counter
        self._sent_s = float("nan")
        interrupted = False
        with frozen_heap():  # from before the enable: the collection takes milliseconds, the ECU waits for feedback
            link.enable()
            warmed_up_to = self._warm_up()
            side.timing.frames = side.timing.bits = 0  # bus load counts the run, not the enable sequence
            side.on_start()
            # on the warm-up's timeline: an ECU that set its timer's phase from the feedback keeps it
            start = warmed_up_to if warmed_up_to is not None else clock() + START_LEAD_S
            next_liveness = start + POLL_S
            last_heard = 0
            try:
                for k in range(ticks):
                    deadline = start + k * period_s
                    keep(k, k - settled)
                    self._serve_until(deadline, k, latency, rows)
                    lateness[k % rows] = clock() - deadline
                    applied = link.command          # the newest command before tick k's feedback
                    if k and k - 1 - link.command_tick >= self.command_every:
                        self._missing += 1          # none in its cycle: the plant holds what it applies
                        side.detected("bench", "command_held", k)
                    elif link.command_tick == k - 1:
                        last_heard = k
                    changed = side.advance_reference(k)
                    sent_s = link.send_tick(k, changed)
                    if not math.isnan(sent_s):
                        self._sent_s, self._sent_tick, self._first_after = sent_s, k, False
                    side.tick = k
                    side.record_tick(k)
                    state_column[k % rows], error_column[k % rows] = link.state, link.error
                    if k == ticks - 1:
                        break
                    if side.fault is None:
                        self._check_health(k, clock(), last_heard, watchdog)
                    if clock() >= next_liveness:
                        side.liveness()
                        next_liveness = clock() + POLL_S
                    side.step(k, applied)
                    if side.fault is not None:
                        link.disable_once()  # a plant trip as well as the ECU's own fault
                    if clock() > deadline + period_s:
                        side.timing.overruns += 1
            except KeyboardInterrupt:
                interrupted = True
                raise
            finally:
                side.timing.wall_s = clock() - start
                side.run_over = True
                if not interrupted:
                    link.disable()
                side.log_frames()

    def _warm_up(self) -> float | None:
        """Feedback of the initial state for the warm-up (``[ecu] warm_up_s``), at the run's pace, its commands
        discarded; returns the run's first deadline, the warm-up's next (None if there was none).

        A process's first exchanges come late (its code and caches cold; the first took 0.95 ms of a 1 ms period
        here). The ECU runs its loop on the initial state meanwhile: with the initial speed at the initial
        reference its integrator stays at rest; a scenario that starts elsewhere needs ``warm_up_s = 0``.
        """
        side, link = self.side, self.link
        warm_up_s = link.mapping.warm_up_s
        periods = WARM_UP_PERIODS if warm_up_s is None else round(warm_up_s / side.period_s)
        if not periods:
            return None
        link.enabled = False  # commands not filed
        start = time.perf_counter() + START_LEAD_S
        for w in range(periods):
            deadline = start + w * side.period_s
            while (remaining := deadline - time.perf_counter()) > 0:
                link.poll(0.0 if self.busy_poll else remaining)
            link.send_tick(w, w == 0)
        link.enabled = True
        return start + periods * side.period_s

    def _check_health(self, k: int, now_s: float, last_heard: int, watchdog: int) -> None:
        side, link = self.side, self.link
        problem = link.health(now_s)
        if problem is None and k - last_heard > watchdog:
            side.liveness()
            problem = "CONTROLLER_TIMEOUT", f"controller timeout: no {link.mapping.command.message} for {watchdog} periods"
        if problem is not None:
            side.trip(problem[0], k, problem[1])
            link.disable_once()

    def _serve_until(self, until: float, k: int, latency, rows: int) -> None:
        """Read the ECU's frames until ``until`` (perf_counter), blocking in recv or polling, and then what is
        still waiting (a late tick's): a command is filed under tick k - 1 (the period it came in), and the
        first after the newest feedback timed under that feedback's tick."""
        poll, clock, side, link = self.link.poll, time.perf_counter, self.side, self.link
        while True:
            remaining = until - clock()
            got = poll(remaining if remaining > 0 and not self.busy_poll else 0.0)
            if got and k:
                if not self._first_after:
                    self._first_after = True
                    latency[self._sent_tick % rows] = clock() - self._sent_s
                side.record_command(k - 1, link.command)
            elif got is None and remaining <= 0:
                return

    def missing_commands(self) -> int:
        """Periods during which no command came (after the first tick)."""
        return self._missing


class EcuLockstepClock:
    """Lockstep through a mapping whose command echoes the feedback's counter (``[command.*] echo``): each
    tick the plant sends its feedback and waits for the command that echoes it, as
    :class:`~harness.loop.lockstep.LockstepClock` does on the bench's own protocol, and applies it from tick
    k + d (``command_delay_periods``). No answer within ``answer_timeout_s`` latches CONTROLLER_TIMEOUT; the
    ECU's heartbeat and error are watched as in free-running."""

    mode = "lockstep"
    settled_ticks = 1

    def __init__(self, side: LoopSide, link: EcuLink) -> None:
        self.side = side
        self.link = link
        side.timing.mode = self.mode
        self._missing = 0
        self._timed_out = False

    def run(self) -> None:
        side, link = self.side, self.link
        trace = side.trace
        pending = deque([side.idle_command] * side.scenario.command_delay_periods)
        state_column, error_column, rows = trace.columns["ecu_state"], trace.columns["ecu_error"], trace.capacity
        held = side.idle_command
        interrupted = False
        with frozen_heap():
            link.enable()
            side.timing.frames = side.timing.bits = 0
            side.on_start()
            started = time.perf_counter()
            try:
                for k in range(side.ticks):
                    sent_s = link.send_tick(k, side.advance_reference(k))
                    side.tick = k
                    trace.keep(k, k)
                    side.record_tick(k)
                    state_column[k % rows], error_column[k % rows] = link.state, link.error
                    if self._await(link.sent_counter):
                        held = link.command
                        side.record_command(k, held)
                        side.timing.latency_s[k % rows] = link.command_received_s - sent_s
                    else:
                        self._missing += 1
                        if not self._timed_out:
                            self._timed_out = True
                            side.liveness()
                            side.trip("CONTROLLER_TIMEOUT", k, f"controller timeout: no {link.mapping.command.message}"
                                      f" echoing counter {link.sent_counter} within {side.scenario.answer_timeout_s:g} s"
                                      f"{side.seen()}")
                    if side.fault is None and (problem := link.health(time.perf_counter())) is not None:
                        side.trip(problem[0], k, problem[1])
                    if k == side.ticks - 1:
                        break
                    pending.append(held)
                    side.step(k, pending.popleft())
                    if side.fault is not None:
                        link.disable_once()
            except KeyboardInterrupt:
                interrupted = True
                raise
            finally:
                side.timing.wall_s = time.perf_counter() - started
                side.run_over = True
                if not interrupted:
                    link.disable()
                side.log_frames()

    def _await(self, counter: int) -> bool:
        """Read frames until the command echoing ``counter`` (True), or the answer timeout (False; at once
        once the watchdog has tripped)."""
        link, side = self.link, self.side
        deadline = time.monotonic() + (0.0 if self._timed_out else side.scenario.answer_timeout_s)
        while True:
            remaining = deadline - time.monotonic()
            command = link.poll(min(POLL_S, max(remaining, 0.0)))
            if command and link.command_echo == counter:
                return True
            if remaining <= 0:
                return False
            if not command:
                side.liveness()

    def missing_commands(self) -> int:
        return self._missing
