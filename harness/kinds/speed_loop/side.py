"""The speed loop's plant side: the PMSM drive of Espina et al. behind ``Feedback`` and ``Command``.

Each tick it sends ``Feedback`` (speed, iq, id, the counter), a changed
``SpeedReference`` before it and the reference again every DBC cycle after
it, and ``PlantStatus`` on change and every cycle (all of which a motor plant
side does, :mod:`harness.kinds.speed_loop.motor_side`); it applies the
``Command``'s torque reference through the drive's own current loops
(``plant/pmsm_drive.py``). The drive trips on overspeed and over-current (zero
torque from then on); a state that is not finite trips too and ends the run. A
torque command beyond the drive's torque limit is a bad command
(``[scenario] bad_command``).

The scenario's plant faults (:mod:`harness.faults.plant`) act on the drive over
their windows: ``load_step`` adds to the load profile's torque (the trace's
``load_torque_nm`` is the total), ``inertia_step`` and ``dc_bus_dip`` set the
drive's inertia and supply factors (:meth:`PmsmDrive.set_factors`).
"""

from __future__ import annotations

from typing import Any

import can

from harness.kinds.speed_loop.layout import FRAMES
from harness.kinds.speed_loop.motor_side import MotorPlantSide
from plant.pmsm_drive import PmsmDrive


class SpeedPlantSide(MotorPlantSide):
    roles = FRAMES
    idle_command = 0.0
    idle_description = "zero torque"
    plant_name = "pmsm_drive"

    def __init__(self, scenario, bus: can.BusABC, codec, frame_log, trace, **hooks: Any) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, **hooks)
        self.plant = PmsmDrive(scenario.plant)
        self.plant.reset(scenario.initial_speed_rad_s)
        self._speed_reference = codec.frame("SpeedReference")
        # the drive's torque limit, to the TorqueRef's half LSB (a controller at its limit sends the limit)
        torque_ref = codec.frame("Command").message.get_signal_by_name("TorqueRef")
        self._command_limit_nm = scenario.plant.limits.torque_limit_nm + torque_ref.scale / 2
        columns = trace.columns
        self._command_column = columns["torque_command_nm"]
        self._telemetry_columns = (columns["integrator_nm"], columns["unsaturated_output_nm"], columns["saturated"])

    @property
    def speed_ref_rad_s(self) -> float:
        """The speed reference in force (an ECU's ``reference.speed``, :data:`layout.ECU_ROLES`)."""
        return self.reference_value

    def command_value(self, answer: dict[str, float]) -> float:
        return answer["TorqueRef"]

    def record_command(self, k: int, torque_nm: float) -> None:
        self._command_column[k % self._rows] = torque_nm

    def file_telemetry(self, telemetry: dict[str, float]) -> None:
        tick = self.tick_of(telemetry["CounterEcho"])
        if tick >= 0:
            row = tick % self._rows
            integrator, unsaturated, saturated = self._telemetry_columns
            integrator[row] = telemetry["Integrator"]
            unsaturated[row] = telemetry["UnsaturatedOutput"]
            saturated[row] = telemetry["Saturated"]

    def send_reference(self, speed_ref_rad_s: float) -> None:
        self.send(self._speed_reference.encode({"SpeedRef": speed_ref_rad_s, "Sequence": self._reference_sequence}))
        self._reference_sequence = (self._reference_sequence + 1) & 0xFF

    def ecu_command(self, source: str, torque_nm: float) -> float:
        return torque_nm

    def limit_flags(self) -> tuple[bool, bool]:
        plant = self.plant
        return plant.torque_limited, plant.voltage_limited_s > 0

    # -- the plant ------------------------------------------------------------

    def record_columns(self, row: int) -> None:
        columns = self.trace.columns
        plant = self.plant
        columns["speed_ref_rad_s"][row] = self.reference_value
        columns["vd_v"][row] = plant.vd_v
        columns["vq_v"][row] = plant.vq_v

    def command_in_range(self, torque_nm: float) -> bool:
        return abs(torque_nm) <= self._command_limit_nm

    def advance(self, k: int, torque_nm: float) -> None:
        """Apply ``torque_nm`` over the period [k, k+1) and record it."""
        plant = self.plant
        load_nm = self.load_nm(k)
        plant.step(torque_nm, load_nm, self.period_s)
        columns = self.trace.columns
        row = k % self._rows
        columns["torque_applied_nm"][row] = torque_nm
        columns["iq_ref_a"][row] = plant.iq_ref_a
        columns["load_torque_nm"][row] = load_nm
        columns["torque_limited"][row] = plant.torque_limited
        columns["voltage_limited_s"][row] = plant.voltage_limited_s
        self.send_status(k)

    def apply_fault_factors(self, change) -> None:
        self.plant.set_factors(change.inertia_factor, change.supply_factor)
