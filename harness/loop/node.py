"""A reference controller node: a controller on the far side of the bus, whatever the loop.

:class:`NodeBase` is the node's state machine; a kind's node adds its control
law. A node knows the bench only through the DBC's frames (``docs/protocol.md``),
by the roles of its kind's :class:`~harness.loop.roles.FrameRoles`:

* the reference frame: the newest reference is kept;
* the feedback frame: one controller sample, answered with the telemetry
  frame (if the loop has one) and then the answer (the feedback's counter
  echoed). Telemetry goes first so that, in lockstep, a period's telemetry is
  on the bench's side of the bus when its answer arrives;
* ``BenchControl``: RESET clears the controller, START clears it and starts
  (the bench's ``ControlPeriod`` must match ours, or we answer FAULT), STOP
  stops. Each is acknowledged with an answer whose counter echo is the
  BenchControl ``Sequence`` and whose controller state is the new state.

A frame it cannot trust is counted in ``bad_frames`` by kind and dropped,
never raised (the first of each kind is named in the node's log): one that
does not fit its DBC message (``malformed``), a datagram that is not a frame
(``undecodable``), a CRC that is not its payload's (``crc``,
:mod:`harness.wire.e2e`), and a feedback counter or reference sequence equal
to the last one (``repeated``). A counter or sequence that jumps (frames
lost) is applied and counted in ``skipped``.

The feedback watchdog, a real drive controller's: while RUNNING, no valid
feedback frame (decoded, CRC good, in sequence) for ``feedback_timeout_s``
on the node's own monotonic clock (since START before the first one), and
the node latches FAULT: it counts it in ``feedback_timeouts``, logs one
line, sends one answer with its idle answer (zero torque, zero volts) in
state FAULT echoing the last feedback counter it applied (none if it has
applied none since START), and from then on answers every feedback with the
idle answer in FAULT, until the bench's next START or RESET. The clock is
looked at after every frame and every receive timeout of :meth:`serve`
(so the trip comes within ``POLL_S`` of the deadline), and after each
:meth:`pump`. :meth:`account` is what the node detected, for the bench's
report.

Two fault injections make the node a deliberately bad controller for testing
a bench's timing reports: ``answer_lag_periods`` holds each answer back until
that many later feedback frames have arrived (a late controller, with no
sleeping), and ``silent_after_periods`` stops answering after that many
feedback frames (a dead one).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import ClassVar

import can

from harness.errors import CrcError, FrameError
from harness.loop.roles import FrameRoles, modulus
from harness.wire.codec import Codec, Frame, hand_over

POLL_S = 0.1  # how often a blocked recv looks at the stop event


class NodeBase:
    """Serve one controller on ``bus`` until STOP (or until ``stop`` is set).

    A kind's node sets ``roles`` (its frames) and ``idle_answer`` (the answer's
    own signals when not running), and implements the control law in
    :meth:`_on_feedback`, the reference in :meth:`_on_reference` and
    :meth:`_reset_controller`.
    """

    roles: ClassVar[FrameRoles]
    idle_answer: ClassVar[Mapping[str, float]] = MappingProxyType({})

    def __init__(self, bus: can.BusABC, codec: Codec, period_s: float, *, answer_lag_periods: int = 0,
                 silent_after_periods: int | None = None, feedback_timeout_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic, log: logging.Logger | None = None) -> None:
        """``feedback_timeout_s``: the feedback watchdog's timeout (None: no watchdog); ``clock``: the
        node's monotonic clock in seconds (a test gives its own); ``log``: where what it detects is logged
        (this module's logger; ``hil controller`` puts it on its stderr, its log file)."""
        self.bus = bus
        self.codec = codec
        self.period_us = round(period_s * 1e6)
        self.answer_lag_periods = answer_lag_periods
        self.silent_after_periods = silent_after_periods
        self.log = log or logging.getLogger(__name__)
        roles = self.roles
        self._feedback = codec.frame(roles.feedback)
        self._reference = codec.frame(roles.reference)
        self._answer_frame = codec.frame(roles.answer)
        self._control = codec.frame(roles.control)
        self._counter, self._echo, self._state_signal = roles.counter, roles.counter_echo, roles.state
        self._idle = self._answer_frame.choice(roles.state, "IDLE")
        self._running = self._answer_frame.choice(roles.state, "RUNNING")
        self._fault = self._answer_frame.choice(roles.state, "FAULT")
        self._reset = self._control.choice("BenchCommand", "RESET")
        self._start = self._control.choice("BenchCommand", "START")
        self._stop = self._control.choice("BenchCommand", "STOP")
        self._feedback_id = self._feedback.frame_id
        self._reference_id = self._reference.frame_id
        self._control_id = self._control.frame_id
        self.state = self._idle
        self.answered = 0
        self.bad_frames: Counter[str] = Counter()
        self.skipped = 0
        self.feedback_timeout_s = feedback_timeout_s
        self.clock = clock
        self.feedback_timeouts = 0
        self.first_feedback_timeout_s: float | None = None  # after its START
        self._started_s = self._heard_s = clock()  # the newest START, and the newest valid feedback since
        self._last_counter: float | None = None    # of the newest feedback since START
        self._last_sequence: float | None = None   # of the newest reference
        self._sequence = roles.sequence
        self._counter_modulus = modulus(codec, roles.feedback, roles.counter)
        self._sequence_modulus = modulus(codec, roles.reference, roles.sequence)
        self._held: deque[list[can.Message]] = deque()

    @classmethod
    def accepted_frames(cls, codec: Codec) -> list[Frame]:
        """What the node's bus delivers."""
        return [codec.frame(name) for name in cls.roles.controller_receives()]

    def serve(self, exit_on_stop: bool = True, stop: threading.Event | None = None, busy_poll: bool = False) -> None:
        """Answer until STOP (if ``exit_on_stop``) or ``stop`` is set.

        ``busy_poll`` never sleeps in the bus's receive (for a CPU of its own:
        a blocked process wakes up late on a busy or virtualised machine).
        """
        timeout_s = 0.0 if busy_poll else POLL_S
        while stop is None or not stop.is_set():
            msg = self._receive(timeout_s)
            if msg is not None and self.handle(msg) == self._stop and exit_on_stop:
                return
            self.watch()

    def _receive(self, timeout_s: float) -> can.Message | None:
        """The bus's next frame, or None; a datagram the interface cannot unpack is a bad frame."""
        try:
            return self.bus.recv(timeout=timeout_s)
        except can.CanOperationError as err:
            if isinstance(err.__cause__, OSError) or err.__cause__ is None:
                raise
            self._bad_frame("undecodable", f"{err}: {err.__cause__!r}")
            return None

    def _bad_frame(self, kind: str, what: str) -> None:
        self.bad_frames[kind] += 1
        if self.bad_frames[kind] == 1:
            self.log.warning(f"hil controller: dropping a frame it cannot trust ({kind}: {what}); later ones "
                             "are only counted")

    def _in_sequence(self, value: float, last: float | None, modulus: int, what: str) -> bool:
        """False for a repeat of the last counter or sequence (counted, dropped); a jump is counted."""
        if last is not None:
            if value == last:
                self._bad_frame("repeated", f"{what} {int(value)} again")
                return False
            if value != (last + 1) % modulus:
                self.skipped += 1
        return True

    def pump(self, waiting: Callable[[], int]) -> None:
        """Answer every frame already waiting, without blocking (the bench's inline scheduling).

        ``waiting`` says how many frames the bus holds, filtered or not (python-can's ``VirtualBus``:
        its queue's ``qsize``). A receive that does not wait (``timeout=0``) cannot tell a frame the
        bus's filter dropped from an empty bus (both give None), and it is also dearer than asking.
        """
        recv, handle = self.bus.recv, self.handle
        while waiting():
            if (msg := recv(timeout=0)) is not None:  # None: a frame the bus's filter dropped
                handle(msg)
        self.watch()

    def watch(self) -> None:
        """The feedback watchdog: latch FAULT if RUNNING and no valid feedback came for ``feedback_timeout_s``."""
        if self.state != self._running or self.feedback_timeout_s is None:
            return
        now_s = self.clock()
        if now_s - self._heard_s <= self.feedback_timeout_s:
            return
        self.state = self._fault
        self.feedback_timeouts += 1
        since_start_s = now_s - self._started_s
        if self.first_feedback_timeout_s is None:
            self.first_feedback_timeout_s = since_start_s
        last = "none since START" if self._last_counter is None else f"the last was counter {int(self._last_counter)}"
        self.log.warning(f"hil controller: feedback watchdog: no {self.roles.feedback} for "
                         f"{now_s - self._heard_s:.3f} s (timeout {self.feedback_timeout_s:g} s, {since_start_s:.3f} s "
                         f"after START; {last}): FAULT, the idle answer until the next START or RESET")
        if self._last_counter is not None:
            self._send([self._command(self.idle_answer, self._last_counter)])

    def account(self) -> dict:
        """What the node detected (the bench's report, ``timing.controller_account``): frames it dropped by
        kind, counter jumps, feedback watchdog trips and the first one's time after its START, answers sent
        since the newest START."""
        return {"bad_frames": dict(self.bad_frames), "skipped": self.skipped,
                "feedback_timeouts": self.feedback_timeouts, "first_feedback_timeout_s": self.first_feedback_timeout_s,
                "answered": self.answered}

    def handle(self, msg: can.Message) -> int | None:
        """Act on one frame; returns the BenchCommand for BenchControl frames."""
        frame_id = msg.arbitration_id
        if frame_id == self._feedback_id:
            feedback = self._decoded(self._feedback, msg)
            if feedback is not None and self._in_sequence(counter := feedback[self._counter], self._last_counter,
                                                          self._counter_modulus, self.roles.feedback):
                self._last_counter = counter
                self._heard_s = self.clock()
                if self.state != self._running:
                    self._send([self._command(self.idle_answer, feedback[self._counter])])
                else:
                    self._send(self._on_feedback(feedback))
        elif frame_id == self._reference_id:
            reference = self._decoded(self._reference, msg)
            if reference is not None and self._in_sequence(sequence := reference[self._sequence],
                                                           self._last_sequence, self._sequence_modulus,
                                                           self.roles.reference):
                self._last_sequence = sequence
                self._on_reference(reference)
        elif frame_id == self._control_id:
            if (control := self._decoded(self._control, msg)) is not None:
                return self._bench_control(control)
        return None

    def _decoded(self, frame: Frame, msg: can.Message) -> dict[str, float] | None:
        try:
            return frame.accept(msg)
        except CrcError as err:
            self._bad_frame("crc", str(err))
        except FrameError as err:
            self._bad_frame("malformed", str(err))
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
                self.bus.send(hand_over(msg))

    def _bench_control(self, frame: dict[str, float]) -> int:
        command = frame["BenchCommand"]
        if command in (self._reset, self._start):
            self._reset_controller()
            self._held.clear()
            self.answered = 0
            self._last_counter = None
            self.state = self._idle
            self._started_s = self._heard_s = self.clock()
            if command == self._start:
                if frame["ControlPeriod"] == self.period_us:
                    self.state = self._running
                    self._warm_up()
                else:
                    self.state = self._fault
                    self.log.warning(f"hil controller: refusing START: the bench runs a "
                                     f"{int(frame['ControlPeriod'])} us control period, this controller is "
                                     f"configured for {self.period_us} us")
        elif command == self._stop:
            self.state = self._idle
        self.bus.send(hand_over(self._command(self.idle_answer, frame["Sequence"])))
        return command

    def _command(self, values: Mapping[str, float], counter: float) -> can.Message:
        """The answer frame: ``values`` with the node's state and ``counter`` echoed."""
        return self._answer_frame.encode({**values, self._state_signal: self.state, self._echo: counter})
