"""Tests of harness.analysis.tuning against the gains printed in Espina et al. and closed-loop poles.

"Within the rounding of the printed numbers": a printed value is exact to half a
unit of its last significant digit (0.393 -> +-0.0005, 123 -> +-0.5, 392 -> +-0.5,
20200 -> +-50: three significant digits, like the paper's other numbers), and that
half-unit is propagated through the closed forms with first-order sensitivities
(Kp = 2 zeta wn X - Y, Ki = wn^2 X, wn = sqrt(Ki/X), zeta = (Y + Kp) / (2 X wn)).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from harness.analysis.tuning import SecondOrder, pi_from_second_order, second_order_from_pi

J_KG_M2 = 0.8e-3        # Table I inertia
B_TUNED_NM_S = 0.05     # Table I friction, the value the paper tuned eq (7) with (docs/design.md)
LQ_H = 8.6e-3           # Table I
R_OHM = 2.5             # Table I

SPEED = dict(zeta=0.707, wn=392.0, kp=0.393, ki=123.0)          # eq (7), docs/design.md
SPEED_HALF_UNITS = dict(zeta=0.0005, wn=0.5, kp=0.0005, ki=0.5)
CURRENT = dict(zeta=0.70, wn=1532.0, kp=16.06, ki=20200.0)      # eq (5), docs/design.md
CURRENT_HALF_UNITS = dict(zeta=0.005, wn=0.5, kp=0.005, ki=50.0)


def test_speed_pi_of_eq_7_from_its_second_order():
    zeta, wn, d = SPEED["zeta"], SPEED["wn"], SPEED_HALF_UNITS
    kp, ki = pi_from_second_order(zeta, wn, J_KG_M2, B_TUNED_NM_S)
    kp_tol = d["kp"] + 2 * J_KG_M2 * (wn * d["zeta"] + zeta * d["wn"])
    ki_tol = d["ki"] + 2 * wn * J_KG_M2 * d["wn"]
    assert abs(kp - SPEED["kp"]) <= kp_tol  # 0.3934 vs 0.393
    assert abs(ki - SPEED["ki"]) <= ki_tol  # 122.93 vs 123
    # The tolerance is tight enough to see B: leaving it out moves Kp by 0.05.
    assert kp_tol < B_TUNED_NM_S / 10


@pytest.mark.parametrize(
    ("printed", "half_units", "storage", "loss"),
    [(SPEED, SPEED_HALF_UNITS, J_KG_M2, B_TUNED_NM_S), (CURRENT, CURRENT_HALF_UNITS, LQ_H, R_OHM)],
    ids=["speed-eq7", "current-eq5"],
)
def test_second_order_of_the_papers_pis(printed, half_units, storage, loss):
    result = second_order_from_pi(printed["kp"], printed["ki"], storage, loss)
    assert isinstance(result, SecondOrder)
    wn, zeta = result.wn_rad_s, result.zeta
    wn_tol = half_units["wn"] + wn * half_units["ki"] / (2 * printed["ki"])
    zeta_tol = (half_units["zeta"] + half_units["kp"] / (2 * storage * wn)
                + zeta * half_units["ki"] / (2 * printed["ki"]))
    assert abs(wn - printed["wn"]) <= wn_tol
    assert abs(zeta - printed["zeta"]) <= zeta_tol


def test_current_pi_of_eq_5_from_its_second_order():
    zeta, wn, d = CURRENT["zeta"], CURRENT["wn"], CURRENT_HALF_UNITS
    kp, ki = pi_from_second_order(zeta, wn, LQ_H, R_OHM)
    assert abs(kp - CURRENT["kp"]) <= d["kp"] + 2 * LQ_H * (wn * d["zeta"] + zeta * d["wn"])
    assert abs(ki - CURRENT["ki"]) <= d["ki"] + 2 * wn * LQ_H * d["wn"]


def random_plants(n: int = 50):
    """(zeta, wn, storage, loss) with the requested damping above the plant's own."""
    rng = np.random.default_rng(392)
    for _ in range(n):
        storage = 10 ** rng.uniform(-5, -1)
        wn = 10 ** rng.uniform(1, 4)
        own = rng.uniform(0.0, 0.5)  # the plant's own damping loss / (2 storage wn)
        zeta = own + rng.uniform(0.05, 1.5)
        yield float(zeta), float(wn), float(storage), float(2 * storage * wn * own)


@pytest.mark.parametrize(("zeta", "wn", "storage", "loss"), list(random_plants()))
def test_round_trips(zeta, wn, storage, loss):
    kp, ki = pi_from_second_order(zeta, wn, storage, loss)
    back = second_order_from_pi(kp, ki, storage, loss)
    assert math.isclose(back.zeta, zeta, rel_tol=1e-12)
    assert math.isclose(back.wn_rad_s, wn, rel_tol=1e-12)
    kp2, ki2 = pi_from_second_order(back.zeta, back.wn_rad_s, storage, loss)
    # Kp = 2 zeta wn X - Y loses digits to cancellation when the plant's damping is close to zeta.
    assert math.isclose(kp2, kp, rel_tol=1e-12 * (1 + loss / kp))
    assert math.isclose(ki2, ki, rel_tol=1e-12)


def expected_poles(zeta: float, wn: float) -> np.ndarray:
    root = np.sqrt(complex(zeta**2 - 1.0))
    return np.sort_complex(np.array([-zeta * wn + wn * root, -zeta * wn - wn * root]))


CLOSED_LOOPS = [
    (0.707, 392.0, J_KG_M2, B_TUNED_NM_S),
    (0.707, 392.0, J_KG_M2, 5e-5),  # docs/design.md's B
    (0.70, 1532.0, LQ_H, R_OHM),
    (1.0, 100.0, J_KG_M2, 5e-5),    # critically damped: double real pole
    (2.0, 50.0, J_KG_M2, 5e-5),     # overdamped: two real poles
]


@pytest.mark.parametrize(("zeta", "wn", "storage", "loss"), CLOSED_LOOPS)
def test_tuned_closed_loop_has_the_requested_poles(zeta, wn, storage, loss):
    kp, ki = pi_from_second_order(zeta, wn, storage, loss)
    want = expected_poles(zeta, wn)
    # numpy.roots: eigenvalues of the companion matrix, accurate to ~eps * wn for simple roots
    # and ~sqrt(eps) * wn for the double root at zeta = 1.
    atol = (1e-7 if zeta == 1.0 else 1e-10) * wn
    got = np.sort_complex(np.roots([storage, loss + kp, ki]))
    assert np.allclose(got, want, rtol=0, atol=atol)
    # python-control: PI(s) = (Kp s + Ki) / s around the plant 1 / (X s + Y), unity feedback.
    loop = control.feedback(control.tf([kp, ki], [1.0, 0.0]) * control.tf([1.0], [storage, loss]), 1)
    assert np.allclose(np.sort_complex(control.poles(loop)), want, rtol=0, atol=atol)


@pytest.mark.parametrize(
    ("zeta", "wn", "storage", "loss"),
    [
        (0.05, 392.0, J_KG_M2, B_TUNED_NM_S),  # the plant's own zeta at 392 rad/s is 0.080
        (0.707, 40.0, J_KG_M2, B_TUNED_NM_S),  # own zeta 0.78 at 40 rad/s
        (0.5, 100.0, LQ_H, R_OHM),             # own zeta 1.45
    ],
)
def test_damping_below_the_plants_own_is_rejected(zeta, wn, storage, loss):
    assert zeta < loss / (2 * storage * wn)
    with pytest.raises(ValueError, match="more damped"):
        pi_from_second_order(zeta, wn, storage, loss)


@pytest.mark.parametrize(
    ("zeta", "wn", "storage", "loss"),
    [(0.0, 392.0, J_KG_M2, 0.0), (-0.7, 392.0, J_KG_M2, 0.0), (0.7, 0.0, J_KG_M2, 0.0),
     (0.7, 392.0, 0.0, 0.0), (0.7, 392.0, -J_KG_M2, 0.0), (0.7, 392.0, J_KG_M2, -1e-3)],
)
def test_non_physical_requests_are_rejected(zeta, wn, storage, loss):
    with pytest.raises(ValueError, match="zeta, wn and storage"):
        pi_from_second_order(zeta, wn, storage, loss)


@pytest.mark.parametrize(
    ("kp", "ki", "storage", "loss"),
    [(0.0, 123.0, J_KG_M2, 0.0), (0.393, 0.0, J_KG_M2, 0.0), (0.393, 123.0, 0.0, 0.0),
     (0.393, 123.0, J_KG_M2, -1e-3)],
)
def test_non_physical_gains_are_rejected(kp, ki, storage, loss):
    with pytest.raises(ValueError, match="kp, ki and storage"):
        second_order_from_pi(kp, ki, storage, loss)
