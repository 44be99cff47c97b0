"""The drive as the speed controller sees it: torque reference in, shaft out.

Components (Espina et al., Fig. 1 below the speed PI):

* torque reference -> q-current reference, ``iq* = T* / (1.5 P lambda_m)``
  (eq (3) at id = 0), limited to the drive's torque limit; ``id* = 0``;
* d and q current PIs (eq (5)), no decoupling terms (as in Fig. 1), with
  conditioned-integration anti-windup on the voltage limit;
* matrix converter: ideal averaged voltage source, ``|v_dq|`` limited to
  sqrt(3)/2 of its input voltage (the vector is scaled, its angle kept);
* PMSM electrical dynamics, eqs (1)-(2), torque eq (3), and the shaft
  ``J dw/dt = Te - B w - T_load`` (eq (6)).

The state is integrated with fixed-step RK4 (step and accuracy argued in
``plant.params.IntegrationSettings``). Four energy accumulators ride along in
the same integration so the energy balance of a run can be checked:
converter output energy = copper loss + change of magnetic energy + friction
+ load work + change of kinetic energy.

The current PIs run in continuous time: the drive's own current loop is much
faster than any speed-loop period the bench runs, and the paper tunes it in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant.params import DriveParameters


@dataclass(frozen=True, slots=True)
class EnergyLedger:
    """Energies since the last reset, in joules (integrated with the state)."""

    converter_out_j: float
    copper_loss_j: float
    friction_j: float
    load_work_j: float
    magnetic_change_j: float
    kinetic_change_j: float


class PmsmDrive:
    """Fixed-step emulation of power stage + PMSM + the drive's current loop.

    Read the outputs after :meth:`step`: ``speed_rad_s``, ``angle_rad``
    (mechanical), ``id_a``, ``iq_a``, ``vd_v``, ``vq_v`` and
    ``voltage_limited`` (the converter at its limit now), ``torque_nm``
    (electrical, eq (3)); and over the last step: ``iq_ref_a``,
    ``torque_limited`` and ``voltage_limited_s`` (time the converter spent at
    its limit, counted per sub-step).
    """

    def __init__(self, params: DriveParameters) -> None:
        self.params = params
        m = params.motor
        self._r = m.stator_resistance_ohm
        self._ld = m.d_inductance_h
        self._lq = m.q_inductance_h
        self._flux = m.magnet_flux_wb
        self._p = float(m.pole_pairs)
        self._inv_j = 1.0 / m.inertia_kg_m2
        self._b = m.viscous_friction_nm_s
        self._kt = m.torque_constant_nm_per_a
        self._kp = params.current_loop.kp_v_per_a
        self._ki = params.current_loop.ki_v_per_a_s
        self._v_max = params.converter.voltage_limit_v
        self._iq_limit = params.iq_limit_a
        self._max_substep_s = params.integration.max_substep_s
        self.reset()

    def reset(self, speed_rad_s: float = 0.0) -> None:
        """Rest state: zero currents and integrators, the given shaft speed."""
        self.speed_rad_s = float(speed_rad_s)
        self.angle_rad = 0.0
        self.id_a = 0.0
        self.iq_a = 0.0
        self._xd = 0.0
        self._xq = 0.0
        self.iq_ref_a = 0.0
        self.torque_limited = False
        self.voltage_limited_s = 0.0
        self._kinetic_at_reset_j = 0.5 * self.params.motor.inertia_kg_m2 * self.speed_rad_s**2
        self._energy = [0.0, 0.0, 0.0, 0.0]
        self._update_outputs()

    @property
    def torque_nm(self) -> float:
        """Electrical torque, eq (3)."""
        return 1.5 * self._p * (self._flux * self.iq_a + (self._ld - self._lq) * self.id_a * self.iq_a)

    def energy(self) -> EnergyLedger:
        """Energies since the last reset (currents are zero at reset)."""
        converter_out, copper, friction, load = self._energy
        return EnergyLedger(
            converter_out_j=converter_out,
            copper_loss_j=copper,
            friction_j=friction,
            load_work_j=load,
            magnetic_change_j=0.75 * (self._ld * self.id_a**2 + self._lq * self.iq_a**2),
            kinetic_change_j=0.5 * self.params.motor.inertia_kg_m2 * self.speed_rad_s**2 - self._kinetic_at_reset_j,
        )

    def step(self, torque_ref_nm: float, load_torque_nm: float, duration_s: float) -> None:
        """Advance ``duration_s`` with the torque reference and load held constant."""
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
        iq_ref = torque_ref_nm / self._kt
        self.torque_limited = abs(iq_ref) > self._iq_limit
        if self.torque_limited:
            iq_ref = math.copysign(self._iq_limit, iq_ref)
        self.iq_ref_a = iq_ref
        substeps = max(1, math.ceil(duration_s / self._max_substep_s - 1e-9))
        h = duration_s / substeps
        f = self._derivatives
        s = (self.id_a, self.iq_a, self._xd, self._xq, self.speed_rad_s, self.angle_rad)
        energy = self._energy
        limited_s = 0.0
        for _ in range(substeps):
            k1, p1, limited = f(s, iq_ref, load_torque_nm)
            k2, p2, _ = f(_axpy(s, 0.5 * h, k1), iq_ref, load_torque_nm)
            k3, p3, _ = f(_axpy(s, 0.5 * h, k2), iq_ref, load_torque_nm)
            k4, p4, _ = f(_axpy(s, h, k3), iq_ref, load_torque_nm)
            if limited:
                limited_s += h
            w6 = h / 6.0
            s = tuple(x + w6 * (a + 2.0 * b + 2.0 * c + d) for x, a, b, c, d in zip(s, k1, k2, k3, k4))
            for i in range(4):
                energy[i] += w6 * (p1[i] + 2.0 * p2[i] + 2.0 * p3[i] + p4[i])
        self.id_a, self.iq_a, self._xd, self._xq, self.speed_rad_s, self.angle_rad = s
        self.voltage_limited_s = limited_s
        self._update_outputs()

    def _voltage(self, id_a: float, iq_a: float, xd: float, xq: float, iq_ref: float) -> tuple[float, float, bool]:
        """Current-PI output after the converter's vector limit: (vd, vq, limited)."""
        vd = self._kp * (0.0 - id_a) + xd
        vq = self._kp * (iq_ref - iq_a) + xq
        magnitude = math.hypot(vd, vq)
        if magnitude > self._v_max:
            scale = self._v_max / magnitude
            return vd * scale, vq * scale, True
        return vd, vq, False

    def _derivatives(self, s: tuple[float, ...], iq_ref: float, load_nm: float):
        id_a, iq_a, xd, xq, w, _angle = s
        vd, vq, limited = self._voltage(id_a, iq_a, xd, xq, iq_ref)
        if limited:
            dxd = dxq = 0.0
        else:
            dxd = self._ki * (0.0 - id_a)
            dxq = self._ki * (iq_ref - iq_a)
        we = self._p * w
        did = (vd - self._r * id_a + self._lq * we * iq_a) / self._ld                      # eq (1)
        diq = (vq - self._r * iq_a - self._ld * we * id_a - self._flux * we) / self._lq    # eq (2)
        te = 1.5 * self._p * (self._flux * iq_a + (self._ld - self._lq) * id_a * iq_a)     # eq (3)
        dw = (te - self._b * w - load_nm) * self._inv_j                                    # eq (6)
        powers = (
            1.5 * (vd * id_a + vq * iq_a),
            1.5 * self._r * (id_a * id_a + iq_a * iq_a),
            self._b * w * w,
            load_nm * w,
        )
        return (did, diq, dxd, dxq, dw, w), powers, limited

    def _update_outputs(self) -> None:
        self.vd_v, self.vq_v, self.voltage_limited = self._voltage(
            self.id_a, self.iq_a, self._xd, self._xq, self.iq_ref_a
        )

    @property
    def voltage_limit_v(self) -> float:
        return self._v_max


def _axpy(x: tuple[float, ...], a: float, y: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(xi + a * yi for xi, yi in zip(x, y))
