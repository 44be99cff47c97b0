"""Root-locus tuning of the paper's PI loops, in closed form (Espina et al. Sec. II).

Both loops are a first-order plant ``K / (tau s + 1)`` under a PI; with
``PI(s) = Kp + Ki/s`` the closed loop's characteristic polynomial is

* speed loop, plant eq (6) ``1 / (J s + B)``:  ``J s^2 + (B + Kp) s + Ki``
  (the denominator of eq (9));
* current loop, plant eq (4) ``1 / (L s + R)``: ``L s^2 + (R + Kp) s + Ki``.

Matching ``s^2 + 2 zeta wn s + wn^2`` (eq (8)) gives
``Kp = 2 zeta wn X - Y`` and ``Ki = wn^2 X`` with ``(X, Y) = (J, B)`` or
``(L, R)``. The paper's eq (7) gains (0.393, 123) come back from zeta = 0.707,
wn = 392 rad/s with Table I's J and the printed B = 0.05; eq (5)'s (16.06,
20200) from zeta = 0.70, wn = 1532 rad/s with Lq and R.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SecondOrder:
    zeta: float
    wn_rad_s: float


def pi_from_second_order(zeta: float, wn_rad_s: float, storage: float, loss: float) -> tuple[float, float]:
    """(Kp, Ki) placing the closed loop of ``1/(storage s + loss)`` at (zeta, wn).

    ``storage``/``loss`` are (J, B) for the speed loop, (L, R) for a current loop.
    Raises ValueError if the plant's own damping exceeds the requested one (Kp <= 0).
    """
    if not (zeta > 0 and wn_rad_s > 0 and storage > 0 and loss >= 0):  # also refuses nan
        raise ValueError("zeta, wn and storage must be > 0 and loss >= 0")
    kp = 2 * zeta * wn_rad_s * storage - loss
    if kp <= 0:
        raise ValueError(f"zeta={zeta}, wn={wn_rad_s} rad/s need Kp = {kp:.4g} <= 0: the plant alone is more damped")
    return kp, wn_rad_s**2 * storage


def second_order_from_pi(kp: float, ki: float, storage: float, loss: float) -> SecondOrder:
    """Inverse of :func:`pi_from_second_order`."""
    if not (kp > 0 and ki > 0 and storage > 0 and loss >= 0):
        raise ValueError("kp, ki and storage must be > 0 and loss >= 0")
    wn = math.sqrt(ki / storage)
    return SecondOrder(zeta=(loss + kp) / (2 * storage * wn), wn_rad_s=wn)


def pi_for_delayed_loop(zeta: float, storage: float, loss: float, delay_s: float,
                        third_pole_ratio: float = 1.0) -> tuple[float, float, float]:
    """(Kp, Ki, wn) for a sampled loop whose command arrives ``delay_s`` late.

    The delay is modelled as a first-order lag ``1 / (delay_s s + 1)`` in series
    with ``1 / (storage s + loss)``. For a sampled speed loop with d periods of
    command delay, ``delay_s = (d + 1/2) Ts``: the delay plus the zero-order
    hold's half period. The characteristic polynomial

        ``storage delay s^3 + (storage + loss delay) s^2 + (loss + Kp) s + Ki``

    is matched to ``storage delay (s + a wn)(s^2 + 2 zeta wn s + wn^2)`` with
    ``a = third_pole_ratio``. The s^2 coefficient fixes the bandwidth,
    ``wn = (1/delay + loss/storage) / (a + 2 zeta)``, so the faster the loop
    samples, the faster it may be tuned. Espina et al.'s continuous design
    (wn = 392 rad/s, eq (7)) is only reachable for delay_s < 1/(2.414 * 392) =
    1.06 ms; at 1 kHz with one period of delay (1.5 ms) this gives
    wn = 276 rad/s, Kp = 0.221, Ki = 25.3 for Table I's motor.
    """
    if not (zeta > 0 and storage > 0 and loss >= 0 and delay_s > 0 and third_pole_ratio > 0):
        raise ValueError("zeta, storage, delay_s and third_pole_ratio must be > 0 and loss >= 0")
    wn = (1.0 / delay_s + loss / storage) / (third_pole_ratio + 2.0 * zeta)
    scale = storage * delay_s
    kp = scale * wn**2 * (1.0 + 2.0 * zeta * third_pole_ratio) - loss
    if kp <= 0:
        raise ValueError(f"the plant's own damping exceeds the requested one (Kp = {kp:.4g})")
    return kp, scale * third_pole_ratio * wn**3, wn


def step_overshoot(loop: SecondOrder, zero_rad_s: float | None = None) -> tuple[float, float]:
    """(overshoot as a fraction of the step, peak time in s) of the linear step response of eq (8),
    ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``, or, given ``zero_rad_s`` = z, of the same loop with the zero of
    eq (9), ``wn^2 (s/z + 1) / (s^2 + 2 zeta wn s + wn^2)`` (z = Ki/Kp; eq (10)'s pre-filter removes it).

    With sigma = zeta wn and wd = wn sqrt(1 - zeta^2) the response is ``y = s(t) + s'(t)/z`` (s the
    zero-less step response), whose first peak is at ``wd t_p = atan2(wd, sigma - z)`` (pi without the
    zero: the textbook exp(-pi zeta / sqrt(1 - zeta^2))). An underdamped loop only (zeta < 1).
    """
    zeta, wn = loop.zeta, loop.wn_rad_s
    if not (0 < zeta < 1 and wn > 0) or (zero_rad_s is not None and not zero_rad_s > 0):
        raise ValueError(f"need 0 < zeta < 1, wn > 0 and a zero > 0, got {zeta}, {wn}, {zero_rad_s}")
    sigma, wd = zeta * wn, wn * math.sqrt(1.0 - zeta * zeta)
    theta = math.pi if zero_rad_s is None else math.atan2(wd, sigma - zero_rad_s)
    t_p = theta / wd
    decay = math.exp(-sigma * t_p)
    step = 1.0 - decay * (math.cos(theta) + sigma / wd * math.sin(theta))
    impulse = 0.0 if zero_rad_s is None else wn * wn / wd * decay * math.sin(theta) / zero_rad_s
    return step + impulse - 1.0, t_p
