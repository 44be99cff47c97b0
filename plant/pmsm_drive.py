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

Two operating changes can be set between steps (:meth:`PmsmDrive.set_factors`),
for the bench's plant faults: the shaft's inertia J of eq (6) times a factor
(a coupled mass, at the shaft's speed), and the converter's supply times a
factor (an input-voltage dip: the matrix converter's output limit is
sqrt(3)/2 of its input, so the limit on |v_dq| scales with it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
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

    :meth:`set_factors` changes the inertia and the converter's supply for the
    steps that follow; ``inertia_kg_m2`` and ``voltage_limit_v`` are the values
    in force.
    """

    def __init__(self, params: DriveParameters) -> None:
        self.params = params
        m = params.motor
        self._ld = m.d_inductance_h
        self._lq = m.q_inductance_h
        self._flux = m.magnet_flux_wb
        self._p = float(m.pole_pairs)
        self._kt = m.torque_constant_nm_per_a
        self._kp = params.current_loop.kp_v_per_a
        self._v_max = params.converter.voltage_limit_v
        self._v_max_sq = self._v_max**2
        self._inertia_kg_m2 = m.inertia_kg_m2
        self._factors = (1.0, 1.0)  # inertia, supply
        #: kinetic energy the inertia changes made at the speed of the moment (outside the ledger's balance)
        self._kinetic_steps_j = 0.0
        self._iq_limit = params.iq_limit_a
        self._max_substep_s = params.integration.max_substep_s
        self._kink_refinement = params.integration.kink_refinement
        self._derivatives = _derivatives_of(params)
        self.reset()

    def reset(self, speed_rad_s: float = 0.0) -> None:
        """Rest state: zero currents and integrators, the given shaft speed (the factors in force stay)."""
        self.speed_rad_s = float(speed_rad_s)
        self.angle_rad = 0.0
        self.id_a = 0.0
        self.iq_a = 0.0
        self._xd = 0.0
        self._xq = 0.0
        self.iq_ref_a = 0.0
        self.torque_limited = False
        self.voltage_limited_s = 0.0
        self._kinetic_at_reset_j = 0.5 * self._inertia_kg_m2 * self.speed_rad_s**2
        self._kinetic_steps_j = 0.0
        self._energy = (0.0, 0.0, 0.0, 0.0)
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
            kinetic_change_j=(0.5 * self._inertia_kg_m2 * self.speed_rad_s**2 - self._kinetic_at_reset_j
                              - self._kinetic_steps_j),
        )

    def set_factors(self, inertia_factor: float = 1.0, supply_factor: float = 1.0) -> None:
        """From the next step on: the inertia is ``inertia_factor`` x the motor's J (eq (6)), and the
        converter's input voltage ``supply_factor`` x its own, so its limit on |v_dq| is too (sqrt(3)/2
        of the input, Espina et al., Introduction). 1 and 1 restore the parameters.

        The state is kept: the speed is continuous across an inertia change (the added mass turns at
        the shaft's speed), and the kinetic energy it adds or removes is kept out of the ledger's
        balance (:meth:`energy`). The right-hand side's closure is rebuilt only when a factor changes,
        so a step costs what it did.
        """
        if not (math.isfinite(inertia_factor) and inertia_factor > 0):
            raise ValueError(f"inertia_factor must be a finite number > 0, got {inertia_factor!r}")
        if not (math.isfinite(supply_factor) and supply_factor >= 0):
            raise ValueError(f"supply_factor must be a finite number >= 0, got {supply_factor!r}")
        factors = (float(inertia_factor), float(supply_factor))
        if factors == self._factors:
            return
        self._factors = factors
        inertia_kg_m2 = self.params.motor.inertia_kg_m2 * factors[0]
        self._kinetic_steps_j += 0.5 * (inertia_kg_m2 - self._inertia_kg_m2) * self.speed_rad_s**2
        self._inertia_kg_m2 = inertia_kg_m2
        self._v_max = self.params.converter.voltage_limit_v * factors[1]
        self._v_max_sq = self._v_max**2
        self._derivatives = _derivatives_of(self.params, *factors)
        self._update_outputs()

    @property
    def factors(self) -> tuple[float, float]:
        """The (inertia, supply) factors in force."""
        return self._factors

    @property
    def inertia_kg_m2(self) -> float:
        """The shaft's inertia in force: the motor's J x the inertia factor."""
        return self._inertia_kg_m2

    def step(self, torque_ref_nm: float, load_torque_nm: float, duration_s: float) -> None:
        """Advance ``duration_s`` with the torque reference and load held constant."""
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
        iq_ref = torque_ref_nm / self._kt
        # At the limit counts as limited: a controller whose own saturation is
        # the drive's limit sends exactly the limit (to the TorqueRef LSB).
        self.torque_limited = abs(iq_ref) >= self._iq_limit * (1.0 - 1e-6)
        if abs(iq_ref) > self._iq_limit:
            iq_ref = math.copysign(self._iq_limit, iq_ref)
        self.iq_ref_a = iq_ref
        substeps = max(1, math.ceil(duration_s / self._max_substep_s - 1e-9))
        h = duration_s / substeps
        fine_h = h / self._kink_refinement
        rk4 = self._rk4
        state = (self.id_a, self.iq_a, self._xd, self._xq, self.speed_rad_s, self.angle_rad, *self._energy)
        limited_s = 0.0
        for _ in range(substeps):
            stepped, limited_at_start, kink = rk4(state, h, iq_ref, load_torque_nm)
            if kink:  # the voltage limit engages or releases inside this sub-step: redo it finely
                for _ in range(self._kink_refinement):
                    state, limited_at_start, _ = rk4(state, fine_h, iq_ref, load_torque_nm)
                    limited_s += fine_h if limited_at_start else 0.0
            else:
                state = stepped
                limited_s += h if limited_at_start else 0.0
        self.id_a, self.iq_a, self._xd, self._xq, self.speed_rad_s, self.angle_rad = state[:6]
        self._energy = state[6:]
        self.voltage_limited_s = limited_s
        self._update_outputs()

    def _rk4(self, state: tuple[float, ...], h: float, iq_ref: float, load_nm: float):
        """One classic RK4 step, unrolled: (new state, limited at the start, limit crossed within).

        State: id, iq, xd, xq, w, angle (d/dt = w), then the four energies.
        This is the plant's whole cost.
        """
        i_d, i_q, xd, xq, w, angle, e_out, e_cu, e_fr, e_ld = state
        f = self._derivatives
        half, sixth = 0.5 * h, h / 6.0
        a1, b1, c1, d1, w1, po1, pc1, pf1, pl1, lim1 = f(i_d, i_q, xd, xq, w, iq_ref, load_nm)
        a2, b2, c2, d2, w2, po2, pc2, pf2, pl2, lim2 = f(
            i_d + half * a1, i_q + half * b1, xd + half * c1, xq + half * d1, w + half * w1, iq_ref, load_nm)
        a3, b3, c3, d3, w3, po3, pc3, pf3, pl3, lim3 = f(
            i_d + half * a2, i_q + half * b2, xd + half * c2, xq + half * d2, w + half * w2, iq_ref, load_nm)
        a4, b4, c4, d4, w4, po4, pc4, pf4, pl4, lim4 = f(
            i_d + h * a3, i_q + h * b3, xd + h * c3, xq + h * d3, w + h * w3, iq_ref, load_nm)
        return (
            (i_d + sixth * (a1 + 2.0 * (a2 + a3) + a4),
             i_q + sixth * (b1 + 2.0 * (b2 + b3) + b4),
             xd + sixth * (c1 + 2.0 * (c2 + c3) + c4),
             xq + sixth * (d1 + 2.0 * (d2 + d3) + d4),
             w + sixth * (w1 + 2.0 * (w2 + w3) + w4),
             angle + h * w + h * sixth * (w1 + w2 + w3),
             e_out + sixth * (po1 + 2.0 * (po2 + po3) + po4),
             e_cu + sixth * (pc1 + 2.0 * (pc2 + pc3) + pc4),
             e_fr + sixth * (pf1 + 2.0 * (pf2 + pf3) + pf4),
             e_ld + sixth * (pl1 + 2.0 * (pl2 + pl3) + pl4)),
            lim1,
            not (lim1 == lim2 == lim3 == lim4),
        )

    def _voltage(self, id_a: float, iq_a: float, xd: float, xq: float, iq_ref: float) -> tuple[float, float, bool]:
        """Current-PI output after the converter's vector limit: (vd, vq, limited)."""
        vd = self._kp * (0.0 - id_a) + xd
        vq = self._kp * (iq_ref - iq_a) + xq
        magnitude_sq = vd * vd + vq * vq
        if magnitude_sq > self._v_max_sq:  # the same test as _derivatives'
            scale = self._v_max / math.sqrt(magnitude_sq)
            return vd * scale, vq * scale, True
        return vd, vq, False

    def _update_outputs(self) -> None:
        self.vd_v, self.vq_v, self.voltage_limited = self._voltage(
            self.id_a, self.iq_a, self._xd, self._xq, self.iq_ref_a
        )

    @property
    def voltage_limit_v(self) -> float:
        """The converter's limit on |v_dq| in force: its parameters' x the supply factor."""
        return self._v_max


def _derivatives_of(params: DriveParameters, inertia_factor: float = 1.0,
                    supply_factor: float = 1.0) -> Callable[..., tuple[float, ...]]:
    """The right-hand side of the drive's state equations, with its constants bound once as a
    closure's variables: RK4 evaluates it four times a sub-step, and a step costs 0.91x what it
    did with the constants read as attributes (the arithmetic, and so the trace, is unchanged).

    The returned function gives d/dt of (id, iq, xd, xq, w), the four powers of the energy
    ledger, and whether the converter is at its voltage limit. ``inertia_factor`` scales J of
    eq (6), ``supply_factor`` the converter's voltage limit (:meth:`PmsmDrive.set_factors`).
    """
    m = params.motor
    r, ld, lq, flux = m.stator_resistance_ohm, m.d_inductance_h, m.q_inductance_h, m.magnet_flux_wb
    p = float(m.pole_pairs)
    inv_j, b = 1.0 / (m.inertia_kg_m2 * inertia_factor), m.viscous_friction_nm_s
    kp, ki = params.current_loop.kp_v_per_a, params.current_loop.ki_v_per_a_s
    v_max = params.converter.voltage_limit_v * supply_factor
    v_max_sq = v_max**2
    inv_ld, inv_lq = 1.0 / ld, 1.0 / lq
    torque_factor, saliency_h, copper_factor = 1.5 * p, ld - lq, 1.5 * r
    sqrt = math.sqrt

    def derivatives(id_a: float, iq_a: float, xd: float, xq: float, w: float, iq_ref: float,
                    load_nm: float) -> tuple[float, ...]:
        ed = -id_a
        eq = iq_ref - iq_a
        vd = kp * ed + xd
        vq = kp * eq + xq
        magnitude_sq = vd * vd + vq * vq
        if magnitude_sq > v_max_sq:  # converter limit: scale the vector, hold the integrators
            scale = v_max / sqrt(magnitude_sq)
            vd *= scale
            vq *= scale
            dxd = dxq = 0.0
            limited = True
        else:
            dxd = ki * ed
            dxq = ki * eq
            limited = False
        we = p * w
        did = (vd - r * id_a + lq * we * iq_a) * inv_ld                   # eq (1)
        diq = (vq - r * iq_a - ld * we * id_a - flux * we) * inv_lq       # eq (2)
        te = torque_factor * (flux * iq_a + saliency_h * id_a * iq_a)     # eq (3)
        dw = (te - b * w - load_nm) * inv_j                               # eq (6)
        return (did, diq, dxd, dxq, dw,
                1.5 * (vd * id_a + vq * iq_a), copper_factor * (id_a * id_a + iq_a * iq_a),
                b * w * w, load_nm * w, limited)

    return derivatives
