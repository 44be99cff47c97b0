"""Full-FOC scenario files (Espina et al. Fig. 1): ``kind = "foc"``.

The speed-loop kind's file (``harness.kinds.speed_loop.scenario``: reference, load, plant preset, the speed
PI and its anti-windup, scoring, the paper's values) with what the cascade adds:

* ``[reference] mode``: ``"speed"`` (the default: the steps are speeds, the controller's speed PI sets iq*)
  or ``"current"`` (Fig. 3: the steps are q-axis currents, ``iq_a``, from ``initial_a``; the speed PI is
  bypassed and id* = 0); the scored step is the reference's;
* ``[plant] locked_rotor``: the shaft held at standstill (Fig. 3's current loop alone, eq (4));
* ``[controller]``: the current PIs' gains (eq (5) from the plant's ``current_loop`` by default), the
  converter voltage limit the controller assumes (the plant's by default), ``speed_every_ticks`` and
  ``speed_sees_voltage_limit`` (:class:`harness.controllers.foc.FocSettings`).

``scenarios/README.md`` lists the keys.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from harness.controllers.foc import FocSettings
from harness.kinds.foc.layout import FRAMES
from harness.kinds.foc.scores import METRIC_UNITS
from harness.kinds.speed_loop.scenario import SCHEMA as SPEED_SCHEMA, Scenario, SpeedLoopParser, events_of
from harness.schema import POSITIVE, Key, boolean, choice, integer, number
from plant.params import DriveParameters

KIND = "foc"
MODES = ("speed", "current")
SCHEMA = {
    **SPEED_SCHEMA,
    "plant": {**SPEED_SCHEMA["plant"], "locked_rotor": Key(boolean)},
    "reference": {**SPEED_SCHEMA["reference"], "mode": Key(choice(*MODES)), "initial_a": Key(number())},
    "controller": {
        **SPEED_SCHEMA["controller"],
        "current_kp_v_per_a": Key(POSITIVE),
        "current_ki_v_per_a_s": Key(POSITIVE),
        "voltage_limit_v": Key(POSITIVE),
        "speed_every_ticks": Key(integer(1, 1000)),
        "speed_sees_voltage_limit": Key(boolean),
    },
}
#: Largest |iq*| a current-mode step may ask: FocReference's IqRef carries -10.24 .. +10.23 A.
IQ_REF_LIMIT_A = 10.23


@dataclass(frozen=True)
class FocScenario(Scenario):
    """A full-FOC scenario: the speed-loop scenario's fields and the cascade's."""

    mode: str = "speed"
    locked_rotor: bool = False
    foc: FocSettings | None = None  # always set by FocParser


class FocParser(SpeedLoopParser):
    schema = SCHEMA
    roles = FRAMES
    plant_fault_kinds = frozenset({"load_step", "dc_bus_dip"})
    metric_units = METRIC_UNITS

    def scenario(self) -> FocScenario:
        head, duration_s, period_s = self.head()
        plant_table = self.table("plant")
        preset, plant = self.drive(duration_s, period_s)
        reference_table = self.table("reference")
        mode = reference_table.get("mode", "speed")
        if mode == "current":
            if "initial_rad_s" in reference_table:
                raise self.fail("[reference] initial_rad_s", "a current-mode reference starts from initial_a (A)")
            reference = self.profile("reference", "initial_a", "iq_a", duration_s)
            for i, (_, value) in enumerate(reference.steps):
                if abs(value) > IQ_REF_LIMIT_A:
                    raise self.fail(f"[reference] steps[{i}] iq_a", f"{value:g} A is beyond what FocReference's "
                                    f"IqRef carries (+-{IQ_REF_LIMIT_A:g} A)")
        else:
            if "initial_a" in reference_table:
                raise self.fail("[reference] initial_a", "only a current-mode reference (mode = \"current\") has it")
            reference = self.profile("reference", "initial_rad_s", "speed_rad_s", duration_s)
            self.check_against_the_frame(reference)
        load = self.profile("load", "initial_nm", "torque_nm", duration_s)
        foc = self.foc_settings(plant, period_s)
        # the speed loop's events (each reference and load step) in speed mode; a current step is scored alone
        periods = round(duration_s / period_s)
        events = events_of(reference, load, period_s, periods, duration_s) if mode == "speed" else ()
        scored = self.scored_fields(head, reference, events)
        return FocScenario(
            **self.head_fields(KIND, head, duration_s, period_s, preset),
            initial_speed_rad_s=0.0 if plant_table.get("locked_rotor", False) else float(
                head.get("initial_speed_rad_s", 0.0)),
            plant=plant, reference=reference, load=load, controller=foc.speed, **scored,
            mode=mode, locked_rotor=bool(plant_table.get("locked_rotor", False)), foc=foc,
        )

    def foc_settings(self, plant: DriveParameters, period_s: float) -> FocSettings:
        table = self.table("controller")
        every = int(table.get("speed_every_ticks", 2))
        speed = replace(self.controller(plant, period_s), period_s=every * period_s)
        try:
            return FocSettings(
                speed=speed,
                current_kp_v_per_a=float(table.get("current_kp_v_per_a", plant.current_loop.kp_v_per_a)),
                current_ki_v_per_a_s=float(table.get("current_ki_v_per_a_s", plant.current_loop.ki_v_per_a_s)),
                voltage_limit_v=float(table.get("voltage_limit_v", plant.converter.voltage_limit_v)),
                torque_constant_nm_per_a=plant.motor.torque_constant_nm_per_a,
                period_s=period_s, speed_every_ticks=every,
                speed_sees_voltage_limit=bool(table.get("speed_sees_voltage_limit", False)),
            )
        except ValueError as err:
            raise self.fail("[controller]", str(err)) from err
