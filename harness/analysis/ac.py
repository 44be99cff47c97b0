"""AC analysis of sampled signals: least-squares phasors, THD, windows, saturation and rollover events,
and the PR controller's responses (Ghoshal & John eq (10) and its realisation (11)-(13)).

Fundamentals and harmonics are least-squares fits of sines at known
frequencies (:func:`tone_phasors`): no FFT leakage for windows that are not a
whole number of samples a cycle (314 rad/s is 200.1 samples at 10 kHz).

A long run's columns (read from the trace's spill) are scanned a chunk at a
time (``*_chunked``, :func:`window_rows`): the same events and counts, exactly;
the fits read only their window's rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from harness.analysis.chunks import CHUNK_ROWS, Column, blocks, where_span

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


def tracking(t_s: np.ndarray, y: np.ndarray, reference: np.ndarray, omega_rad_s: float,
             harmonics: int) -> dict[str, float]:
    """How ``y`` tracks ``reference`` at ``omega_rad_s`` (Ghoshal and John Fig. 13): the fundamentals'
    amplitudes (``reference_amplitude``, ``amplitude``), ``y``'s THD over harmonics 2..``harmonics``
    (``thd_pct``), and its fundamental's amplitude and phase errors (``amplitude_error_pct``,
    ``phase_error_deg``, left out for a zero reference). Pass whole cycles."""
    fitted = harmonic_phasors(t_s, y, omega_rad_s, harmonics)
    wanted = harmonic_phasors(t_s, reference, omega_rad_s, 1)[0]
    found = {"reference_amplitude": float(abs(wanted)), "amplitude": float(abs(fitted[0])),
             "thd_pct": 100 * thd(fitted)}
    if abs(wanted):
        found.update(amplitude_error_pct=100 * (abs(fitted[0]) - abs(wanted)) / abs(wanted),
                     phase_error_deg=math.degrees(np.angle(fitted[0] / wanted)))
    return found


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


def window_rows(condition: Callable[[np.ndarray], np.ndarray], t_s: Column,
                rows: int = CHUNK_ROWS) -> tuple[slice, np.ndarray]:
    """The rows of a long ``t_s`` where ``condition(t)`` holds, as (the slice from the first to the last,
    the condition within it): ``column[s][mask]`` is ``column[condition(t_s)]``, with only the slice read."""
    span = where_span(condition, t_s, rows=rows)
    if span is None:
        return slice(0, 0), np.zeros(0, dtype=bool)
    rows_slice = slice(span[0], span[1])
    return rows_slice, condition(np.asarray(t_s[rows_slice]))


def analysis_window_rows(t_s: Column, omega_rad_s: float, cycles: int, end_s: float | None,
                         rows: int = CHUNK_ROWS) -> tuple[slice, np.ndarray] | None:
    """:func:`analysis_window` of a long ``t_s`` as :func:`window_rows` (memory: the window, which the
    scenario's cycles set, not the run's length); None if the run is shorter."""
    end_s = float(t_s[len(t_s) - 1:][0]) if end_s is None else end_s
    start_s = end_s - cycles * 2 * math.pi / omega_rad_s
    if start_s < -TIME_TOLERANCE_S:
        return None
    return window_rows(lambda t: (t >= start_s - TIME_TOLERANCE_S) & (t <= end_s + TIME_TOLERANCE_S), t_s, rows)


def count_rollovers_chunked(y: Column, span: float, rows: int = CHUNK_ROWS) -> tuple[int, int | None]:
    """:func:`count_rollovers` of the finite samples of a long ``y``, a chunk at a time: the jumps, and the
    row of ``y`` (not the index among the finite samples) after the first one."""
    count, first = 0, None
    previous = np.empty(0)
    for begin, (block,) in blocks(y, rows=rows):
        answered = np.flatnonzero(np.isfinite(block))
        values = np.concatenate([previous, block[answered]])
        jumps = np.flatnonzero(np.abs(np.diff(values)) > span / 2) + 1 - previous.size
        count += jumps.size
        if first is None and jumps.size:
            first = begin + int(answered[jumps[0]])
        previous = values[-1:]
    return count, first


def saturation_exit_chunked(t_s: Column, saturated: Column, event_s: float, rows: int = CHUNK_ROWS) -> float:
    """:func:`saturation_exit_s` of long columns, a chunk at a time."""
    after = where_span(lambda t: t >= event_s - TIME_TOLERANCE_S, t_s, rows=rows)
    if after is None or after[0] == 0:
        return math.nan
    if saturated[after[0] - 1:after[0]][0] != 1:
        return 0.0
    inside = where_span(lambda t, flags: (t >= event_s - TIME_TOLERANCE_S) & (flags == 0), t_s, saturated,
                        start=after[0], rows=rows)
    return float(t_s[inside[0]:inside[0] + 1][0] - t_s[after[0]:after[0] + 1][0]) if inside else math.nan


def saturation_end_chunked(t_s: Column, saturated: Column, period_s: float, event_s: float,
                           rows: int = CHUNK_ROWS) -> float:
    """:func:`saturation_end_s` of long columns, a chunk at a time."""
    after = where_span(lambda t: t >= event_s - TIME_TOLERANCE_S, t_s, rows=rows)
    if after is None:
        return math.nan
    hit = where_span(lambda t, flags: (t >= event_s - TIME_TOLERANCE_S) & (flags == 1), t_s, saturated,
                     start=after[0], rows=rows)
    if hit is None:
        return 0.0
    last = hit[1] - 1
    if last == len(t_s) - 1:
        return math.nan
    return float(t_s[last:last + 1][0] + period_s - t_s[after[0]:after[0] + 1][0])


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
