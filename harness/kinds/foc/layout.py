"""The full-FOC loop's frames by role (dbc/hil_bench.dbc) and its trace columns."""

from __future__ import annotations

from harness.loop.roles import FrameRoles

FRAMES = FrameRoles(feedback="FocFeedback", reference="FocReference", answer="VoltageCommand",
                    telemetry="FocTelemetry", status="PlantStatus")

#: Trace columns, in file order. Sample k is the state at tick k, with the controller's answer to it
#: (``vd_command_v``, ``vq_command_v``) and its telemetry (``iq_ref_a``, the integrators, the flags;
#: ``torque_command_nm`` is k_t iq_ref_a, and ``torque_limited`` the speed PI's torque saturation, so that
#: the speed-loop kind's scores and figures read this trace as theirs). ``vd_v``, ``vq_v`` (what the
#: converter applied), ``voltage_limited`` (it scaled the reference down), ``voltage_limited_s`` (that
#: period's time at the limit) and ``load_torque_nm`` describe the period [k, k+1) that starts there.
COLUMNS = (
    "t_s",
    "speed_ref_rad_s",
    "speed_rad_s",
    "id_ref_a",
    "iq_ref_a",
    "id_a",
    "iq_a",
    "vd_command_v",
    "vq_command_v",
    "vd_v",
    "vq_v",
    "voltage_limit_v",
    "torque_nm",
    "load_torque_nm",
    "voltage_limited",
    "voltage_limited_s",
    "torque_command_nm",
    "integrator_nm",
    "id_integrator_v",
    "iq_integrator_v",
    "saturated",
    "torque_limited",
    "voltage_saturated",
)
