"""The speed loop's frames by role (dbc/hil_bench.dbc) and its trace columns."""

from __future__ import annotations

from harness.ecu.quantities import EcuRole, EcuRoles
from harness.loop.roles import FrameRoles

FRAMES = FrameRoles(feedback="Feedback", reference="SpeedReference", answer="Command",
                    telemetry="ControllerTelemetry", status="PlantStatus")

#: Trace columns, in file order. Sample k is the state at tick k, with the
#: controller's answer to it: ``torque_command_nm`` and the telemetry columns.
#: ``torque_applied_nm`` (the command in force, ``command_delay_periods``
#: older), ``iq_ref_a``, ``torque_limited``, ``voltage_limited_s`` (time at the
#: converter limit) and ``load_torque_nm`` describe the period [k, k+1) that
#: starts there (NaN at the last tick).
COLUMNS = (
    "t_s",
    "speed_ref_rad_s",
    "speed_rad_s",
    "torque_command_nm",
    "torque_applied_nm",
    "iq_ref_a",
    "iq_a",
    "id_a",
    "vd_v",
    "vq_v",
    "voltage_limit_v",
    "torque_nm",
    "load_torque_nm",
    "torque_limited",
    "voltage_limited_s",
    "integrator_nm",
    "unsaturated_output_nm",
    "saturated",
)

#: What a drive ECU on its own protocol exchanges with the speed loop (a mapping file, :mod:`harness.ecu`): it
#: closes the speed loop itself, from the speed (or position) feedback and the speed reference, and commands a
#: torque (or a q-axis current, which the plant turns into torque through k_t = 1.5 P lambda).
ECU_ROLES = EcuRoles(
    feedback={
        "speed": EcuRole("speed", "plant.speed_rad_s", "the shaft's speed, rad/s"),
        "position": EcuRole("position", "plant.angle_rad", "the shaft's angle, rad"),
        "current": EcuRole("current", "plant.iq_a", "the q-axis current, A"),
        "current_d": EcuRole("current", "plant.id_a", "the d-axis current, A"),
    },
    reference={"speed": EcuRole("speed", "speed_ref_rad_s", "the speed reference in force, rad/s")},
    command={
        "torque": EcuRole("torque", "torque_nm", "the torque reference, N.m"),
        "current": EcuRole("torque", "torque_nm", "a q-axis current reference, A (x k_t: a torque)"),
    },
    needs=(("feedback.speed", "feedback.position"), ("reference.speed",), ("command.torque", "command.current")),
)
