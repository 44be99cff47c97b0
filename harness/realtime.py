"""Realtime timing: the plant ticks on the wall clock, as a real drive does.

Ticks fall on absolute deadlines ``start + k * Ts`` of a monotonic clock
(``perf_counter``), so lateness never accumulates into drift. Between ticks
the bench serves the bus; at each tick it sends ``Feedback`` k at once and
then applies, over [k, k+1), the command that answered tick k - d (d =
``command_delay_periods``, the same delay lockstep models), or, if that
answer has not come, the newest answer to an earlier tick (the newest command
held). A controller that answers every feedback within the period is
applied exactly as in lockstep, so the two modes give the same trace.

Between ticks the loop either blocks in the bus's receive or, with
``busy_poll`` on a CPU of its own (``harness.affinity``), polls it without
ever sleeping, as a realtime target does: a blocked process wakes up late by
up to milliseconds on a busy or virtualised machine. On this 2-core build
machine busy polling took the 1 kHz run's p99 tick lateness from about 1 ms
to 9-184 us (benchmarks/README.md). It is off when the controller is a thread of
this process, which a polling loop would starve of the GIL.

The bench measures what a bench measures (``harness.timing``): tick
lateness and overruns (a period whose work ended after the next deadline),
loop latency, late, missing, duplicate and
out-of-order commands. The watchdog: once no ``Command`` has arrived for
``watchdog_periods`` periods the plant applies zero torque for the rest of the
run, reports PlantFault CONTROLLER_TIMEOUT, and the report says when and why.
"""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from harness.errors import ScenarioError
from harness.plant_side import POLL_S, PlantSide

START_LEAD_S = 0.005  # first deadline after the handshake
#: Periods of feedback exchanged at the initial state before the run, then START again (which resets
#: the controller): a cold controller process answers its first frames up to several periods late,
#: which would show in the run as a step response delayed by those periods.
WARM_UP_PERIODS = 100


class RealtimeRunner(PlantSide):
    mode = "realtime"

    def __init__(self, *args, busy_poll: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.busy_poll = busy_poll
        self._decided = -1       # the newest tick whose applied command has been chosen
        self._newest = -1        # the newest tick answered so far
        self._last_heard = 0     # the tick during which the last Command arrived

    def run(self) -> None:
        delay = self.scenario.command_delay_periods
        if delay < 1:
            raise ScenarioError(f"{self.scenario.path}: [scenario] command_delay_periods: realtime needs >= 1 (the "
                                "command answering tick k cannot arrive before the plant steps past k), got 0")
        self.handshake()
        self._warm_up()
        self.handshake()  # START again: the controller forgets the warm-up; its answers are drained
        watchdog = self.scenario.watchdog_periods
        commands = self.trace.columns["torque_command_nm"]
        lateness = self.timing.lateness_s
        clock = time.perf_counter
        applied_nm, applied_tick = 0.0, -1
        gc.collect()
        gc.freeze()  # what exists now is never scanned again: a full collection costs ms otherwise
        start = clock() + START_LEAD_S
        next_liveness = start + POLL_S
        try:
            for k in range(self.ticks):
                deadline = start + k * self.period_s
                self._serve_until(deadline, blocking=not self.busy_poll)
                lateness[k] = clock() - deadline
                self.send_feedback(k)
                self.record_tick(k)
                if k == self.ticks - 1:
                    break
                self._serve_until(0.0, blocking=False)  # what came in while we sent
                self._decided = k
                # The newest answer to a tick <= k - d (a late one too); else hold what is applied.
                for tick in range(k - delay, max(applied_tick, k - delay - 0xFF), -1):
                    if not math.isnan(commands[tick]):
                        applied_nm, applied_tick = commands[tick], tick
                        break
                if clock() >= next_liveness:
                    self.liveness()
                    next_liveness = clock() + POLL_S
                if self.fault is None and k - self._last_heard > watchdog:
                    self.liveness()  # a dead controller process is an error, not a timeout
                    self.trip("CONTROLLER_TIMEOUT", k, f"controller timeout: no Command for {watchdog} periods")
                self.advance(k, applied_nm)
                if clock() > deadline + self.period_s:
                    self.timing.overruns += 1  # the period's work ended after the next deadline
        finally:
            self.timing.wall_s = clock() - start
            gc.unfreeze()
            self.stop()

    def _warm_up(self) -> None:
        """Exchange WARM_UP_PERIODS feedback frames of the initial state at the run's pace; answers discarded."""
        plant = self.plant
        start = time.perf_counter() + START_LEAD_S
        for w in range(WARM_UP_PERIODS):
            deadline = start + w * self.period_s
            while (remaining := deadline - time.perf_counter()) > 0:
                self.receive(remaining if not self.busy_poll else 0.0)
            self.send(self.codec.feedback.encode({"Speed": plant.speed_rad_s, "Iq": plant.iq_a, "Id": plant.id_a,
                                                  "Counter": w & 0xFF}))

    def missing_commands(self) -> int:
        """Answers that were due (applied at a tick before the last) and never came."""
        due = max(self.trace.length - 1 - self.scenario.command_delay_periods, 0)
        return int(np.isnan(self.trace.columns["torque_command_nm"][:due]).sum())

    def _serve_until(self, until: float, blocking: bool) -> None:
        """Handle frames until ``until`` (perf_counter): block in recv, or poll."""
        while True:
            remaining = until - time.perf_counter()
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
        self.check_running(tick, command)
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
        self.record_latency(tick, received_s)
