"""Parameters of the emulated drive, one frozen dataclass a component, SI units.

Defaults are the Yaskawa 200 W motor of Espina et al., Table I, with the two
decisions that Table I cannot support as printed (see ``presets/espina_table1.toml``,
docs/decisions.md and docs/design.md, "The first paper's inconsistencies").

=========================  =========  ===========================================
field                      unit       source of the default
=========================  =========  ===========================================
stator_resistance_ohm      ohm        Table I, R = 2.5
d_inductance_h             H          Table I, Ld = 8.3 mH
q_inductance_h             H          Table I, Lq = 8.6 mH
magnet_flux_wb             Wb         Table I, lambda_m = 0.046
pole_pairs                 -          Table I, P = 4
inertia_kg_m2              kg m^2     Table I, J = 0.8e-3
viscous_friction_nm_s      N m s      5e-5; Table I's 0.05 is a misprint (docs/design.md)
rated_torque_nm            N m        Table I, 0.64
rated_speed_rad_s          rad/s      Table I, 3000 r.p.m.
kp_v_per_a                 V/A        eq (5), Kp = 16.06 (current_loop)
ki_v_per_a_s               V/(A s)    eq (5), Ki = 20200 (current_loop)
torque_limit_nm            N m        1.6 = 2.5 x rated (Fig. 5, docs/design.md)
overspeed_rad_s            rad/s      1.2 x rated speed: the bench trips
overcurrent_a              A          11.6 = 2 x the iq limit (5.8 A): a drive's over-current trip sits above
                                      its current limit (the bench's choice)
input_line_voltage_rms_v   V          120; not in the paper, see ConverterParameters
max_substep_s              s          100 us RK4 sub-step (IntegrationSettings)
kink_refinement            -          10 finer steps where the voltage limit toggles
=========================  =========  ===========================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar


def _require_positive(owner: object, *names: str) -> None:
    for name in names:
        value = getattr(owner, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{type(owner).__name__}.{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class PmsmParameters:
    """Motor in the dq frame, eqs (1)-(3), and its shaft (eq (6))."""

    stator_resistance_ohm: float = 2.5
    d_inductance_h: float = 8.3e-3
    q_inductance_h: float = 8.6e-3
    magnet_flux_wb: float = 0.046
    pole_pairs: int = 4
    inertia_kg_m2: float = 0.8e-3
    viscous_friction_nm_s: float = 5e-5
    rated_torque_nm: float = 0.64
    rated_speed_rad_s: float = 3000 * 2 * math.pi / 60

    def __post_init__(self) -> None:
        if isinstance(self.pole_pairs, bool) or not isinstance(self.pole_pairs, int):
            raise ValueError(f"PmsmParameters.pole_pairs must be an integer, got {self.pole_pairs!r}")
        _require_positive(
            self, "stator_resistance_ohm", "d_inductance_h", "q_inductance_h", "magnet_flux_wb",
            "pole_pairs", "inertia_kg_m2", "rated_torque_nm", "rated_speed_rad_s",
        )
        if not (math.isfinite(self.viscous_friction_nm_s) and self.viscous_friction_nm_s >= 0):
            raise ValueError(f"PmsmParameters.viscous_friction_nm_s must be >= 0, got {self.viscous_friction_nm_s!r}")

    @property
    def torque_constant_nm_per_a(self) -> float:
        """dTe/diq at id = 0: 1.5 * P * lambda_m, eq (3)."""
        return 1.5 * self.pole_pairs * self.magnet_flux_wb


@dataclass(frozen=True)
class CurrentLoopParameters:
    """The drive's d and q current PIs, eq (5): Kp = 16.06, Ki = 20200.

    The printed ``20200 (1 + 0.0081 s) / s`` disagrees with Kp = 16.06
    (it would be 163.6); Kp and Ki are trusted (docs/design.md). Their anti-windup
    is conditioned integration on the voltage vector limit (eq (12) applied to
    both axes): the integrators hold while the converter limits the voltage.
    """

    kp_v_per_a: float = 16.06
    ki_v_per_a_s: float = 20200.0

    def __post_init__(self) -> None:
        _require_positive(self, "kp_v_per_a", "ki_v_per_a_s")


@dataclass(frozen=True)
class ConverterParameters:
    """Matrix converter: output voltage limited to sqrt(3)/2 of the input voltage.

    Espina et al. (Introduction) give the 86 % ratio but not the input voltage
    of their set-up. The default 120 V line-to-line rms input is the smallest
    round value at which the converter reaches the motor's 100 V rating
    (0.866 * 120 V = 104 V line to line, rms: a dq vector of at most
    :attr:`voltage_limit_v` = 84.9 V, the phase peak). The 100 rad/s
    scenarios need about 40 V in steady acceleration, so apart from the first ~50 us of a full torque step (the
    current PI's proportional path asks Kp * 5.8 A = 93 V) the speed loop's
    torque limit is the only active limit there, as in Tables II and III.
    Lowered, it makes the voltage windup of Fig. 6 (``espina_fig6_voltage_windup``, in the full-FOC mode:
    40 V).
    """

    input_line_voltage_rms_v: float = 120.0

    def __post_init__(self) -> None:
        _require_positive(self, "input_line_voltage_rms_v")

    @property
    def voltage_limit_v(self) -> float:
        """Limit on |v_dq| (amplitude-invariant Park: the phase-voltage peak).

        sqrt(3)/2 of the input phase-voltage peak, which is
        ``input_line_voltage_rms_v * sqrt(2) / sqrt(3)``.
        """
        return math.sqrt(3) / 2 * self.input_line_voltage_rms_v * math.sqrt(2) / math.sqrt(3)


@dataclass(frozen=True)
class DriveLimits:
    """Limits the drive enforces on what the speed controller commands, and its trips."""

    torque_limit_nm: float = 1.6
    overspeed_rad_s: float = 1.2 * 3000 * 2 * math.pi / 60
    overcurrent_a: float = 11.6   # |i_dq|

    def __post_init__(self) -> None:
        _require_positive(self, "torque_limit_nm", "overspeed_rad_s", "overcurrent_a")


@dataclass(frozen=True)
class IntegrationSettings:
    """Fixed-step RK4, sub-stepped inside each control period.

    The fastest dynamics are the closed current loop, |s| = sqrt(Ki/L) =
    1.53e3 rad/s (eq (5) with Lq), and the dq cross-coupling at rated speed,
    omega_e = P * 314 rad/s = 1.26e3 rad/s. With h = 100 us, h*|s| <= 0.15:
    inside RK4's stability region (|h s| < 2.78 on both axes) with a local
    error of order (h|s|)^5 / 120 ~ 7e-7 of the state per step.

    The converter's voltage limit and the current PIs' conditioned
    integration make the right-hand side non-smooth, where RK4 drops to first
    order. A sub-step whose four stages disagree on the limit is redone in
    ``kink_refinement`` steps of h / kink_refinement (10 us by default).
    Measured against uniform 10 us steps on Tables II and III at 10 kHz and
    Table II at 1 kHz, every strategy: rise, peak and settling times within
    1.2 us, overshoot within 3e-6 rad/s (benchmarks/plant_accuracy.py). Without
    the refinement the same comparison is off by up to 33 us and 0.045 rad/s.
    """

    max_substep_s: float = 100e-6
    kink_refinement: int = 10

    #: Finer steps a kinked sub-step may be redone in: 10 already matches uniform 10 us steps to 1.2 us
    #: (above); each is a whole RK4 step, so a large value is a period that never ends.
    MAX_KINK_REFINEMENT: ClassVar[int] = 1000

    def __post_init__(self) -> None:
        _require_positive(self, "max_substep_s", "kink_refinement")
        if isinstance(self.kink_refinement, bool) or not isinstance(self.kink_refinement, int):
            raise ValueError(f"IntegrationSettings.kink_refinement must be an integer, got {self.kink_refinement!r}")
        if self.kink_refinement > self.MAX_KINK_REFINEMENT:
            raise ValueError(f"IntegrationSettings.kink_refinement must be at most {self.MAX_KINK_REFINEMENT}, "
                             f"got {self.kink_refinement!r}")

    def substeps(self, period_s: float) -> float:
        """The RK4 sub-steps of a control period of ``period_s``, as PmsmDrive.step takes them (a float:
        inf where the count overflows, for the bench's limits to refuse)."""
        ratio = period_s / self.max_substep_s
        return float(max(1, math.ceil(ratio - 1e-9))) if math.isfinite(ratio) else math.inf


@dataclass(frozen=True)
class DriveParameters:
    """Everything the plant emulator needs, from a preset file plus overrides."""

    motor: PmsmParameters = field(default_factory=PmsmParameters)
    current_loop: CurrentLoopParameters = field(default_factory=CurrentLoopParameters)
    converter: ConverterParameters = field(default_factory=ConverterParameters)
    limits: DriveLimits = field(default_factory=DriveLimits)
    integration: IntegrationSettings = field(default_factory=IntegrationSettings)

    @property
    def iq_limit_a(self) -> float:
        """q current limit that realises the torque limit at id = 0 (eq (3))."""
        return self.limits.torque_limit_nm / self.motor.torque_constant_nm_per_a


    @classmethod
    def from_mapping(cls, tables: Mapping[str, Any], base: DriveParameters | None = None) -> DriveParameters:
        """Build from ``{"motor": {...}, "limits": {...}, ...}`` over ``base``.

        Unknown sections or keys and values of the wrong type raise ValueError
        naming ``section.key`` and the allowed names; range checks are the
        components' own.
        """
        base = base or cls()
        sections = {f.name for f in fields(cls)}
        updates: dict[str, Any] = {}
        for section, table in tables.items():
            if section not in sections:
                raise ValueError(f"unknown section {section!r}; allowed: {', '.join(sorted(sections))}")
            if not isinstance(table, Mapping):
                raise ValueError(f"{section} must be a table of parameters, got {table!r}")
            component = getattr(base, section)
            allowed = {f.name: f for f in fields(component)}
            for key, value in table.items():
                if key not in allowed:
                    raise ValueError(f"unknown key {section}.{key}; allowed: {', '.join(sorted(allowed))}")
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"{section}.{key} must be a number, got {value!r}")
                if allowed[key].type == "int" and not isinstance(value, int):  # the only int fields: counts
                    raise ValueError(f"{section}.{key} must be an integer, got {value!r}")
            updates[section] = replace(component, **table)
        return replace(base, **updates)
