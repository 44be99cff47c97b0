"""The full-FOC loop's plant side: the converter and the motor (``plant/pmsm_motor.py``) behind ``FocFeedback``
and ``VoltageCommand``.

Each tick it sends ``FocFeedback`` (speed, iq, id, the counter), a changed ``FocReference`` before it and the
reference again every DBC cycle after it, and ``PlantStatus`` on change and every cycle; it applies the
``VoltageCommand``'s dq voltage through the converter's limit over the period. The plant trips on overspeed
and over-current (zero volts from then on); a state that is not finite trips too and ends the run. A voltage
command that is not finite is a bad command (``[scenario] bad_command``); one beyond the converter's limit is
what the converter scales down, not a bad command.

Plant faults: ``load_step`` adds to the load profile's torque and ``dc_bus_dip`` sets the converter's supply
factor over their windows (:mod:`harness.faults.plant`).
"""

from __future__ import annotations

import math
from typing import Any

import can

from harness.faults.plant import PlantFaultSchedule
from harness.kinds.foc.layout import FRAMES
from harness.loop.side import LoopSide
from plant.pmsm_motor import PmsmMotor


class FocPlantSide(LoopSide):
    roles = FRAMES
    idle_command = (0.0, 0.0)
    idle_description = "zero volts"

    def __init__(self, scenario, bus: can.BusABC, codec, frame_log, trace, **hooks: Any) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, **hooks)
        self.plant = PmsmMotor(scenario.plant, locked_rotor=scenario.locked_rotor)
        self.plant.reset(scenario.initial_speed_rad_s)
        self._current_mode = scenario.mode == "current"
        self._reference = scenario.reference.cursor(self.period_s)
        self._load = scenario.load.cursor(self.period_s)
        self._plant_faults = PlantFaultSchedule.of(scenario, self.fault_record, "pmsm_motor")
        self._fault_load_nm = 0.0
        self.reference_value = self._reference.value
        self._reference_sequence = 0
        self._status: tuple | None = None
        self._feedback = codec.frame("FocFeedback")
        self._foc_reference = codec.frame("FocReference")
        self._mode_value = self._foc_reference.choice("LoopMode", "CURRENT" if self._current_mode else "SPEED")
        status = self._plant_status = codec.frame("PlantStatus")
        self._mode_running = status.choice("PlantMode", "RUNNING")
        self._mode_stopped = status.choice("PlantMode", "STOPPED")
        self._mode_fault = status.choice("PlantMode", "FAULT")
        self._fault_values = {name: status.choice("PlantFault", name)
                              for name in ("NONE", "CONTROLLER_TIMEOUT", "OVERSPEED", "OVERCURRENT", "BAD_COMMAND",
                                           "BAD_FRAMES", "CONTROLLER_FAULT")}
        self._reference_every = max(1, round(codec.cycle_time_s("FocReference") / self.period_s))
        self._status_every = max(1, round(codec.cycle_time_s("PlantStatus") / self.period_s))
        self._kt = scenario.plant.motor.torque_constant_nm_per_a
        columns = trace.columns
        self._rows = trace.capacity  # tick k is row k % rows of the trace's ring
        self._command_columns = (columns["vd_command_v"], columns["vq_command_v"])
        self._telemetry_columns = tuple(columns[name] for name in (
            "iq_ref_a", "torque_command_nm", "integrator_nm", "id_integrator_v", "iq_integrator_v", "saturated",
            "torque_limited", "voltage_saturated"))

    def command_value(self, answer: dict[str, float]) -> tuple[float, float]:
        return answer["Vd"], answer["Vq"]

    def record_command(self, k: int, command: tuple[float, float]) -> None:
        row = k % self._rows
        self._command_columns[0][row], self._command_columns[1][row] = command

    def send_initial_reference(self) -> None:
        """The scenario's value *before* its first step, so a step at t = 0 still goes through the
        controller's pre-filter."""
        self.send_reference(self.scenario.reference.initial)

    def file_telemetry(self, telemetry: dict[str, float]) -> None:
        tick = self.tick_of(telemetry["CounterEcho"])
        if tick >= 0:
            row = tick % self._rows
            iq_ref, torque, integrator, xd, xq, saturated, torque_limited, voltage = self._telemetry_columns
            iq_ref[row] = telemetry["IqRef"]
            torque[row] = telemetry["IqRef"] * self._kt
            integrator[row] = telemetry["SpeedIntegrator"]
            xd[row] = telemetry["IdIntegrator"]
            xq[row] = telemetry["IqIntegrator"]
            saturated[row] = torque_limited[row] = telemetry["TorqueSaturated"]
            voltage[row] = telemetry["VoltageSaturated"]

    def send_reference(self, value: float) -> None:
        if self._current_mode:
            values = {"SpeedRef": 0.0, "IqRef": value, "IdRef": 0.0}
        else:
            values = {"SpeedRef": value, "IqRef": 0.0, "IdRef": 0.0}
        self.send(self._foc_reference.encode({**values, "LoopMode": self._mode_value,
                                              "Sequence": self._reference_sequence}))
        self._reference_sequence = (self._reference_sequence + 1) & 0xFF

    def feedback_frame(self, counter: int) -> can.Message:
        plant = self.plant
        return self._feedback.encode({"Speed": plant.speed_rad_s, "Iq": plant.iq_a, "Id": plant.id_a,
                                      "Counter": counter})

    def advance_reference(self, k: int) -> bool:
        previous = self.reference_value
        self.reference_value = self._reference.at(k)
        return k == 0 or self.reference_value != previous

    def send_feedback(self, k: int) -> None:
        """Feedback k (the state at tick k); a changed reference goes before it, a periodic resend after."""
        changed = self.advance_reference(k)
        if changed:
            self.send_reference(self.reference_value)
        self.send_tick(k, self.feedback_of(k))
        if not changed and k % self._reference_every == 0:
            self.send_reference(self.reference_value)

    def send_status(self, k: int, final: bool = False) -> None:
        """PlantStatus on change, every DBC cycle, and once at the end. The torque limit is the controller's
        in this loop: TorqueLimited stays 0; VoltageLimited is the converter's."""
        plant = self.plant
        mode = self._mode_fault if self.fault else (self._mode_stopped if final else self._mode_running)
        status = (mode, plant.voltage_limited)
        if status == self._status and k % self._status_every and not final:
            return
        self._status = status
        self.send(self._plant_status.encode({
            "PlantMode": mode, "PlantFault": self._fault_values[self.fault.code if self.fault else "NONE"],
            "TorqueLimited": 0, "VoltageLimited": int(plant.voltage_limited),
            "TorqueLimit": self.scenario.plant.limits.torque_limit_nm, "Counter": k & 0xFF,
        }))

    # -- the plant ------------------------------------------------------------

    def record_tick(self, k: int) -> None:
        """The state at tick k (before the period that starts there)."""
        columns = self.trace.columns
        plant = self.plant
        row = k % self._rows
        columns["t_s"][row] = k * self.period_s
        if self._current_mode:
            columns["speed_ref_rad_s"][row] = math.nan
            columns["id_ref_a"][row] = 0.0
        else:
            columns["speed_ref_rad_s"][row] = self.reference_value
            columns["id_ref_a"][row] = 0.0
        columns["speed_rad_s"][row] = plant.speed_rad_s
        columns["iq_a"][row] = plant.iq_a
        columns["id_a"][row] = plant.id_a
        columns["voltage_limit_v"][row] = plant.voltage_limit_v
        columns["torque_nm"][row] = plant.torque_nm
        self.trace.length = k + 1

    def check_plant(self, k: int) -> None:
        limits, plant = self.scenario.plant.limits, self.plant
        speed, current = plant.speed_rad_s, math.hypot(plant.iq_a, plant.id_a)
        if not (math.isfinite(speed) and math.isfinite(current)):
            self.diverged("OVERSPEED" if not math.isfinite(speed) else "OVERCURRENT", k,
                          f"speed {speed} rad/s, |i_dq| {current} A")
        if self.fault is None:
            if abs(speed) > limits.overspeed_rad_s:
                self.trip("OVERSPEED", k, f"overspeed: {speed:.1f} rad/s beyond {limits.overspeed_rad_s:g} rad/s")
            elif current > limits.overcurrent_a:
                self.trip("OVERCURRENT", k, f"over-current: |i_dq| {current:.2f} A beyond {limits.overcurrent_a:g} A")

    def command_in_range(self, command: tuple[float, float]) -> bool:
        return math.isfinite(command[0]) and math.isfinite(command[1])

    def advance(self, k: int, command: tuple[float, float]) -> None:
        """Apply the dq voltage ``command`` over the period [k, k+1) through the converter and record it."""
        plant = self.plant
        load_nm = self._load.at(k)
        if self._plant_faults is not None:
            change = self._plant_faults.at(k)
            if change is not None:
                plant.set_supply_factor(change.supply_factor)
                self._fault_load_nm = change.load_nm
            load_nm += self._fault_load_nm
        plant.step(command[0], command[1], load_nm, self.period_s)
        columns = self.trace.columns
        row = k % self._rows
        columns["vd_v"][row] = plant.vd_v
        columns["vq_v"][row] = plant.vq_v
        columns["load_torque_nm"][row] = load_nm
        columns["voltage_limited"][row] = plant.voltage_limited
        columns["voltage_limited_s"][row] = self.period_s if plant.voltage_limited else 0.0
        self.send_status(k)
