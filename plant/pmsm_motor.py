"""The motor and its converter alone: dq voltage reference in, shaft and currents out (the full-FOC mode).

Espina et al., Fig. 1 below the two current PIs: the controller under test runs
the speed PI and both current PIs and sends the dq voltage reference; this
plant is what is left:

* matrix converter: an ideal averaged voltage source whose ``|v_dq|`` is
  limited to sqrt(3)/2 of its input (``ConverterParameters.voltage_limit_v``,
  the same limit :class:`plant.pmsm_drive.PmsmDrive` applies); a reference
  beyond it is scaled, its angle kept;
* PMSM electrical dynamics, eqs (1)-(2), torque eq (3), and the shaft
  ``J dw/dt = Te - B w - T_load`` (eq (6)); with ``locked_rotor`` the shaft is
  held at standstill (a locked-rotor test: w = 0, eqs (1)-(2) reduce to
  eq (4) on each axis).

The voltage is held over a step (a zero-order hold: the converter applies the
newest reference for the whole control period), so the right-hand side is
smooth inside a step and fixed-step RK4 needs no refinement at kinks. Its
sub-step is ``IntegrationSettings.max_substep_s`` (100 us by default; a 20 kHz
period, 50 us, is one sub-step): the fastest pole left is the dq
cross-coupling at rated speed, P w = 1.26e3 rad/s, and the electrical pole
R/L = 290 rad/s, so h |s| <= 0.13 (RK4's local error ~ (h |s|)^5 / 120 < 4e-7).
"""

from __future__ import annotations

import math

from plant.params import DriveParameters


class PmsmMotor:
    """Fixed-step emulation of the converter + PMSM, fed a dq voltage reference.

    Read after :meth:`step`: ``speed_rad_s``, ``angle_rad`` (mechanical),
    ``id_a``, ``iq_a`` and ``torque_nm`` (eq (3)) now; over the last step
    ``vd_v``, ``vq_v`` (what the converter applied) and ``voltage_limited``
    (whether it scaled the reference down).
    """

    def __init__(self, params: DriveParameters, locked_rotor: bool = False) -> None:
        self.params = params
        self.locked_rotor = bool(locked_rotor)
        m = params.motor
        self._p = float(m.pole_pairs)
        self._flux = m.magnet_flux_wb
        self._saliency_h = m.d_inductance_h - m.q_inductance_h
        self._max_substep_s = params.integration.max_substep_s
        self._supply_factor = 1.0
        self.reset()

    def reset(self, speed_rad_s: float = 0.0) -> None:
        """Zero currents, the given speed (0 with a locked rotor), nothing applied yet."""
        self.speed_rad_s = 0.0 if self.locked_rotor else float(speed_rad_s)
        self.angle_rad = 0.0
        self.id_a = 0.0
        self.iq_a = 0.0
        self.vd_v = 0.0
        self.vq_v = 0.0
        self.voltage_limited = False

    @property
    def voltage_limit_v(self) -> float:
        """The converter's limit on |v_dq| in force: its parameters' x the supply factor."""
        return self.params.converter.voltage_limit_v * self._supply_factor

    def set_supply_factor(self, supply_factor: float = 1.0) -> None:
        """From the next step on, the converter's input is ``supply_factor`` x its own (a dip)."""
        if not (math.isfinite(supply_factor) and supply_factor >= 0):
            raise ValueError(f"supply_factor must be a finite number >= 0, got {supply_factor!r}")
        self._supply_factor = float(supply_factor)

    @property
    def torque_nm(self) -> float:
        """Electrical torque, eq (3)."""
        return 1.5 * self._p * (self._flux * self.iq_a + self._saliency_h * self.id_a * self.iq_a)

    def converter(self, vd_ref_v: float, vq_ref_v: float) -> tuple[float, float, bool]:
        """What the converter applies for the reference (vd, vq): scaled onto its limit if beyond it."""
        limit = self.voltage_limit_v
        magnitude = math.hypot(vd_ref_v, vq_ref_v)
        if magnitude > limit:
            scale = limit / magnitude
            return vd_ref_v * scale, vq_ref_v * scale, True
        return vd_ref_v, vq_ref_v, False

    def step(self, vd_ref_v: float, vq_ref_v: float, load_torque_nm: float, duration_s: float) -> None:
        """Advance ``duration_s`` with the voltage reference (through the converter) and the load held."""
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
        vd, vq, self.voltage_limited = self.converter(vd_ref_v, vq_ref_v)
        self.vd_v, self.vq_v = vd, vq
        substeps = max(1, math.ceil(duration_s / self._max_substep_s - 1e-9))
        h = duration_s / substeps
        f = derivatives_of(self.params, vd, vq, load_torque_nm, self.locked_rotor)
        i_d, i_q, w, angle = self.id_a, self.iq_a, self.speed_rad_s, self.angle_rad
        half, sixth = 0.5 * h, h / 6.0
        for _ in range(substeps):
            a1, b1, w1 = f(i_d, i_q, w)
            a2, b2, w2 = f(i_d + half * a1, i_q + half * b1, w + half * w1)
            a3, b3, w3 = f(i_d + half * a2, i_q + half * b2, w + half * w2)
            a4, b4, w4 = f(i_d + h * a3, i_q + h * b3, w + h * w3)
            angle += h * w + h * sixth * (w1 + w2 + w3)
            i_d += sixth * (a1 + 2.0 * (a2 + a3) + a4)
            i_q += sixth * (b1 + 2.0 * (b2 + b3) + b4)
            w += sixth * (w1 + 2.0 * (w2 + w3) + w4)
        self.id_a, self.iq_a, self.speed_rad_s, self.angle_rad = i_d, i_q, w, angle


def derivatives_of(params: DriveParameters, vd_v: float, vq_v: float, load_nm: float, locked_rotor: bool = False):
    """d/dt of (id, iq, w) under the applied (vd, vq) and load: eqs (1), (2), (3) and (6), constants bound once."""
    m = params.motor
    r, ld, lq, flux = m.stator_resistance_ohm, m.d_inductance_h, m.q_inductance_h, m.magnet_flux_wb
    p = float(m.pole_pairs)
    inv_j, b = 1.0 / m.inertia_kg_m2, m.viscous_friction_nm_s
    inv_ld, inv_lq = 1.0 / ld, 1.0 / lq
    torque_factor, saliency_h = 1.5 * p, ld - lq
    shaft = 0.0 if locked_rotor else 1.0

    def derivatives(id_a: float, iq_a: float, w: float) -> tuple[float, float, float]:
        we = p * w
        did = (vd_v - r * id_a + lq * we * iq_a) * inv_ld                 # eq (1)
        diq = (vq_v - r * iq_a - ld * we * id_a - flux * we) * inv_lq     # eq (2)
        te = torque_factor * (flux * iq_a + saliency_h * id_a * iq_a)     # eq (3)
        return did, diq, shaft * (te - b * w - load_nm) * inv_j           # eq (6)

    return derivatives
