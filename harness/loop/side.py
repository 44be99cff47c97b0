"""The plant's side of the bus, whatever the loop and whatever the clock.

:class:`LoopSide` owns what every loop shares: sending and logging frames,
receiving the controller's answers and filing its telemetry, the START
handshake, the tick counter and the send times behind the loop latency, the
timing accounting and the fault latch. A kind of loop subclasses it with its
plant: the frames it sends and the trace rows it writes (the hooks below).
:mod:`harness.loop.lockstep` and :mod:`harness.loop.realtime` are the clocks
that drive it.

The controller's side of the contract is in ``docs/protocol.md``: it
acknowledges START with its answer frame echoing the BenchControl
``Sequence``, and answers every feedback frame with an answer echoing its
counter (its telemetry, if any, goes first). Every other frame the side meets
is counted, logged and never applied (:mod:`harness.loop.checks`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import can

from harness.errors import BusError, ControllerError, CrcError, FrameError, LockstepTimeout, PlantDiverged
from harness.faults.record import FaultRecord
from harness.loop.checks import FrameBudget, FrameChecks
from harness.loop.roles import FrameRoles, modulus
from harness.record.frame_log import FrameLog
from harness.record.timing import TimingRecorder
from harness.record.trace import Trace
from harness.wire.bus import echoes_own
from harness.wire.codec import Codec

POLL_S = 0.25  # a blocked wait looks at the controller's liveness, and START is repeated, this often
RECENT_FRAMES = 6  # frames quoted by a timeout error


@dataclass(frozen=True)
class Fault:
    """A plant fault, latched at ``tick``: from then on the plant applies its idle command."""

    code: str      # e.g. a PlantFault choice of the DBC
    tick: int
    t_s: float
    message: str


def _nothing() -> None:
    pass


def _not_recorded(by: str, what: str, tick: int) -> None:
    pass


def _never(tick: int) -> bool:
    return False


class LoopSide:
    """Frames in and out for one run; a kind's subclass adds its plant.

    Hooks: ``liveness`` raises if the controller is known to be dead;
    ``pump`` runs an inline controller after each frame sent; ``on_start``
    is called once the controller has acknowledged START; ``fault_record``
    (a :class:`~harness.faults.record.FaultRecord`, if the scenario has
    ``[[faults]]``) is told what the side detects (:meth:`detected`), and the
    plant faults a kind applies; ``exchange_lost(k)`` says whether a fault
    lost tick k's feedback or its answer (the fault layer's ``lost``).

    A subclass sets ``roles`` (its :class:`FrameRoles`) and ``idle_command``
    (what the plant applies before the first answer and once faulted, and
    ``idle_description`` in words), and
    implements the hooks of the section "what a kind adds".
    """

    roles: ClassVar[FrameRoles]
    idle_command: ClassVar[Any]
    idle_description: ClassVar[str] = "its idle command"  # for the fault's message: "zero torque"

    def __init__(self, scenario, bus: can.BusABC, codec: Codec, frame_log: FrameLog, trace: Trace, *,
                 liveness: Callable[[], None] = _nothing, on_start: Callable[[], None] = _nothing,
                 pump: Callable[[], None] = _nothing, fault_record: FaultRecord | None = None,
                 exchange_lost: Callable[[int], bool] = _never) -> None:
        self.scenario = scenario
        self.bus = bus
        self.codec = codec
        self.frame_log = frame_log
        self.trace = trace
        self.liveness = liveness
        self.on_start = on_start
        self.pump = pump
        self.fault_record = fault_record
        #: detected(by, what, tick): what the bench met (a bad frame's kind, ``fault CODE``, ...), for the record
        self.detected = fault_record.detected if fault_record is not None else _not_recorded
        self.exchange_lost = exchange_lost
        self.period_s = scenario.control_period_s
        self.ticks = scenario.periods + 1
        self.timing = TimingRecorder(self.period_s, "", lateness_s=trace.columns["tick_lateness_s"],
                                     latency_s=trace.columns["loop_latency_s"])
        self.fault: Fault | None = None
        self._applied = self.idle_command  # what the plant applied over the last period
        self.tick = -1                     # the newest tick whose feedback went out
        self.run_over = False              # set as the run ends, before its STOP
        #: False when an ECU's mapping speaks for the side (harness.ecu): the bench's own frames stay off its bus
        self.bench_frames = True
        #: one line for a frame, in errors and the frame checks (an ECU's link puts its own DBC's here)
        self.describe: Callable[[can.Message], str] = codec.describe
        roles = self.roles
        self.feedback_name, self.answer_name = roles.feedback, roles.answer
        self._control = codec.frame(roles.control)
        self._answer = codec.frame(roles.answer)
        self._telemetry = codec.frame(roles.telemetry) if roles.telemetry else None
        #: ticks are told apart modulo this (the feedback counter's range: 256 for an 8-bit counter)
        self.counter_modulus = modulus(codec, roles.feedback, roles.counter)
        self._sent_s = [math.nan] * self.counter_modulus   # perf_counter stamps of the newest ticks
        #: the answer filed for each of the newest ``counter_modulus`` ticks (slot tick % modulus)
        self.answer_tick = [-1] * self.counter_modulus
        self.answer_command: list[Any] = [self.idle_command] * self.counter_modulus
        self.checks = FrameChecks(FrameBudget(scenario.bad_frames_pct, scenario.bad_frames_in_a_row),
                                  scenario.periods, lambda code, message: self.trip(code, max(self.tick, 0), message),
                                  lambda msg: self.describe(msg), lambda kind, tick: self.detected("bench", kind, tick))
        #: udp_multicast returns a node's own frames: there a frame on an id this side sends is its echo
        self._echoes_own = echoes_own(bus)
        self._own_ids = frozenset(codec.frame(name).frame_id for name in roles.plant_sends())
        self._last_answer: can.Message | None = None
        self._recent: deque[can.Message] = deque(maxlen=RECENT_FRAMES)
        #: frames sent (True) and received (False) since the last :meth:`log_frames`, in the bus's order
        self._unlogged: deque[tuple[can.Message, bool]] = deque()
        #: set by a clock that files telemetry itself (:meth:`file_received_telemetry`) instead of as it comes
        self.telemetry_deferred = False
        self._unfiled: deque[can.Message] = deque()
        self._feedback_ahead: tuple[int, can.Message] | None = None
        self._sequence = 0
        self._answer_id = self._answer.frame_id
        self._telemetry_id = self._telemetry.frame_id if self._telemetry else None
        self._echo, self._state = roles.counter_echo, roles.state
        self.controller_running = self._answer.choice(roles.state, "RUNNING")
        self.controller_fault = self._answer.choice(roles.state, "FAULT")
        self._start = self._control.choice("BenchCommand", "START")
        self._stop = self._control.choice("BenchCommand", "STOP")

    # -- what a kind adds -----------------------------------------------------

    def send_initial_reference(self) -> None:
        """The reference in force before the run, sent before each START."""

    def feedback_frame(self, counter: int) -> can.Message:
        """The feedback frame of the plant's present state, with ``counter``.

        Lockstep may call it for tick k + 1 before answer k is in (:meth:`prepare_feedback`): it must
        depend on the plant's state after its step only."""
        raise NotImplementedError

    def send_feedback(self, k: int) -> None:
        """Tick k's frames; the feedback itself (:meth:`feedback_of`) through :meth:`send_tick`."""
        self.send_tick(k, self.feedback_of(k))

    def command_value(self, answer: dict[str, float]) -> Any:
        """What the plant applies, from a decoded answer."""
        raise NotImplementedError

    def record_command(self, k: int, command: Any) -> None:
        """The answer to tick k, in the trace."""

    def file_telemetry(self, telemetry: dict[str, float]) -> None:
        """A telemetry frame, filed in the trace under the tick it echoes (:meth:`tick_of`)."""

    def record_tick(self, k: int) -> None:
        """The state at tick k (before the period that starts there); sets ``trace.length``."""
        raise NotImplementedError

    def check_plant(self, k: int) -> None:
        """Trip (:meth:`trip`) if the plant is outside its limits at tick k; :meth:`diverged` if its state
        is not finite."""

    def command_in_range(self, command: Any) -> bool:
        """Whether the plant can apply ``command`` as it is (beyond it, the scenario's ``bad_command``)."""
        return True

    def advance(self, k: int, command: Any) -> None:
        """Apply ``command`` over the period [k, k+1) and record what was applied."""
        raise NotImplementedError

    def send_status(self, k: int, final: bool = False) -> None:
        """The plant's status frame, if the loop has one."""

    def advance_reference(self, k: int) -> bool:
        """Move the reference in force to tick k's; True if it changed (or k is 0). An ECU's mapping
        (:mod:`harness.ecu`) sends it on its own frames."""
        return k == 0

    def ecu_command(self, source: str, value: float) -> Any:
        """What the plant applies from an ECU's command, ``value`` in the bench's unit of the kind's command role
        whose ``source`` it is (:class:`harness.ecu.quantities.EcuRole`)."""
        raise NotImplementedError

    # -- the mechanism --------------------------------------------------------

    def step(self, k: int, command: Any) -> None:
        """The period [k, k+1): ``command`` (the idle command once faulted; one out of range as the scenario's
        ``bad_command`` says), then the plant's own checks on its state at k + 1, before that tick's
        feedback is encoded."""
        if self.fault is not None:
            command = self.idle_command
        elif not self.command_in_range(command):
            self.timing.bad_commands += 1
            self.detected("bench", "bad_command", k)
            policy = self.scenario.bad_command
            if policy == "fault":
                self.trip("BAD_COMMAND", k, f"bad command: {command!r} is beyond what the plant can apply")
                command = self.idle_command
            elif policy == "refuse":
                command = self._applied
        self._applied = command
        self.advance(k, command)
        self.check_plant(k + 1)

    def diverged(self, code: str, k: int, state: str) -> None:
        """The plant's state at tick k is not finite (NaN or an infinity): trip ``code`` and end the run."""
        self.trip(code, k, f"the plant's state is not finite ({state}): its integration diverged")
        raise PlantDiverged(f"the plant's state is not finite at tick {k} ({state}); the run ends there")

    def trip(self, code: str, k: int, message: str) -> None:
        """Latch a fault at tick k (the first one stays)."""
        if self.fault is None:
            self.detected("bench", f"fault {code}", k)
            t_s = k * self.period_s
            self.fault = Fault(code, k, t_s, f"{message} at t = {t_s:.4f} s (tick {k}); "
                               f"{self.idle_description} from then on")

    # -- frames out -----------------------------------------------------------

    def send(self, msg: can.Message) -> float:
        """Send a frame (logged by the next :meth:`log_frames`); returns its send time (perf_counter, taken
        before the send).

        Loop latencies are measured on this process's own clock, never against
        an interface's timestamps (a device clock may drift from ours); the
        frame log gets the wall clock.
        """
        msg.timestamp = time.time()
        sent_s = time.perf_counter()  # before: an answer can arrive before send() returns
        try:
            self.bus.send(msg)
        except can.CanError as err:
            raise BusError(f"cannot send {self.describe(msg)}: {err}") from err
        self._unlogged.append((msg, True))
        try:
            self.pump()
        except (can.CanError, ValueError) as err:
            raise ControllerError(f"the inline controller failed: {err!r}") from err
        return sent_s

    def send_tick(self, k: int, feedback: can.Message) -> None:
        """Tick k's feedback frame: from now on k is the newest tick, and answers to it are timed."""
        self.tick = k
        self._sent_s[k % self.counter_modulus] = self.send(feedback)
        self.log_frames()

    def prepare_feedback(self, k: int) -> None:
        """Encode tick k's feedback frame ahead, once the plant is at tick k: :meth:`feedback_of` then
        gives it, and the send the controller waits for costs only the send."""
        self._feedback_ahead = (k, self.feedback_frame(k % self.counter_modulus))

    def feedback_of(self, k: int) -> can.Message:
        """Tick k's feedback frame: the one prepared ahead for k, or encoded now."""
        ahead, self._feedback_ahead = self._feedback_ahead, None
        if ahead is not None and ahead[0] == k:
            return ahead[1]
        return self.feedback_frame(k % self.counter_modulus)

    def send_bench_control(self, command: int) -> int:
        sequence = self._sequence
        self.send(self._control.encode(
            {"BenchCommand": command, "ControlPeriod": self.scenario.control_period_us, "Sequence": sequence}))
        self._sequence = (self._sequence + 1) & 0xFF
        return sequence

    def end_run(self, interrupted: bool) -> None:
        """The run is over, however it ended: the telemetry still kept is filed (best effort), then STOP
        and a final status, unless a signal ended it (see :meth:`stop`); then every frame is logged."""
        self.run_over = True
        try:
            self.file_received_telemetry()
            if not interrupted:
                self.stop()
        finally:
            self.log_frames()

    def stop(self) -> None:
        """STOP to the controller and a final status; best effort (the run may be failing).

        Not after Ctrl-C or SIGTERM: the signal may have landed inside a bus call (python-can's virtual
        bus is a ``queue.Queue``) and left its lock held, and a send would then wait forever. A
        controller process is stopped by pid instead (:mod:`harness.launch`).
        """
        try:
            self.send_bench_control(self._stop)
            self.send_status(max(self.tick, 0), final=True)
        except (BusError, ControllerError):
            pass

    # -- frames in ------------------------------------------------------------

    def receive(self, timeout_s: float) -> tuple[float, dict[str, float]] | None:
        """The next answer frame (when it was received, perf_counter, and its signals), or None after ``timeout_s``.

        Telemetry met on the way is filed in the trace, or kept for :meth:`file_received_telemetry`
        if ``telemetry_deferred``; any other frame is counted (:attr:`checks`) and dropped. Frames are
        logged later (:meth:`log_frames`).
        """
        deadline = time.monotonic() + timeout_s
        answer_id, telemetry_id, checks = self._answer_id, self._telemetry_id, self.checks
        while True:
            try:
                msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            except can.CanOperationError as err:
                if isinstance(err.__cause__, OSError) or err.__cause__ is None:
                    raise BusError(f"cannot receive: {err}") from err
                checks.bad_frame("undecodable", self.tick, None, f"{err}: {err.__cause__!r}")
                continue
            except can.CanError as err:
                raise BusError(f"cannot receive: {err}") from err
            if msg is None:
                return None
            received_s = time.perf_counter()
            self._unlogged.append((msg, False))
            frame_id = msg.arbitration_id
            if frame_id == answer_id and not msg.is_extended_id:
                try:
                    answer = self._answer.accept(msg)
                except CrcError as err:
                    checks.bad_frame("crc", self.tick, msg, str(err))
                    continue
                except FrameError as err:
                    checks.bad_frame("malformed", self.tick, msg, str(err))
                    continue
                self._last_answer = msg
                return received_s, answer
            if frame_id == telemetry_id and not msg.is_extended_id:
                if self.telemetry_deferred:
                    self._unfiled.append(msg)
                else:
                    self._file_telemetry_frame(msg)
            elif frame_id in self._own_ids and not msg.is_extended_id:
                if not self._echoes_own:
                    checks.bad_frame("foreign_sender", self.tick, msg)
            else:
                checks.ignore(msg, self.tick)

    def file_received_telemetry(self) -> None:
        """File the telemetry frames kept since the last call (decoded now), each under the newest tick
        with its counter as the kind's :meth:`file_telemetry` finds it; a malformed one is counted.

        Called once the next feedback is out, a frame is placed against that tick: the answer's own
        telemetry lands where it did, and only a frame echoing a counter the controller has not been
        sent yet lands on the tick just sent.
        """
        unfiled = self._unfiled
        while unfiled:
            self._file_telemetry_frame(unfiled.popleft())

    def _file_telemetry_frame(self, msg: can.Message) -> None:
        try:
            telemetry = self._telemetry.decode(msg)
        except FrameError as err:
            self.checks.bad_frame("malformed", self.tick, msg, str(err))
            return
        self.file_telemetry(telemetry)

    def file_answer(self, tick: int, command: Any) -> bool:
        """File the answer to ``tick``: True if it is its first. A repeat is a duplicate if it carries the
        same command (counted in the timing report), else a second node's (a bad frame, ``conflicting``)."""
        slot = tick % self.counter_modulus
        if self.answer_tick[slot] != tick:
            self.answer_tick[slot], self.answer_command[slot] = tick, command
            self.checks.good()
            return True
        if command == self.answer_command[slot]:
            self.timing.duplicate_commands += 1
            self.detected("bench", "duplicate_command", self.tick)
        else:
            self.checks.bad_frame("conflicting", self.tick, self._last_answer,
                                  f"tick {tick} was answered with {self.answer_command[slot]!r}")
        return False

    def unexpected_echo(self) -> None:
        """An answer echoing a counter no tick of the run has had yet: counted, never applied."""
        self.checks.bad_frame("unexpected_echo", self.tick, self._last_answer)

    def echo_of(self, answer: dict[str, float]) -> int:
        return int(answer[self._echo])

    def check_running(self, tick: int, answer: dict[str, float]) -> bool:
        """Whether to file the answer to ``tick``. One in state FAULT latches CONTROLLER_FAULT (the
        controller's own watchdog or protection: the idle command from then on, and the run goes on) and is
        filed unless ``tick`` was answered already (then it is the controller's report, not a second node's
        answer); any other state but RUNNING is an error."""
        state = answer[self._state]
        if state == self.controller_running:
            return True
        if state != self.controller_fault:
            raise ControllerError(f"the controller answered tick {tick} in state {int(state)} instead of RUNNING")
        self.trip("CONTROLLER_FAULT", tick, f"the controller reported FAULT answering tick {tick} (its feedback "
                  "watchdog, or its own protection)")
        return self.answer_tick[tick % self.counter_modulus] != tick

    def record_latency(self, tick: int, received_s: float) -> None:
        self.timing.latency_s[tick % self.trace.capacity] = received_s - self._sent_s[tick % self.counter_modulus]

    def tick_of(self, counter: float) -> int:
        """The newest tick whose counter is ``counter`` (-1 if before the run)."""
        return self.tick - ((self.tick - int(counter)) % self.counter_modulus)

    def handshake(self) -> None:
        """Reference and START, repeated every POLL_S, until START is acknowledged RUNNING.

        The reference goes first each time, so that the controller starts from
        it even if it was still starting a moment ago.
        """
        timeout_s = self.scenario.startup_timeout_s
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send_initial_reference()
            sequence = self.send_bench_control(self._start)
            until = min(deadline, time.monotonic() + POLL_S)
            while (answer := self.receive(max(0.0, until - time.monotonic()))) is not None:
                _, command = answer
                if command[self._echo] != sequence:
                    continue
                if command[self._state] != self.controller_running:
                    raise ControllerError(
                        f"the controller answered START in state {int(command[self._state])} instead of "
                        f"RUNNING: does it run the scenario's {self.scenario.control_period_us} us control period?")
                self.log_frames()
                self.timing.frames = self.timing.bits = 0  # bus load counts the run, not the handshake
                self.on_start()
                return
            self.liveness()
        raise LockstepTimeout(f"no controller acknowledged BenchControl START within {timeout_s:g} s{self.seen()}")

    def note_received(self, msg: can.Message) -> None:
        """A frame read by someone else than :meth:`receive` (an ECU's link), logged by the next :meth:`log_frames`."""
        self._unlogged.append((msg, False))

    def log_frames(self) -> None:
        """Log and count the frames sent and received since the last call, in the order they were.

        Called once each tick's feedback is out, at the end of a run, and by the bench before it
        closes the frame log (a run that failed before its first tick): from an answer to the next
        feedback a frame costs only its send or its decode. The sent frames keep the bench's own
        stamp (:meth:`send`).
        """
        unlogged = self._unlogged
        if unlogged:
            sent, received, count, recent = (self.frame_log.sent, self.frame_log.received, self.timing.count_frame,
                                             self._recent.append)
            while unlogged:
                msg, outgoing = unlogged.popleft()
                count(msg.dlc, msg.is_extended_id)
                if outgoing:
                    sent(msg)
                else:
                    recent(msg)
                    received(msg)

    def seen(self) -> str:
        recent = [*self._recent, *(msg for msg, outgoing in self._unlogged if not outgoing)][-RECENT_FRAMES:]
        if not recent:
            return "; no frame from the controller was seen"
        return "; last frames seen: " + "; ".join(self.describe(m) for m in recent)
