"""The full-FOC loop's plant side: the converter and the motor (``plant/pmsm_motor.py``) behind ``FocFeedback``
and ``VoltageCommand``.

Each tick it sends ``FocFeedback`` (speed, iq, id, the counter), a changed ``FocReference`` before it and the
reference again every DBC cycle after it, and ``PlantStatus`` on change and every cycle (all of which a motor
plant side does, :mod:`harness.kinds.speed_loop.motor_side`); it applies the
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

from harness.kinds.foc.layout import FRAMES
from harness.kinds.speed_loop.motor_side import MotorPlantSide
from plant.pmsm_motor import PmsmMotor


class FocPlantSide(MotorPlantSide):
    roles = FRAMES
    idle_command = (0.0, 0.0)
    idle_description = "zero volts"
    plant_name = "pmsm_motor"

    def __init__(self, scenario, bus: can.BusABC, codec, frame_log, trace, **hooks: Any) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, **hooks)
        self.plant = PmsmMotor(scenario.plant, locked_rotor=scenario.locked_rotor)
        self.plant.reset(scenario.initial_speed_rad_s)
        self._current_mode = scenario.mode == "current"
        self._foc_reference = codec.frame("FocReference")
        self._mode_value = self._foc_reference.choice("LoopMode", "CURRENT" if self._current_mode else "SPEED")
        self._kt = scenario.plant.motor.torque_constant_nm_per_a
        columns = trace.columns
        self._command_columns = (columns["vd_command_v"], columns["vq_command_v"])
        self._telemetry_columns = tuple(columns[name] for name in (
            "iq_ref_a", "torque_command_nm", "integrator_nm", "id_integrator_v", "iq_integrator_v", "saturated",
            "torque_limited", "voltage_saturated"))

    def command_value(self, answer: dict[str, float]) -> tuple[float, float]:
        return answer["Vd"], answer["Vq"]

    def record_command(self, k: int, command: tuple[float, float]) -> None:
        row = k % self._rows
        self._command_columns[0][row], self._command_columns[1][row] = command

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

    def limit_flags(self) -> tuple[bool, bool]:
        """The torque limit is the controller's in this loop: TorqueLimited stays 0; VoltageLimited is the
        converter's."""
        return False, self.plant.voltage_limited

    # -- the plant ------------------------------------------------------------

    def record_columns(self, row: int) -> None:
        columns = self.trace.columns
        columns["speed_ref_rad_s"][row] = math.nan if self._current_mode else self.reference_value
        columns["id_ref_a"][row] = 0.0

    def command_in_range(self, command: tuple[float, float]) -> bool:
        return math.isfinite(command[0]) and math.isfinite(command[1])

    def advance(self, k: int, command: tuple[float, float]) -> None:
        """Apply the dq voltage ``command`` over the period [k, k+1) through the converter and record it."""
        plant = self.plant
        load_nm = self.load_nm(k)
        plant.step(command[0], command[1], load_nm, self.period_s)
        columns = self.trace.columns
        row = k % self._rows
        columns["vd_v"][row] = plant.vd_v
        columns["vq_v"][row] = plant.vq_v
        columns["load_torque_nm"][row] = load_nm
        columns["voltage_limited"][row] = plant.voltage_limited
        columns["voltage_limited_s"][row] = self.period_s if plant.voltage_limited else 0.0
        self.send_status(k)

    def apply_fault_factors(self, change) -> None:
        self.plant.set_supply_factor(change.supply_factor)
