"""A motor plant side: what the speed loop's plant side and the full-FOC kind's share.

Both drive a PMSM (``plant/pmsm_drive.py`` or ``plant/pmsm_motor.py``) from a piecewise-constant reference
and a load profile, over the frames of their :class:`~harness.loop.roles.FrameRoles`:

* each tick the feedback frame (speed, iq, id, the counter), a changed reference before it and the reference
  again every DBC cycle of the reference frame after it (:meth:`MotorPlantSide.send_feedback`);
* ``PlantStatus`` on change, every DBC cycle and once at the end, not on an ECU's bus
  (:meth:`MotorPlantSide.send_status`; the limit flags are the kind's, :meth:`MotorPlantSide.limit_flags`);
* the state at each tick into the trace's shared columns (:meth:`MotorPlantSide.record_tick`; the kind adds
  its own, :meth:`MotorPlantSide.record_columns`);
* the plant's trips: overspeed and over-current, and a state that is not finite (:meth:`MotorPlantSide.check_plant`);
* the scenario's plant faults (:mod:`harness.faults.plant`): the load they add, the plant's factors set where
  they change (:meth:`MotorPlantSide.apply_fault_factors`, the kind's).

What differs (the plant, the reference frame's values, the command, the telemetry columns) stays in each kind.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import can

from harness.faults.plant import PlantFaultSchedule
from harness.loop.side import LoopSide

#: PlantStatus's PlantFault values this side sends (dbc/hil_bench.dbc).
PLANT_FAULTS = ("NONE", "CONTROLLER_TIMEOUT", "OVERSPEED", "OVERCURRENT", "BAD_COMMAND", "BAD_FRAMES",
                "CONTROLLER_FAULT")


class MotorPlantSide(LoopSide):
    """A loop side around a PMSM plant; a kind sets ``self.plant`` (reset to the scenario's initial speed) after
    this constructor, and adds its reference frame's values, its command and its columns."""

    #: the plant faults' target name (:meth:`harness.faults.plant.PlantFaultSchedule.of`)
    plant_name: ClassVar[str]

    def __init__(self, scenario, bus: can.BusABC, codec, frame_log, trace, **hooks: Any) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, **hooks)
        roles = self.roles
        # Tick by tick in O(1) memory, as Python floats (the plant's per-tick arithmetic is 2-3x slower on
        # numpy scalars).
        self._reference = scenario.reference.cursor(self.period_s)
        self._load = scenario.load.cursor(self.period_s)
        self._plant_faults = PlantFaultSchedule.of(scenario, self.fault_record, self.plant_name)
        self._fault_load_nm = 0.0
        #: the reference in force (the scenario's unit: rad/s, or A for a current reference)
        self.reference_value = self._reference.value
        self._reference_sequence = 0
        self._status: tuple | None = None
        self._feedback = codec.frame(roles.feedback)
        status = self._plant_status = codec.frame(roles.status)
        self._mode_running = status.choice("PlantMode", "RUNNING")
        self._mode_stopped = status.choice("PlantMode", "STOPPED")
        self._mode_fault = status.choice("PlantMode", "FAULT")
        self._fault_values = {name: status.choice("PlantFault", name) for name in PLANT_FAULTS}
        self._reference_every = max(1, round(codec.cycle_time_s(roles.reference) / self.period_s))
        self._status_every = max(1, round(codec.cycle_time_s(roles.status) / self.period_s))
        self._rows = trace.capacity  # tick k is row k % rows of the trace's ring

    # -- what the kind adds ---------------------------------------------------

    def send_reference(self, value: float) -> None:
        """The reference frame carrying ``value`` and the next sequence number."""
        raise NotImplementedError

    def limit_flags(self) -> tuple[Any, Any]:
        """(torque limited, voltage limited) for PlantStatus, as the plant has them now."""
        raise NotImplementedError

    def record_columns(self, row: int) -> None:
        """The kind's own columns of the state at a tick, at trace row ``row``."""

    def apply_fault_factors(self, change) -> None:
        """Set the plant's factors to a plant fault change's (:class:`harness.faults.plant.PlantFaultSchedule`)."""
        raise NotImplementedError

    # -- the reference and the feedback ---------------------------------------

    def send_initial_reference(self) -> None:
        """The scenario's value *before* its first step, so a step at t = 0 still goes through the
        controller's pre-filter."""
        self.send_reference(self.scenario.reference.initial)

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
        """PlantStatus on change, every DBC cycle, and once at the end (not on an ECU's bus)."""
        if not self.bench_frames:
            return
        mode = self._mode_fault if self.fault else (self._mode_stopped if final else self._mode_running)
        torque_limited, voltage_limited = self.limit_flags()
        status = (mode, torque_limited, voltage_limited)
        if status == self._status and k % self._status_every and not final:
            return
        self._status = status
        self.send(self._plant_status.encode({
            "PlantMode": mode, "PlantFault": self._fault_values[self.fault.code if self.fault else "NONE"],
            "TorqueLimited": int(torque_limited), "VoltageLimited": int(voltage_limited),
            "TorqueLimit": self.scenario.plant.limits.torque_limit_nm, "Counter": k & 0xFF,
        }))

    # -- the plant ------------------------------------------------------------

    def record_tick(self, k: int) -> None:
        """The state at tick k (before the period that starts there)."""
        columns = self.trace.columns
        plant = self.plant
        row = k % self._rows
        columns["t_s"][row] = k * self.period_s
        columns["speed_rad_s"][row] = plant.speed_rad_s
        columns["iq_a"][row] = plant.iq_a
        columns["id_a"][row] = plant.id_a
        columns["voltage_limit_v"][row] = plant.voltage_limit_v
        columns["torque_nm"][row] = plant.torque_nm
        self.record_columns(row)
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

    def load_nm(self, k: int) -> float:
        """The load torque over [k, k+1): the load profile's, and what the plant faults add."""
        load_nm = self._load.at(k)
        if self._plant_faults is not None:
            change = self._plant_faults.at(k)
            if change is not None:
                self.apply_fault_factors(change)
                self._fault_load_nm = change.load_nm
            load_nm += self._fault_load_nm
        return load_nm
