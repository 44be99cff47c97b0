"""The plant emulator's side of the bus, shared by both timing modes.

:class:`LoopSide` owns what every loop shares: sending and logging frames,
receiving the controller's answers, the START handshake and the loop's
timing. :class:`PlantSide` is the speed loop's plant: the frames it sends
(``SpeedReference``, ``Feedback``, ``PlantStatus``), the ones it receives
(``Command``, ``ControllerTelemetry``), the trace rows and the plant's
faults; ``harness.phase_side`` is the phase-current loop's.
:mod:`harness.lockstep` and :mod:`harness.realtime` add the clock.

The controller's side of the contract is in ``docs/protocol.md``: it
acknowledges START with a ``Command`` echoing the BenchControl ``Sequence``,
and answers every ``Feedback`` with a ``Command`` echoing its ``Counter``
(its ``ControllerTelemetry``, if any, goes before the ``Command``).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can

from harness.codec import BenchCodec
from harness.errors import BusError, ControllerError, FrameError, LockstepTimeout
from harness.recorder import FrameLog, Trace
from harness.scenario import Scenario
from harness.timing import TimingRecorder
from plant.pmsm_drive import PmsmDrive

POLL_S = 0.25  # a blocked wait looks at the controller's liveness, and START is repeated, this often
RECENT_FRAMES = 6  # frames quoted by a timeout error


@dataclass(frozen=True)
class Fault:
    """A plant fault: the drive applies zero torque from ``tick`` on (latched)."""

    code: str      # a PlantFault choice of the DBC
    tick: int
    t_s: float
    message: str


class LoopSide:
    """Frames in and out for one run, whatever the loop; subclasses add the plant's frames and
    :meth:`run` with their clock.

    ``liveness`` raises if the controller is known to be dead; ``pump`` runs
    an inline controller after each frame sent; ``on_start`` is called once
    the controller has acknowledged START. A loop names its frames (BenchCodec
    attributes, as the controller nodes do): ``answer`` acknowledges
    BenchControl and answers each tick (with ``ControllerState`` and
    ``CounterEcho`` signals); ``telemetry`` is the controller's optional
    telemetry frame, filed by :meth:`file_telemetry`; ``feedback_name`` is the
    frame each tick sends, for error messages.
    """

    mode = ""
    answer = telemetry = feedback_name = ""

    def __init__(self, scenario, bus: can.BusABC, codec: BenchCodec, frame_log: FrameLog, trace: Trace,
                 liveness: Callable[[], None] = lambda: None,
                 on_start: Callable[[], None] = lambda: None, pump: Callable[[], None] = lambda: None) -> None:
        self.scenario = scenario
        self.bus = bus
        self.codec = codec
        self.frame_log = frame_log
        self.trace = trace
        self.liveness = liveness
        self.on_start = on_start
        self.pump = pump
        self.period_s = scenario.control_period_s
        self.ticks = scenario.periods + 1
        self.timing = TimingRecorder(self.period_s, self.mode, lateness_s=trace.columns["tick_lateness_s"],
                                     latency_s=trace.columns["loop_latency_s"])
        self.fault: Fault | None = None
        self.tick = -1                     # the newest tick whose Feedback went out
        self.feedback_sent_s: list[float] = [math.nan] * self.ticks   # perf_counter stamps
        self._recent: deque[can.Message] = deque(maxlen=RECENT_FRAMES)
        self._sequence = 0
        self._answer = answer = getattr(codec, self.answer)
        self._telemetry = getattr(codec, self.telemetry)
        self.answer_name = answer.message.name
        self._command_id = answer.frame_id
        self._telemetry_id = self._telemetry.frame_id

        value = codec.choice
        self.controller_running = value(answer.message.name, "ControllerState", "RUNNING")
        self._start = value("BenchControl", "BenchCommand", "START")
        self._stop = value("BenchControl", "BenchCommand", "STOP")

    @classmethod
    def frame_ids(cls, codec: BenchCodec) -> list[int]:
        """What the bench's bus accepts (also drops udp_multicast's echo of its own frames)."""
        return [getattr(codec, cls.answer).frame_id, getattr(codec, cls.telemetry).frame_id]

    def run(self) -> None:
        raise NotImplementedError

    def missing_commands(self) -> int:
        """Due answers that never came (lockstep waits for every one)."""
        return 0

    # -- what a loop adds ---------------------------------------------------

    def send_initial_reference(self) -> None:
        """The reference in force before the run, sent before each START."""

    def send_status(self, k: int, final: bool = False) -> None:
        """The plant's status frame, if the loop has one."""

    def file_telemetry(self, telemetry: dict[str, float]) -> None:
        """A telemetry frame, filed in the trace under the tick it echoes."""

    # -- frames out ---------------------------------------------------------

    def send(self, msg: can.Message) -> float:
        """Send and log a frame; returns its send time (perf_counter, taken before the send).

        Loop latencies are measured on this process's own clock, never against
        an interface's timestamps (a device clock may drift from ours); the
        frame log gets the wall clock.
        """
        msg.timestamp = time.time()
        sent_s = time.perf_counter()  # before: an answer can arrive before send() returns
        try:
            self.bus.send(msg)
        except can.CanError as err:
            raise BusError(f"cannot send {self.codec.describe(msg)}: {err}") from err
        self.frame_log.sent(msg)
        self.timing.count_frame(msg.dlc)
        try:
            self.pump()
        except (can.CanError, ValueError) as err:
            raise ControllerError(f"the inline controller failed: {err!r}") from err
        return sent_s

    def send_bench_control(self, command: int) -> int:
        sequence = self._sequence
        self.send(self.codec.bench_control.encode(
            {"BenchCommand": command, "ControlPeriod": self.scenario.control_period_us, "Sequence": sequence}))
        self._sequence = (self._sequence + 1) & 0xFF
        return sequence

    def stop(self) -> None:
        """STOP to the controller and a final status; best effort (the run may be failing)."""
        try:
            self.send_bench_control(self._stop)
            self.send_status(max(self.tick, 0), final=True)
        except (BusError, ControllerError):
            pass

    # -- frames in ----------------------------------------------------------

    def receive(self, timeout_s: float) -> tuple[float, dict[str, float]] | None:
        """The next answer frame (when it was received, perf_counter, and its signals), or None after ``timeout_s``.

        Telemetry met on the way is filed in the trace.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                msg = self.bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            except can.CanError as err:
                raise BusError(f"cannot receive: {err}") from err
            if msg is None:
                return None
            received_s = time.perf_counter()
            self.frame_log.received(msg)
            self.timing.count_frame(msg.dlc)
            self._recent.append(msg)
            if msg.arbitration_id == self._command_id:
                return received_s, self._decode(self._answer, msg)
            if msg.arbitration_id == self._telemetry_id:
                self.file_telemetry(self._decode(self._telemetry, msg))

    def _decode(self, frame, msg: can.Message) -> dict[str, float]:
        try:
            return frame.decode(msg)
        except FrameError as err:
            raise ControllerError(f"malformed frame from the controller: {err}") from err

    def check_running(self, tick: int, command: dict[str, float]) -> None:
        if command["ControllerState"] != self.controller_running:
            raise ControllerError(f"the controller answered tick {tick} in state "
                                  f"{int(command['ControllerState'])} instead of RUNNING")

    def record_latency(self, tick: int, received_s: float) -> None:
        self.timing.latency_s[tick] = received_s - self.feedback_sent_s[tick]

    def tick_of(self, counter: float) -> int:
        """The newest tick whose 8-bit counter is ``counter`` (-1 if before the run)."""
        return self.tick - ((self.tick - int(counter)) & 0xFF)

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
                if command["CounterEcho"] != sequence:
                    continue
                if command["ControllerState"] != self.controller_running:
                    raise ControllerError(
                        f"the controller answered START in state {int(command['ControllerState'])} instead of "
                        f"RUNNING: does it run the scenario's {self.scenario.control_period_us} us control period?")
                self.timing.frames = self.timing.bits = 0  # bus load counts the run, not the handshake
                self.on_start()
                return
            self.liveness()
        raise LockstepTimeout(f"no controller acknowledged BenchControl START within {timeout_s:g} s{self.seen()}")

    def seen(self) -> str:
        if not self._recent:
            return "; no frame from the controller was seen"
        return "; last frames seen: " + "; ".join(self.codec.describe(m) for m in self._recent)


class PlantSide(LoopSide):
    """The speed loop's plant: the PMSM drive of Espina et al. behind ``Feedback`` and ``Command``."""

    answer, telemetry, feedback_name = "command", "telemetry", "Feedback"
    idle_command = 0.0

    def __init__(self, scenario: Scenario, bus: can.BusABC, codec: BenchCodec, frame_log: FrameLog, trace: Trace,
                 liveness: Callable[[], None] = lambda: None, on_start: Callable[[], None] = lambda: None,
                 pump: Callable[[], None] = lambda: None) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, liveness=liveness, on_start=on_start, pump=pump)
        self.plant = PmsmDrive(scenario.plant)
        self.plant.reset(scenario.initial_speed_rad_s)
        self.reference = scenario.reference.at_ticks(self.period_s, self.ticks)
        self.load = scenario.load.at_ticks(self.period_s, self.ticks)
        self._reference_sequence = 0
        self._status: tuple | None = None
        value = codec.choice
        self._mode_running = value("PlantStatus", "PlantMode", "RUNNING")
        self._mode_stopped = value("PlantStatus", "PlantMode", "STOPPED")
        self._mode_fault = value("PlantStatus", "PlantMode", "FAULT")
        self._fault_values = {name: value("PlantStatus", "PlantFault", name)
                              for name in ("NONE", "CONTROLLER_TIMEOUT", "OVERSPEED")}
        self._reference_every = max(1, round(codec.cycle_time_s("SpeedReference") / self.period_s))
        self._status_every = max(1, round(codec.cycle_time_s("PlantStatus") / self.period_s))
        self.trace.columns["voltage_limit_v"][:] = self.plant.voltage_limit_v
        self._command_column = self.trace.columns["torque_command_nm"]


    def command_value(self, command: dict[str, float]) -> float:
        return command["TorqueRef"]

    def record_command(self, k: int, torque_nm: float) -> None:
        self._command_column[k] = torque_nm

    def send_initial_reference(self) -> None:
        """The scenario's value *before* its first step, so a step at t = 0 still goes through the
        controller's pre-filter."""
        self.send_reference(self.scenario.reference.initial)

    def file_telemetry(self, telemetry: dict[str, float]) -> None:
        tick = self.tick_of(telemetry["CounterEcho"])
        if tick >= 0:
            self.trace.file_telemetry(tick, telemetry["Integrator"], telemetry["UnsaturatedOutput"],
                                      telemetry["Saturated"])

    def send_reference(self, speed_ref_rad_s: float) -> None:
        self.send(self.codec.speed_reference.encode({"SpeedRef": speed_ref_rad_s,
                                                     "Sequence": self._reference_sequence}))
        self._reference_sequence = (self._reference_sequence + 1) & 0xFF

    def send_feedback(self, k: int) -> None:
        """Feedback k (the state at tick k); a changed reference goes before it, a periodic resend after."""
        changed = k == 0 or self.reference[k] != self.reference[k - 1]
        if changed:
            self.send_reference(self.reference[k])
        plant = self.plant
        msg = self.codec.feedback.encode({"Speed": plant.speed_rad_s, "Iq": plant.iq_a, "Id": plant.id_a,
                                          "Counter": k & 0xFF})
        self.tick = k
        self.feedback_sent_s[k] = self.send(msg)
        if not changed and k % self._reference_every == 0:
            self.send_reference(self.reference[k])

    def send_status(self, k: int, final: bool = False) -> None:
        """PlantStatus on change, every DBC cycle, and once at the end."""
        plant = self.plant
        mode = self._mode_fault if self.fault else (self._mode_stopped if final else self._mode_running)
        status = (mode, plant.torque_limited, plant.voltage_limited_s > 0)
        if status == self._status and k % self._status_every and not final:
            return
        self._status = status
        self.send(self.codec.plant_status.encode({
            "PlantMode": mode, "PlantFault": self._fault_values[self.fault.code if self.fault else "NONE"],
            "TorqueLimited": int(status[1]), "VoltageLimited": int(status[2]),
            "TorqueLimit": self.scenario.plant.limits.torque_limit_nm, "Counter": k & 0xFF,
        }))

    # -- the plant ----------------------------------------------------------

    def record_tick(self, k: int) -> None:
        """The state at tick k (before the period that starts there)."""
        columns = self.trace.columns
        plant = self.plant
        columns["t_s"][k] = k * self.period_s
        columns["speed_ref_rad_s"][k] = self.reference[k]
        columns["speed_rad_s"][k] = plant.speed_rad_s
        columns["iq_a"][k] = plant.iq_a
        columns["id_a"][k] = plant.id_a
        columns["vd_v"][k] = plant.vd_v
        columns["vq_v"][k] = plant.vq_v
        columns["torque_nm"][k] = plant.torque_nm
        self.trace.length = k + 1

    def advance(self, k: int, torque_nm: float) -> None:
        """Apply ``torque_nm`` over the period [k, k+1) (zero once faulted) and record it."""
        plant = self.plant
        limit = self.scenario.plant.limits.overspeed_rad_s
        if self.fault is None and abs(plant.speed_rad_s) > limit:
            self.trip("OVERSPEED", k, f"overspeed: {plant.speed_rad_s:.1f} rad/s beyond {limit:g} rad/s")
        if self.fault is not None:
            torque_nm = 0.0
        plant.step(torque_nm, self.load[k], self.period_s)
        columns = self.trace.columns
        columns["torque_applied_nm"][k] = torque_nm
        columns["iq_ref_a"][k] = plant.iq_ref_a
        columns["load_torque_nm"][k] = self.load[k]
        columns["torque_limited"][k] = plant.torque_limited
        columns["voltage_limited_s"][k] = plant.voltage_limited_s
        self.send_status(k)

    def trip(self, code: str, k: int, message: str) -> None:
        t_s = k * self.period_s
        self.fault = Fault(code, k, t_s, f"{message} at t = {t_s:.4f} s (tick {k}); zero torque from then on")
