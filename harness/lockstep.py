"""The plant side of the bench in lockstep timing (../shared/design.md).

Each control tick k the plant sends ``Feedback`` k and waits for the
``Command`` that echoes its counter; only then does it advance one control
period. The command answering tick k is applied from tick k + d, d =
``command_delay_periods`` (1 by default: what a real drive sees when the
controller answers within the period and the drive applies the newest command
at its next tick). Runs are deterministic and as fast as the bus allows.

Before the first tick the bench sends the initial ``SpeedReference`` and a
``BenchControl`` START carrying the control period, both repeated until the
controller acknowledges START (see ``harness.controller_node``): a controller
process may still be starting when the run begins.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import can

from harness.codec import BenchCodec
from harness.errors import ControllerError, LockstepTimeout
from harness.recorder import FrameLog, Trace
from harness.scenario import Scenario
from plant.pmsm_drive import PmsmDrive

CONTROLLER_IDLE, CONTROLLER_RUNNING, CONTROLLER_FAULT = 0, 1, 2
START, STOP = 2, 3
PLANT_IDLE, PLANT_RUNNING, PLANT_STOPPED, PLANT_FAULT = 0, 1, 2, 3
FAULT_NONE, FAULT_OVERSPEED = 0, 2
POLL_S = 0.25           # a blocked wait looks at the controller's liveness this often
STATUS_PERIOD_S = 0.01  # PlantStatus cycle (DBC GenMsgCycleTime)


class LockstepRunner:
    """Run one scenario against whatever controller answers on ``bus``.

    ``liveness`` is called while a wait is blocked; it raises if the
    controller is known to be dead (a child process that exited).
    ``on_start`` is called once the controller has acknowledged START.
    """

    def __init__(self, scenario: Scenario, bus: can.BusABC, codec: BenchCodec, frame_log: FrameLog,
                 trace: Trace, liveness: Callable[[], None] = lambda: None,
                 on_start: Callable[[], None] = lambda: None) -> None:
        self.scenario = scenario
        self.bus = bus
        self.codec = codec
        self.frame_log = frame_log
        self.trace = trace
        self.liveness = liveness
        self.on_start = on_start
        self.fault: str | None = None
        self._recent: deque[can.Message] = deque(maxlen=6)
        self._sequence = 0
        self._reference_sequence = 0
        self._tick = 0

    @staticmethod
    def frame_ids(codec: BenchCodec) -> list[int]:
        return [codec.command.frame_id, codec.telemetry.frame_id]

    def run(self) -> None:
        sc = self.scenario
        period_s = sc.control_period_s
        ticks = sc.periods + 1
        reference = sc.reference.at_ticks(period_s, ticks)
        load = sc.load.at_ticks(period_s, ticks)
        plant = PmsmDrive(sc.plant)
        plant.reset(sc.initial_speed_rad_s)
        columns = self.trace.columns
        columns["voltage_limit_v"][:] = plant.voltage_limit_v
        reference_every = max(1, round(sc.reference_send_period_s / period_s))
        status_every = max(1, round(STATUS_PERIOD_S / period_s))
        overspeed_rad_s = sc.plant.limits.overspeed_rad_s
        pending = deque([0.0] * sc.command_delay_periods)
        status = None

        self._handshake(reference[0])
        self.on_start()
        encode_feedback = self.codec.feedback.encode
        for k in range(ticks):
            self._tick = k
            counter = k & 0xFF
            if k and (reference[k] != reference[k - 1] or k % reference_every == 0):
                self._send_reference(reference[k])
            self._send(encode_feedback({"Speed": plant.speed_rad_s, "Iq": plant.iq_a, "Id": plant.id_a,
                                        "Counter": counter}))
            command_nm = self._await_command(counter)

            columns["t_s"][k] = k * period_s
            columns["speed_ref_rad_s"][k] = reference[k]
            columns["speed_rad_s"][k] = plant.speed_rad_s
            columns["iq_a"][k] = plant.iq_a
            columns["id_a"][k] = plant.id_a
            columns["vd_v"][k] = plant.vd_v
            columns["vq_v"][k] = plant.vq_v
            columns["torque_nm"][k] = plant.torque_nm
            self.trace.length = k + 1
            if k == ticks - 1:
                break

            pending.append(command_nm)
            applied_nm = pending.popleft()
            if self.fault is None and abs(plant.speed_rad_s) > overspeed_rad_s:
                self.fault = (f"overspeed: {plant.speed_rad_s:.1f} rad/s beyond {overspeed_rad_s:g} rad/s "
                              f"at t = {k * period_s:.4f} s; zero torque from then on")
            if self.fault is not None:
                applied_nm = 0.0
            plant.step(applied_nm, load[k], period_s)
            columns["torque_ref_nm"][k] = applied_nm
            columns["iq_ref_a"][k] = plant.iq_ref_a
            columns["load_torque_nm"][k] = load[k]
            columns["torque_limited"][k] = plant.torque_limited
            columns["voltage_limited"][k] = plant.voltage_limited_s > 0

            new_status = (PLANT_FAULT if self.fault else PLANT_RUNNING, plant.torque_limited,
                          plant.voltage_limited_s > 0)
            if new_status != status or k % status_every == 0:
                status = new_status
                self._send_status(plant, counter, *new_status)

        self._drain_telemetry()
        self._send_bench_control(STOP)
        self._send_status(plant, self._tick & 0xFF, PLANT_FAULT if self.fault else PLANT_STOPPED,
                          plant.torque_limited, plant.voltage_limited)

    # -- frames out ---------------------------------------------------------

    def _send(self, msg: can.Message) -> None:
        self.bus.send(msg)
        self.frame_log.sent(msg)

    def _send_reference(self, speed_ref_rad_s: float) -> None:
        self._send(self.codec.speed_reference.encode(
            {"SpeedRef": speed_ref_rad_s, "Sequence": self._reference_sequence}))
        self._reference_sequence = (self._reference_sequence + 1) & 0xFF

    def _send_bench_control(self, command: int) -> int:
        sequence = self._sequence
        self._send(self.codec.bench_control.encode(
            {"BenchCommand": command, "ControlPeriod": self.scenario.control_period_us, "Sequence": sequence}))
        self._sequence = (self._sequence + 1) & 0xFF
        return sequence

    def _send_status(self, plant: PmsmDrive, counter: int, mode: int, torque_limited: bool,
                     voltage_limited: bool) -> None:
        self._send(self.codec.plant_status.encode({
            "PlantMode": mode, "PlantFault": FAULT_OVERSPEED if self.fault else FAULT_NONE,
            "TorqueLimited": int(torque_limited), "VoltageLimited": int(voltage_limited),
            "TorqueLimit": self.scenario.plant.limits.torque_limit_nm, "Counter": counter,
        }))

    # -- frames in ----------------------------------------------------------

    def _handshake(self, initial_reference_rad_s: float) -> None:
        """Reference and START, repeated every POLL_S, until the controller acknowledges START running.

        The reference goes first each time so that the controller's pre-filter
        starts from it even if the controller was still starting a moment ago.
        """
        timeout_s = self.scenario.startup_timeout_s
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._send_reference(initial_reference_rad_s)
            sequence = self._send_bench_control(START)
            ack = self._receive_command(lambda c: c["CounterEcho"] == sequence, POLL_S,
                                        min(deadline, time.monotonic() + POLL_S))
            if ack is None:
                continue
            if ack["ControllerState"] != CONTROLLER_RUNNING:
                raise ControllerError(
                    f"the controller answered START in state {int(ack['ControllerState'])} instead of RUNNING: "
                    f"does it run the scenario's {self.scenario.control_period_us} us control period?")
            return
        raise LockstepTimeout(f"no controller acknowledged BenchControl START within {timeout_s:g} s{self._seen()}")

    def _await_command(self, counter: int) -> float:
        timeout_s = self.scenario.answer_timeout_s
        command = self._receive_command(lambda c: c["CounterEcho"] == counter, timeout_s,
                                        time.monotonic() + timeout_s)
        if command is None:
            raise LockstepTimeout(
                f"no Command answering Feedback counter {counter} (tick {self._tick}, "
                f"t = {self._tick * self.scenario.control_period_s * 1e3:.1f} ms) within {timeout_s:g} s{self._seen()}")
        if command["ControllerState"] != CONTROLLER_RUNNING:
            raise ControllerError(f"the controller answered tick {self._tick} in state "
                                  f"{int(command['ControllerState'])} instead of RUNNING")
        return command["TorqueRef"]

    def _receive_command(self, wanted: Callable[[dict], bool], slice_s: float,
                         deadline: float) -> dict[str, float] | None:
        """Receive until a Command satisfying ``wanted`` (returned) or ``deadline`` (None).

        Telemetry met on the way is filed in the trace.
        """
        command_id = self.codec.command.frame_id
        telemetry_id = self.codec.telemetry.frame_id
        while True:
            msg = self.bus.recv(timeout=slice_s)
            if msg is None:
                self.liveness()
                if time.monotonic() >= deadline:
                    return None
                continue
            self.frame_log.received(msg)
            self._recent.append(msg)
            if msg.arbitration_id == command_id:
                command = self.codec.command.decode(msg)
                if wanted(command):
                    return command
            elif msg.arbitration_id == telemetry_id:
                self._file_telemetry(self.codec.telemetry.decode(msg))
            if time.monotonic() >= deadline:
                return None

    def _file_telemetry(self, telemetry: dict[str, float]) -> None:
        tick = self._tick - ((self._tick - int(telemetry["CounterEcho"])) & 0xFF)
        if tick >= 0:
            self.trace.file_telemetry(tick, telemetry["Integrator"], telemetry["UnsaturatedOutput"],
                                      telemetry["Saturated"])

    def _drain_telemetry(self) -> None:
        """Wait for the last tick's telemetry if the controller sends telemetry at all."""
        if not self.trace.telemetry_seen:
            return
        last = self._tick
        deadline = time.monotonic() + self.scenario.answer_timeout_s
        column = self.trace.columns["saturated"]
        while column[last] != column[last] and time.monotonic() < deadline:  # NaN until filed
            msg = self.bus.recv(timeout=POLL_S)
            if msg is None:
                continue
            self.frame_log.received(msg)
            if msg.arbitration_id == self.codec.telemetry.frame_id:
                self._file_telemetry(self.codec.telemetry.decode(msg))

    def _seen(self) -> str:
        if not self._recent:
            return "; no frame from the controller was seen"
        return "; last frames seen: " + "; ".join(self.codec.describe(m) for m in self._recent)
