"""The phase-current loop's frames by role (dbc/hil_bench.dbc) and its trace columns."""

from __future__ import annotations

from harness.loop.roles import FrameRoles

FRAMES = FrameRoles(feedback="PhaseCurrents", reference="PhaseCurrentReference", answer="PhaseVoltageCommand",
                    telemetry="PhaseControllerTelemetry")

#: The phase-current loop's columns (Ghoshal & John), per phase a, b, c.
#: ``i*_ref_a`` is the reference the bench sent (in open loop, the stimulus
#: in amperes), ``i*_a`` the measured current (zero in open loop),
#: ``e*_v`` the error in the controller's unit that those two frames give,
#: ``v*_command_v`` the controller's answer, ``y*_v`` and ``saturated_*`` its
#: telemetry (the output before saturation, in its own unit);
#: ``v*_applied_v`` and ``voltage_limited_*`` (the bus clipped the command)
#: describe the period [k, k+1).
PHASES = "abc"
COLUMNS = ("t_s",) + tuple(
    f"{name}{phase}{unit}" for name, unit in (
        ("i", "_ref_a"), ("i", "_a"), ("e", "_v"), ("v", "_command_v"), ("v", "_applied_v"), ("y", "_v"),
    ) for phase in PHASES
) + tuple(f"{flag}_{phase}" for flag in ("saturated", "voltage_limited") for phase in PHASES)
