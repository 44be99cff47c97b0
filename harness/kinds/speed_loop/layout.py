"""The speed loop's frames by role (dbc/hil_bench.dbc) and its trace columns."""

from __future__ import annotations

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
