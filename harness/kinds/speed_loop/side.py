"""The speed loop's plant side: the PMSM drive of Espina et al. behind ``Feedback`` and ``Command``.

Each tick it sends ``Feedback`` (speed, iq, id, the counter), a changed
``SpeedReference`` before it and the reference again every DBC cycle after
it, and ``PlantStatus`` on change and every cycle; it applies the ``Command``'s
torque reference through the drive's own current loops (``plant/pmsm_drive.py``).
The drive trips on overspeed and over-current (zero torque from then on);
a state that is not finite trips too and ends the run. A torque command
beyond the drive's torque limit is a bad command (``[scenario] bad_command``).

The scenario's plant faults (:mod:`harness.faults.plant`) act on the drive over
their windows: ``load_step`` adds to the load profile's torque (the trace's
``load_torque_nm`` is the total), ``inertia_step`` and ``dc_bus_dip`` set the
drive's inertia and supply factors (:meth:`PmsmDrive.set_factors`).
"""

from __future__ import annotations

import math
from typing import Any

import can

from harness.faults.plant import PlantFaultSchedule
from harness.kinds.speed_loop.layout import FRAMES
from harness.loop.side import LoopSide
from plant.pmsm_drive import PmsmDrive


class SpeedPlantSide(LoopSide):
    roles = FRAMES
    idle_command = 0.0
    idle_description = "zero torque"

    def __init__(self, scenario, bus: can.BusABC, codec, frame_log, trace, **hooks: Any) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, **hooks)
        self.plant = PmsmDrive(scenario.plant)
        self.plant.reset(scenario.initial_speed_rad_s)
        # Tick by tick in O(1) memory, as Python floats (the plant's per-tick arithmetic is 2-3x slower on
        # numpy scalars).
        self._reference = scenario.reference.cursor(self.period_s)
        self._load = scenario.load.cursor(self.period_s)
        self._plant_faults = PlantFaultSchedule.of(scenario, self.fault_record, "pmsm_drive")
        self._fault_load_nm = 0.0
        self.speed_ref_rad_s = self._reference.value
        self._reference_sequence = 0
        self._status: tuple | None = None
        self._feedback = codec.frame("Feedback")
        self._speed_reference = codec.frame("SpeedReference")
        status = self._plant_status = codec.frame("PlantStatus")
        self._mode_running = status.choice("PlantMode", "RUNNING")
        self._mode_stopped = status.choice("PlantMode", "STOPPED")
        self._mode_fault = status.choice("PlantMode", "FAULT")
        self._fault_values = {name: status.choice("PlantFault", name)
                              for name in ("NONE", "CONTROLLER_TIMEOUT", "OVERSPEED", "OVERCURRENT", "BAD_COMMAND",
                                           "BAD_FRAMES", "CONTROLLER_FAULT")}
        # the drive's torque limit, to the TorqueRef's half LSB (a controller at its limit sends the limit)
        torque_ref = codec.frame("Command").message.get_signal_by_name("TorqueRef")
        self._command_limit_nm = scenario.plant.limits.torque_limit_nm + torque_ref.scale / 2
        self._reference_every = max(1, round(codec.cycle_time_s("SpeedReference") / self.period_s))
        self._status_every = max(1, round(codec.cycle_time_s("PlantStatus") / self.period_s))
        columns = trace.columns
        self._rows = trace.capacity  # tick k is row k % rows of the trace's ring
        self._command_column = columns["torque_command_nm"]
        self._telemetry_columns = (columns["integrator_nm"], columns["unsaturated_output_nm"], columns["saturated"])

    def command_value(self, answer: dict[str, float]) -> float:
        return answer["TorqueRef"]

    def record_command(self, k: int, torque_nm: float) -> None:
        self._command_column[k % self._rows] = torque_nm

    def send_initial_reference(self) -> None:
        """The scenario's value *before* its first step, so a step at t = 0 still goes through the
        controller's pre-filter."""
        self.send_reference(self.scenario.reference.initial)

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

    def feedback_frame(self, counter: int) -> can.Message:
        plant = self.plant
        return self._feedback.encode({"Speed": plant.speed_rad_s, "Iq": plant.iq_a, "Id": plant.id_a,
                                      "Counter": counter})

    def advance_reference(self, k: int) -> bool:
        previous = self.speed_ref_rad_s
        self.speed_ref_rad_s = self._reference.at(k)
        return k == 0 or self.speed_ref_rad_s != previous

    def ecu_command(self, source: str, torque_nm: float) -> float:
        return torque_nm

    def send_feedback(self, k: int) -> None:
        """Feedback k (the state at tick k); a changed reference goes before it, a periodic resend after."""
        changed = self.advance_reference(k)
        if changed:
            self.send_reference(self.speed_ref_rad_s)
        self.send_tick(k, self.feedback_of(k))
        if not changed and k % self._reference_every == 0:
            self.send_reference(self.speed_ref_rad_s)

    def send_status(self, k: int, final: bool = False) -> None:
        """PlantStatus on change, every DBC cycle, and once at the end (not on an ECU's bus)."""
        if not self.bench_frames:
            return
        plant = self.plant
        mode = self._mode_fault if self.fault else (self._mode_stopped if final else self._mode_running)
        status = (mode, plant.torque_limited, plant.voltage_limited_s > 0)
        if status == self._status and k % self._status_every and not final:
            return
        self._status = status
        self.send(self._plant_status.encode({
            "PlantMode": mode, "PlantFault": self._fault_values[self.fault.code if self.fault else "NONE"],
            "TorqueLimited": int(status[1]), "VoltageLimited": int(status[2]),
            "TorqueLimit": self.scenario.plant.limits.torque_limit_nm, "Counter": k & 0xFF,
        }))

    # -- the plant ------------------------------------------------------------

    def record_tick(self, k: int) -> None:
        """The state at tick k (before the period that starts there)."""
        columns = self.trace.columns
        plant = self.plant
        row = k % self._rows
        columns["t_s"][row] = k * self.period_s
        columns["speed_ref_rad_s"][row] = self.speed_ref_rad_s
        columns["speed_rad_s"][row] = plant.speed_rad_s
        columns["iq_a"][row] = plant.iq_a
        columns["id_a"][row] = plant.id_a
        columns["vd_v"][row] = plant.vd_v
        columns["vq_v"][row] = plant.vq_v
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

    def command_in_range(self, torque_nm: float) -> bool:
        return abs(torque_nm) <= self._command_limit_nm

    def advance(self, k: int, torque_nm: float) -> None:
        """Apply ``torque_nm`` over the period [k, k+1) and record it."""
        plant = self.plant
        load_nm = self._load.at(k)
        if self._plant_faults is not None:
            load_nm += self._plant_fault_load_nm(k)
        plant.step(torque_nm, load_nm, self.period_s)
        columns = self.trace.columns
        row = k % self._rows
        columns["torque_applied_nm"][row] = torque_nm
        columns["iq_ref_a"][row] = plant.iq_ref_a
        columns["load_torque_nm"][row] = load_nm
        columns["torque_limited"][row] = plant.torque_limited
        columns["voltage_limited_s"][row] = plant.voltage_limited_s
        self.send_status(k)

    def _plant_fault_load_nm(self, k: int) -> float:
        """The plant faults over [k, k+1): the drive's factors set where they change; the load they add."""
        change = self._plant_faults.at(k)
        if change is not None:
            self.plant.set_factors(change.inertia_factor, change.supply_factor)
            self._fault_load_nm = change.load_nm
        return self._fault_load_nm
