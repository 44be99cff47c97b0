"""The quantities an ECU's signals carry, their units, and the roles a kind of loop offers an ECU.

A mapping file (:mod:`harness.ecu.mapping`) binds each role to a signal of the
ECU's own DBC with a conversion into the bench's SI unit::

    si = factor * ecu_value + offset        ecu_value = (si - offset) / factor

The factor comes from the signal's unit (``rev/s`` is 2 pi rad/s) or from the
mapping's own ``scale`` and ``offset``. Two units need the motor: electrical rpm
(``erpm``: mechanical rad/s = erpm * 2 pi / 60 / P, P the pole pairs) and a
current where the plant takes a torque (``A`` on the torque command: the torque
constant k_t = 1.5 P lambda of the PMSM's torque equation, Espina et al.
eq (3); 0.276 N.m/A with Table I).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

#: Each family's units, as factors to its SI unit (the first one); ``erpm`` is per pole pair.
UNITS: Mapping[str, Mapping[str, float]] = {
    "speed": {"rad/s": 1.0, "rev/s": 2 * math.pi, "rpm": 2 * math.pi / 60, "deg/s": math.pi / 180,
              "erpm": 2 * math.pi / 60},
    "position": {"rad": 1.0, "rev": 2 * math.pi, "deg": math.pi / 180},
    "current": {"A": 1.0, "mA": 1e-3},
    "torque": {"N.m": 1.0, "mN.m": 1e-3},
}

#: How units are spelt in DBCs and data sheets, to the names of :data:`UNITS`.
ALIASES: Mapping[str, str] = {
    "rad/sec": "rad/s", "turns/s": "rev/s", "turn/s": "rev/s", "rps": "rev/s", "1/s": "rev/s",
    "r/min": "rpm", "rev/min": "rpm", "min-1": "rpm", "1/min": "rpm", "e-rpm": "erpm", "rpm_e": "erpm",
    "turns": "rev", "turn": "rev", "revs": "rev", "radian": "rad", "degree": "deg", "°": "deg", "°/s": "deg/s",
    "a": "A", "amp": "A", "amps": "A", "ma": "mA",
    "nm": "N.m", "n.m": "N.m", "n*m": "N.m", "n·m": "N.m", "newton-metre": "N.m", "mnm": "mN.m", "mn.m": "mN.m",
}


def unit_name(text: str) -> str | None:
    """The name in :data:`UNITS` of a unit as a DBC or a mapping spells it (``Nm``, ``turns/s``); None if unknown."""
    cleaned = "".join(text.split())
    for family in UNITS.values():
        if cleaned in family:
            return cleaned
    return ALIASES.get(cleaned, ALIASES.get(cleaned.lower()))


def family_of(unit: str) -> str | None:
    """``speed`` for ``rpm``; None for a unit no family has."""
    return next((family for family, units in UNITS.items() if unit in units), None)


@dataclass(frozen=True)
class Motor:
    """What two conversions need from the plant: its pole pairs and its torque constant k_t = 1.5 P lambda."""

    pole_pairs: int
    torque_constant_nm_per_a: float


@dataclass(frozen=True)
class Conversion:
    """``si = factor * value + offset`` between a signal's value and the bench's SI quantity."""

    factor: float
    offset: float = 0.0
    described: str = ""  # how it was derived, for the report: "rev/s: x 6.28319"

    def to_si(self, value: float) -> float:
        return self.factor * value + self.offset

    def from_si(self, si: float) -> float:
        return (si - self.offset) / self.factor


def conversion(unit: str, family: str, motor: Motor) -> Conversion:
    """The conversion of a known unit into the SI unit of a role's ``family`` (the roles' units, :data:`UNITS`;
    ``current`` units also on a torque role, through k_t). ValueError if it cannot apply, saying why."""
    si_unit = next(iter(UNITS[family]))
    if family == "torque" and unit in UNITS["current"]:
        factor = UNITS["current"][unit] * motor.torque_constant_nm_per_a
        return Conversion(factor, 0.0, f"{unit} x k_t {motor.torque_constant_nm_per_a:g} N.m/A")
    if unit not in UNITS[family]:
        found = family_of(unit)
        also = " or a current (through k_t)" if family == "torque" else ""
        raise ValueError(f"a {found} unit ({unit}) cannot carry a {family} (in {', '.join(UNITS[family])}{also})")
    factor = UNITS[family][unit]
    if unit == "erpm":
        factor /= motor.pole_pairs
        return Conversion(factor, 0.0, f"erpm / {motor.pole_pairs} pole pairs")
    return Conversion(factor, 0.0, si_unit if factor == 1 else f"{unit} x {factor:.9g}")


@dataclass(frozen=True)
class EcuRole:
    """A quantity a kind of loop exchanges with an ECU.

    ``family`` says which units can carry it; ``source`` is what the plant side gives for it
    (an attribute path on it: ``plant.speed_rad_s``) or, for a command, what it becomes.
    """

    family: str
    source: str
    description: str


@dataclass(frozen=True)
class EcuRoles:
    """The roles a kind offers an ECU, by mapping table: ``feedback`` (plant to ECU), ``reference`` (bench
    to ECU), ``command`` (ECU to plant: exactly one is bound). ``needs`` lists groups of which at least one
    role must be bound (e.g. speed or position feedback)."""

    feedback: Mapping[str, EcuRole]
    reference: Mapping[str, EcuRole]
    command: Mapping[str, EcuRole]
    needs: tuple[tuple[str, ...], ...] = ()

    def tables(self) -> dict[str, Mapping[str, EcuRole]]:
        return {"feedback": self.feedback, "reference": self.reference, "command": self.command}
