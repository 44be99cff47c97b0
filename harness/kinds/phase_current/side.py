"""The phase-current loop's side of the bus (Ghoshal & John, Section IV).

Each tick k the bench sends ``PhaseCurrentReference`` (the instantaneous
reference of each phase) and then ``PhaseCurrents`` k (the measured
currents); the controller answers with ``PhaseControllerTelemetry`` (its
outputs before saturation, optional) and ``PhaseVoltageCommand`` echoing the
counter. The plant is the RL-load inverter of ``plant/rl_load.py``; in an
open-loop scenario there is none: the reference carries the stimulus and the
measured currents are zero, so the controller's error is the stimulus.

A ``dc_bus_dip`` (:mod:`harness.faults.plant`) dips the inverter's bus over its
window (:meth:`RlInverterLoad.set_supply_factor`): the applied voltage is
clipped at the dipped Vdc/2. A command is still judged against the bus's own
Vdc/2 (``command_in_range``): a controller that does not know of the dip is
clipped by it, not faulted.
"""

from __future__ import annotations

import math
from typing import Any

import can

from harness.faults.plant import PlantFaultSchedule
from harness.kinds.phase_current.layout import FRAMES, PHASES
from harness.kinds.phase_current.scenario import REFERENCE_CHUNK_TICKS
from harness.loop.side import LoopSide
from plant.rl_load import RlInverterLoad

ZERO_VOLTS = (0.0, 0.0, 0.0)


class PhaseCurrentSide(LoopSide):
    """The phase-current loop's plant (or stimulus) behind ``PhaseCurrents`` and ``PhaseVoltageCommand``."""

    roles = FRAMES
    idle_command = ZERO_VOLTS
    idle_description = "zero volts"

    def __init__(self, scenario, bus: can.BusABC, codec, frame_log, trace, **hooks: Any) -> None:
        super().__init__(scenario, bus, codec, frame_log, trace, **hooks)
        self.load = None if scenario.open_loop else RlInverterLoad(scenario.load, self.period_s)
        lsb_v = codec.frame("PhaseVoltageCommand").message.get_signal_by_name("Va").scale
        self._voltage_limit_v = scenario.load.phase_voltage_limit_v + lsb_v / 2 if self.load else math.inf
        self._plant_faults = PlantFaultSchedule.of(scenario, self.fault_record, "rl_load")
        self._references: list[list[float]] = []   # ticks [_references_start, + len) of the references
        self._references_start = 0
        self._reference_sequence = 0
        self._reference = codec.frame("PhaseCurrentReference")
        self._currents = codec.frame("PhaseCurrents")
        columns = trace.columns
        self._columns = {name: [columns[f"{name[0]}{p}{name[1:]}"] for p in PHASES] for name in (
            "i_ref_a", "i_a", "e_v", "v_command_v", "v_applied_v", "y_v")}
        self._columns["saturated"] = [columns[f"saturated_{p}"] for p in PHASES]
        self._columns["voltage_limited"] = [columns[f"voltage_limited_{p}"] for p in PHASES]
        self._time_column = columns["t_s"]
        self._rows = trace.capacity  # tick k is row k % rows of the trace's ring

    @property
    def currents_a(self) -> tuple[float, float, float]:
        return tuple(self.load.currents_a) if self.load else (0.0, 0.0, 0.0)

    def send_initial_reference(self) -> None:
        self._send_reference(0)

    def reference_a(self, k: int) -> list[float]:
        """Tick k's reference per phase (computed a chunk of ticks at a time, k never decreasing)."""
        offset = k - self._references_start
        if offset >= len(self._references):
            self._references_start, offset = k, 0
            self._references = self.scenario.references_a(k, k + REFERENCE_CHUNK_TICKS).tolist()
        return self._references[offset]

    def _send_reference(self, k: int) -> can.Message:
        ia, ib, ic = self.reference_a(k)
        msg = self._reference.encode({"IaRef": ia, "IbRef": ib, "IcRef": ic, "Sequence": self._reference_sequence})
        self.send(msg)
        self._reference_sequence = (self._reference_sequence + 1) & 0xFF
        return msg

    def feedback_frame(self, counter: int) -> can.Message:
        ia, ib, ic = self.currents_a
        return self._currents.encode({"Ia": ia, "Ib": ib, "Ic": ic, "Counter": counter})

    def send_feedback(self, k: int) -> None:
        reference = self._send_reference(k)
        currents = self.feedback_of(k)
        self.send_tick(k, currents)
        self._sent = (reference, currents)

    def command_value(self, answer: dict[str, float]) -> tuple[float, float, float]:
        return answer["Va"], answer["Vb"], answer["Vc"]

    def record_command(self, k: int, command_v: tuple[float, float, float]) -> None:
        row = k % self._rows
        for column, value in zip(self._columns["v_command_v"], command_v):
            column[row] = value

    def file_telemetry(self, telemetry: dict[str, float]) -> None:
        tick = self.tick_of(telemetry["CounterEcho"])
        if tick < 0:
            return
        row = tick % self._rows
        for n, phase in enumerate(PHASES.upper()):
            self._columns["y_v"][n][row] = telemetry[f"Output{phase}"]
            self._columns["saturated"][n][row] = telemetry[f"Saturated{phase}"]

    def record_tick(self, k: int) -> None:
        """Tick k: the reference as sent (decoded from its frame), the load's current (the plant's own
        value: what a current probe would show), and the error the controller computes from the two
        frames, in its unit."""
        columns = self._columns
        row = k % self._rows
        self._time_column[row] = k * self.period_s
        decoded_ref = self._reference.decode(self._sent[0])
        decoded_meas = self._currents.decode(self._sent[1])
        settings = self.scenario.controller
        currents_a = self.currents_a
        for n, phase in enumerate(PHASES):
            reference_a, measured_a = decoded_ref[f"I{phase}Ref"], decoded_meas[f"I{phase}"]
            columns["i_ref_a"][n][row] = reference_a
            columns["i_a"][n][row] = currents_a[n]
            columns["e_v"][n][row] = settings.error_v(reference_a - measured_a)
        self.trace.length = k + 1

    def check_plant(self, k: int) -> None:
        if self.load is not None and not all(math.isfinite(i) for i in self.load.currents_a):
            self.diverged("OVERCURRENT", k, f"phase currents {self.load.currents_a} A")

    def command_in_range(self, command_v: tuple[float, float, float]) -> bool:
        """Within the inverter's +-Vdc/2 (to the command's half LSB); anything goes in open loop."""
        return self.load is None or all(abs(v) <= self._voltage_limit_v for v in command_v)

    def advance(self, k: int, command_v: tuple[float, float, float]) -> None:
        """Apply the phase voltages over [k, k+1) (nothing to apply in open loop)."""
        if self.load is None:
            return
        if self._plant_faults is not None:
            change = self._plant_faults.at(k)
            if change is not None:
                self.load.set_supply_factor(change.supply_factor)
        self.load.step(command_v)
        row = k % self._rows
        for n in range(3):
            self._columns["v_applied_v"][n][row] = self.load.applied_v[n]
            self._columns["voltage_limited"][n][row] = self.load.limited[n]
