"""AC analysis of sampled signals: least-squares phasors, THD, windows, saturation and rollover events,
and the PR controller's responses (Ghoshal & John eq (10) and its realisation (11)-(13)).

Fundamentals and harmonics are least-squares fits of sines at known
frequencies (:func:`tone_phasors`): no FFT leakage for windows that are not a
whole number of samples a cycle (314 rad/s is 200.1 samples at 10 kHz).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

TIME_TOLERANCE_S = 1e-12   # tick times are k * T in floating point


def tone_phasors(t_s: np.ndarray, x: np.ndarray, omegas_rad_s: Sequence[float]) -> np.ndarray:
    """Least-squares phasors X_i (peak, complex) of x = c + sum_i |X_i| sin(w_i t + arg X_i)."""
    angle = np.outer(t_s, omegas_rad_s)
    basis = np.column_stack([np.ones_like(t_s), np.sin(angle), np.cos(angle)])
    coefficients, *_ = np.linalg.lstsq(basis, x, rcond=None)
    n = len(omegas_rad_s)
    return coefficients[1:1 + n] + 1j * coefficients[1 + n:]


def harmonic_phasors(t_s: np.ndarray, x: np.ndarray, omega_rad_s: float, harmonics: int) -> np.ndarray:
    """Phasors of harmonics 1..``harmonics`` of ``omega_rad_s`` (:func:`tone_phasors`)."""
    return tone_phasors(t_s, x, omega_rad_s * np.arange(1, harmonics + 1))


def thd(phasors: np.ndarray) -> float:
    """sqrt(sum of harmonics 2..H squared) / fundamental; NaN for a zero fundamental."""
    fundamental = abs(phasors[0])
    return math.nan if fundamental == 0 else float(np.sqrt(np.sum(np.abs(phasors[1:]) ** 2)) / fundamental)


def analysis_window(t_s: np.ndarray, omega_rad_s: float, cycles: int, end_s: float | None) -> np.ndarray | None:
    """The samples of the last ``cycles`` whole cycles before ``end_s`` (or the end); None if the run is shorter."""
    end_s = t_s[-1] if end_s is None else end_s
    start_s = end_s - cycles * 2 * math.pi / omega_rad_s
    if start_s < -TIME_TOLERANCE_S:
        return None
    return (t_s >= start_s - TIME_TOLERANCE_S) & (t_s <= end_s + TIME_TOLERANCE_S)


def count_rollovers(y: np.ndarray, span: float) -> tuple[int, int | None]:
    """Jumps of more than half a word's span between samples (a wrap), and the first one's index."""
    jumps = np.flatnonzero(np.abs(np.diff(y)) > span / 2) + 1
    return len(jumps), (int(jumps[0]) if len(jumps) else None)


def saturation_exit_s(t_s: np.ndarray, saturated: np.ndarray, event_s: float) -> float:
    """Time from ``event_s`` until the output is first inside its limits (0 if it was inside just before;
    NaN if it never comes inside). A wrap from one rail to the other is not an exit."""
    after = np.flatnonzero(t_s >= event_s - TIME_TOLERANCE_S)
    if not len(after) or after[0] == 0:
        return math.nan
    if saturated[after[0] - 1] != 1:
        return 0.0
    inside = after[saturated[after] == 0]
    return float(t_s[inside[0]] - t_s[after[0]]) if len(inside) else math.nan


def saturation_end_s(t_s: np.ndarray, saturated: np.ndarray, period_s: float, event_s: float) -> float:
    """Time from ``event_s`` until the output's last saturated period ends (NaN if still saturated at the end)."""
    after = np.flatnonzero(t_s >= event_s - TIME_TOLERANCE_S)
    if not len(after):
        return math.nan
    hit = after[saturated[after] == 1]
    if not len(hit):
        return 0.0
    if hit[-1] == len(t_s) - 1:
        return math.nan
    return float(t_s[hit[-1]] + period_s - t_s[after[0]])


def pr_response(omega_rad_s: np.ndarray | float, kp: float, ki_per_s: float, resonant_rad_s: float,
                period_s: float | None = None, w_t: float | None = None) -> np.ndarray:
    """e -> y of the PR controller at ``omega_rad_s``: eq (10) if ``period_s`` is None, else the exact
    response of the realisation (11)-(13) as the bench samples it (y at sample n = Kp e[n] + p[n+1]):
    Kp + Ki T z (z - 1) / (z^2 - (2 - (w T)^2) z + 1). ``w_t``: the coefficient w T as the
    controller holds it (quantised in fixed point)."""
    omega = np.asarray(omega_rad_s, dtype=float)
    if period_s is None:
        s = 1j * omega
        return kp + ki_per_s * s / (s ** 2 + resonant_rad_s ** 2)
    b = resonant_rad_s * period_s if w_t is None else w_t
    z = np.exp(1j * omega * period_s)
    return kp + ki_per_s * period_s * z * (z - 1) / (z ** 2 - (2 - b ** 2) * z + 1)


def discrete_resonance_rad_s(w_t: float, period_s: float) -> float:
    """Where the realisation (11)-(13) resonates: the poles at exp(+-j w_d T), cos(w_d T) = 1 - (w T)^2 / 2."""
    return math.acos(1 - w_t ** 2 / 2) / period_s
