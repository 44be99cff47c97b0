"""Step-response scores of a sampled signal.

The scores are those Espina et al. use to compare anti-windup strategies for
the PMSM speed loop (Tables II and III: t_r, t_p, M_p, t_s(0.5 %)), measured
from the step's start value and start time so that steps from a non-zero
value and negative steps are scored with the same code:

=================  ===============  ==========================================
score              unit             paper / definition
=================  ===============  ==========================================
rise_time_s        s                t_r; the paper's t_r is 0-100 % (Ogata's
                                    definition for underdamped responses):
                                    ``rise_time_limits=(0.0, 1.0)``
peak_time_s        s                t_p, measured from the step start time
peak_value         signal unit      value of the extremum in the step's
                                    direction
overshoot          signal unit      M_p: the paper's M_p is this absolute
                                    overshoot in rad/s, not a percentage
overshoot_pct      %                overshoot / abs(final - start) * 100
settling_time_s    s                t_s(0.5 %): ``settling_band=0.005`` on the
                                    ``"final_value"`` basis (the default)
steady_state_error signal unit      target - last sample (whatever the final value)
iae                signal unit * s  integral of abs(reference - y) dt
=================  ===============  ==========================================

Crossing instants (rise limits, settling band edge) are interpolated linearly
between samples. python-control's ``step_info`` takes sample instants without
interpolation (the first sample at or beyond a level, the first sample after
the last one outside the band), so the two agree within one sample period;
peak time and overshoot use the extreme sample in both.

The response to a step disturbance (a load step under a constant reference)
is scored by :func:`score_disturbance`: its largest deviation from the
reference (a load step's speed dip), when it comes, and its recovery time back
into a band around the reference (:class:`DisturbanceScores`).

Long columns (a run longer than the trace's ring, read back from disk) are
scored a chunk at a time (``*_chunked``, with :mod:`harness.analysis.chunks`):
extrema, crossings and counts are exactly the whole-array ones; sums differ
from numpy's pairwise sum of the whole array by rounding only, within
:func:`~harness.analysis.chunks.chunked_sum_bound`, and up to one chunk they
are the same sum.

Reference: A. Espina, A. Arias, J. Balcells, C. Ortega, "Speed anti-windup PI
strategies review for field oriented control of permanent magnet synchronous
machines", Tables II and III.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from collections.abc import Callable
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from harness.analysis.chunks import CHUNK_ROWS, Column, blocks, median_period_s, where_span

__all__ = [
    "DisturbanceScores",
    "SettlingBandBasis",
    "StepScoreSettings",
    "StepScores",
    "peak_abs",
    "score_disturbance",
    "score_disturbance_chunked",
    "score_step",
    "score_step_chunked",
    "time_where",
    "time_where_chunked",
]

SettlingBandBasis = Literal["final_value", "step"]
_SETTLING_BAND_BASES: tuple[str, ...] = get_args(SettlingBandBasis)


@dataclass(frozen=True)
class StepScoreSettings:
    """Definitions behind the step scores.

    =====================  ========  =============================================
    field                  unit      meaning (default and source)
    =====================  ========  =============================================
    rise_time_limits       fraction  (lo, hi) of the step between which the rise
                                     time is measured; (0.1, 0.9) by default, as
                                     python-control's ``step_info``; (0.0, 1.0)
                                     is the paper's t_r (Espina et al. Table II)
    settling_band          fraction  half-width of the settling band; 0.005 is the
                                     paper's t_s(0.5 %) (Espina et al. Table II)
    settling_band_basis    -         ``"final_value"``: band = settling_band *
                                     abs(final value), as the paper and
                                     ``step_info``; ``"step"``: band =
                                     settling_band * abs(final - start),
                                     the one to use for steps to (nearly)
                                     zero, where the first band vanishes
    =====================  ========  =============================================

    Raises:
        ValueError: unless 0 <= lo < hi <= 1, settling_band is finite and > 0,
            and settling_band_basis is one of the allowed values.
    """

    rise_time_limits: tuple[float, float] = (0.1, 0.9)
    settling_band: float = 0.005
    settling_band_basis: SettlingBandBasis = "final_value"

    def __post_init__(self) -> None:
        try:
            lo, hi = (float(limit) for limit in self.rise_time_limits)
        except (TypeError, ValueError) as err:
            raise ValueError(
                "rise_time_limits must be a pair (lo, hi) of fractions of the step,"
                f" got {self.rise_time_limits!r}"
            ) from err
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(
                f"rise_time_limits must satisfy 0 <= lo < hi <= 1, got {self.rise_time_limits!r}"
            )
        object.__setattr__(self, "rise_time_limits", (lo, hi))
        try:
            band = float(self.settling_band)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"settling_band must be a fraction > 0, got {self.settling_band!r}"
            ) from err
        if not (math.isfinite(band) and band > 0.0):
            raise ValueError(f"settling_band must be a finite fraction > 0, got {self.settling_band!r}")
        object.__setattr__(self, "settling_band", band)
        if self.settling_band_basis not in _SETTLING_BAND_BASES:
            allowed = ", ".join(repr(basis) for basis in _SETTLING_BAND_BASES)
            raise ValueError(
                f"settling_band_basis must be one of {allowed}, got {self.settling_band_basis!r}"
            )


@dataclass(frozen=True)
class StepScores:
    """Scores of one step response; nan where a score is undefined.

    ==================  ===============  =========================================
    field               unit             meaning
    ==================  ===============  =========================================
    rise_time_s         s                lower to upper rise-limit crossing (t_r);
                                         nan if the upper limit is never reached
    peak_time_s         s                extremum in the step's direction, from
                                         the step start time (t_p)
    peak_value          signal unit      signal value at the peak
    overshoot           signal unit      peak beyond the final value, >= 0 (M_p,
                                         in rad/s for a speed signal)
    overshoot_pct       %                overshoot / abs(final - start) * 100
    settling_time_s     s                step start to the last entry into the
                                         band for good (t_s); 0 if no scored
                                         sample is outside the band; nan if the
                                         last sample is outside it
    steady_state_error  signal unit      target_value - the last sample
    iae                 signal unit * s  integral of abs(reference - y) dt from
                                         the first scored sample (trapezoidal)
    final_value         signal unit      value the step settles to
    start_value         signal unit      value the step starts from
    ==================  ===============  =========================================

    With a zero step (final == start) the direction is undefined: rise, peak,
    overshoot and settling scores are nan.
    """

    rise_time_s: float
    peak_time_s: float
    peak_value: float
    overshoot: float
    overshoot_pct: float
    settling_time_s: float
    steady_state_error: float
    iae: float
    final_value: float
    start_value: float

    def as_dict(self) -> dict[str, float]:
        """The scores keyed by field name."""
        return {field.name: getattr(self, field.name) for field in fields(self)}


def score_step(
    t_s: ArrayLike,
    y: ArrayLike,
    *,
    step_time_s: float,
    start_value: float,
    target_value: float,
    reference: ArrayLike | None = None,
    final_value: float | None = None,
    settings: StepScoreSettings = StepScoreSettings(),
) -> StepScores:
    """Score the response ``y(t_s)`` to a step applied at ``step_time_s``.

    Only samples with ``t_s >= step_time_s`` are scored. Levels are fractions
    of the step ``final_value - start_value`` and its sign is the step's
    direction: for a negative step the rise limits are crossed downwards, the
    peak is the minimum and the overshoot lies below the final value. The
    defaults measure t_r (10-90 %), t_p, M_p and t_s(0.5 %) of Espina et al.
    Tables II and III; pass ``StepScoreSettings(rise_time_limits=(0.0, 1.0))``
    for the paper's 0-100 % t_r. A lower rise limit of 0.0 is the step start
    time itself.

    Crossings are interpolated linearly between samples; python-control's
    ``step_info`` uses sample instants, so for a zero-start response scored
    from its first sample the two agree within one sample period.

    Args:
        t_s: sample instants in seconds, strictly increasing.
        y: signal samples, same length as ``t_s``, all finite.
        step_time_s: instant of the step in seconds.
        start_value: signal value before the step.
        target_value: value the step commands; the steady-state error is
            measured from it and it is the IAE reference by default.
        reference: IAE reference samples, same length as ``t_s``.
        final_value: value the response settles to; the last sample by
            default, like ``step_info`` for time-series data.
        settings: rise limits and settling band.

    Returns:
        The scores; undefined ones are nan (see `StepScores`).

    Raises:
        ValueError: malformed input: ``t_s`` and ``y`` (or ``reference``) of
            different lengths, ``t_s`` not strictly increasing, non-finite
            samples or scalars, or fewer than 2 samples at or after the step.
    """
    t_all = _time_vector(t_s, "t_s")
    y_all = _samples_like(t_all, y, "y")
    step_time_s = _finite_scalar(step_time_s, "step_time_s")
    start_value = _finite_scalar(start_value, "start_value")
    target_value = _finite_scalar(target_value, "target_value")
    scored = t_all >= step_time_s
    n_scored = int(np.count_nonzero(scored))
    if n_scored < 2:
        raise ValueError(
            f"score_step needs at least 2 samples at or after step_time_s={step_time_s!r}, got {n_scored}"
        )
    t = t_all[scored]
    y_step = y_all[scored]
    ref = target_value if reference is None else _samples_like(t_all, reference, "reference")[scored]
    y_final = float(y_step[-1]) if final_value is None else _finite_scalar(final_value, "final_value")

    iae = _trapezoid(np.abs(ref - y_step), t)
    step = y_final - start_value
    nan = math.nan
    if step == 0.0:
        return StepScores(
            rise_time_s=nan,
            peak_time_s=nan,
            peak_value=nan,
            overshoot=nan,
            overshoot_pct=nan,
            settling_time_s=nan,
            steady_state_error=target_value - float(y_step[-1]),
            iae=iae,
            final_value=y_final,
            start_value=start_value,
        )
    direction = math.copysign(1.0, step)

    lo, hi = settings.rise_time_limits
    t_lo = step_time_s if lo == 0.0 else _first_crossing(t, y_step, start_value + lo * step, direction)
    t_hi = _first_crossing(t, y_step, start_value + hi * step, direction)

    k_peak = int(np.argmax(direction * y_step))
    peak_value = float(y_step[k_peak])
    overshoot = max(0.0, direction * (peak_value - y_final))

    basis = y_final if settings.settling_band_basis == "final_value" else step
    band = settings.settling_band * abs(basis)

    return StepScores(
        rise_time_s=t_hi - t_lo,
        peak_time_s=float(t[k_peak]) - step_time_s,
        peak_value=peak_value,
        overshoot=overshoot,
        overshoot_pct=100.0 * overshoot / abs(step),
        settling_time_s=_settling_instant(t, y_step, y_final, band, step_time_s) - step_time_s,
        steady_state_error=target_value - float(y_step[-1]),
        iae=iae,
        final_value=y_final,
        start_value=start_value,
    )


@dataclass(frozen=True)
class DisturbanceScores:
    """Scores of the response to a step disturbance (a load step) under a held reference; nan where
    undefined.

    ==================  ===============  =========================================
    field               unit             meaning
    ==================  ===============  =========================================
    dip                 signal unit      the largest deviation abs(reference - y)
                                         from the event on (a load step's speed
                                         dip; above the reference for a load
                                         removed)
    dip_time_s          s                its instant, from the event (the first
                                         sample of the largest deviation)
    dip_value           signal unit      y at that instant
    recovery_time_s     s                the event to the last entry, for good,
                                         into the band abs(reference - y) <=
                                         ``band`` (interpolated between samples
                                         as the settling time is); 0 if no
                                         sample leaves the band; nan if the last
                                         sample is outside it, or the band is 0
    band                signal unit      that band's half-width
    iae                 signal unit * s  integral of abs(reference - y) dt from
                                         the first scored sample (trapezoidal)
    ==================  ===============  =========================================
    """

    dip: float
    dip_time_s: float
    dip_value: float
    recovery_time_s: float
    band: float
    iae: float

    def as_dict(self) -> dict[str, float]:
        """The scores keyed by field name."""
        return {field.name: getattr(self, field.name) for field in fields(self)}


def score_disturbance(t_s: ArrayLike, y: ArrayLike, reference: ArrayLike, *, event_time_s: float,
                      band: float) -> DisturbanceScores:
    """Score the response ``y(t_s)`` to a disturbance applied at ``event_time_s`` under ``reference``.

    Only samples with ``t_s >= event_time_s`` are scored (as :func:`score_step`'s). ``band``: the
    recovery band's half-width, in the signal's unit (>= 0; 0 leaves the recovery time undefined).

    Raises:
        ValueError: as :func:`score_step` (lengths, instants, non-finite samples, fewer than 2 samples at
            or after the event), or a band that is negative or not finite.
    """
    t_all = _time_vector(t_s, "t_s")
    y_all = _samples_like(t_all, y, "y")
    ref_all = _samples_like(t_all, reference, "reference")
    event_time_s = _finite_scalar(event_time_s, "event_time_s")
    band = _band(band)
    scored = t_all >= event_time_s
    n_scored = int(np.count_nonzero(scored))
    if n_scored < 2:
        raise ValueError(f"score_disturbance needs at least 2 samples at or after event_time_s={event_time_s!r}, "
                         f"got {n_scored}")
    t, y_event, error = t_all[scored], y_all[scored], ref_all[scored] - y_all[scored]
    deviation = np.abs(error)
    k = int(np.argmax(deviation))
    if band <= 0.0:
        recovered_s = math.nan
    else:
        outside = np.flatnonzero(deviation > band)
        recovered_s = (event_time_s if outside.size == 0 else math.nan if outside[-1] == t.size - 1
                       else _band_entry(t[outside[-1]:outside[-1] + 2], error[outside[-1]:outside[-1] + 2], band))
    return DisturbanceScores(dip=float(deviation[k]), dip_time_s=float(t[k]) - event_time_s,
                             dip_value=float(y_event[k]), recovery_time_s=recovered_s - event_time_s, band=band,
                             iae=_trapezoid(deviation, t))


def score_disturbance_chunked(t_s: Column, y: Column, reference: Column, *, event_time_s: float, band: float,
                              rows: int = CHUNK_ROWS) -> DisturbanceScores:
    """:func:`score_disturbance` of long columns, ``rows`` at a time (as :func:`score_step_chunked`):
    every score but ``iae`` to the last bit; ``iae`` the same trapezoidal sum added a chunk at a time
    (within :func:`chunked_sum_bound`, equal up to ``rows`` scored rows).

    Raises:
        ValueError: as :func:`score_disturbance`.
    """
    length = len(t_s)
    for name, column in (("y", y), ("reference", reference)):
        if len(column) != length:
            raise ValueError(f"{name} must have the length of t_s ({length}), got shape ({len(column)},)")
    _check_instants(t_s, 0, "t_s", rows)
    for name, column in (("y", y), ("reference", reference)):
        if not all(np.all(np.isfinite(block)) for _, (block,) in blocks(column, rows=rows)):
            raise ValueError(f"{name} must be finite (no NaN or inf)")
    event_time_s = _finite_scalar(event_time_s, "event_time_s")
    band = _band(band)
    scored = where_span(lambda t: t >= event_time_s, t_s, rows=rows)
    first, n_scored = (scored[0], scored[2]) if scored else (length, 0)
    if n_scored < 2:
        raise ValueError(f"score_disturbance needs at least 2 samples at or after event_time_s={event_time_s!r}, "
                         f"got {n_scored}")
    partials = []
    dip_row, dip = -1, -math.inf
    last_outside = -1
    previous: tuple[NDArray[np.float64], ...] = (np.empty(0),) * 2
    for begin, (t, y_block, ref) in blocks(t_s, y, reference, start=first, rows=rows):
        deviation = np.abs(ref - y_block)
        f, t_joined = np.concatenate([previous[1], deviation]), np.concatenate([previous[0], t])
        partials.append(np.sum((f[1:] + f[:-1]) * np.diff(t_joined)))
        k = int(np.argmax(deviation))
        if deviation[k] > dip:
            dip_row, dip = begin + k, float(deviation[k])
        outside = np.flatnonzero(deviation > band)
        last_outside = begin + int(outside[-1]) if outside.size else last_outside
        previous = (t[-1:], deviation[-1:])
    iae = float(0.5 * (math.fsum(partials) if len(partials) > 1 else partials[0]))
    if band <= 0.0 or last_outside == length - 1:
        recovered_s = math.nan
    elif last_outside < 0:
        recovered_s = event_time_s
    else:
        pair = slice(last_outside, last_outside + 2)
        recovered_s = _band_entry(t_s[pair], reference[pair] - y[pair], band)
    return DisturbanceScores(dip=dip, dip_time_s=float(t_s[dip_row:dip_row + 1][0]) - event_time_s,
                             dip_value=float(y[dip_row:dip_row + 1][0]), recovery_time_s=recovered_s - event_time_s,
                             band=band, iae=iae)


def _band(band: float) -> float:
    value = float(band)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"band must be a finite half-width >= 0, got {band!r}")
    return value


def _band_entry(t: NDArray[np.float64], error: NDArray[np.float64], band: float) -> float:
    """The instant, between the two samples of ``t``, at which ``error`` comes back to +-``band`` (its first
    sample outside the band, its second inside), interpolated linearly."""
    edge = math.copysign(band, error[0])
    fraction = (edge - error[0]) / (error[1] - error[0])
    return float(t[0] + fraction * (t[1] - t[0]))


def time_where(t_s: ArrayLike, mask: ArrayLike) -> float:
    """Total time in seconds during which ``mask`` is true.

    Each sample holds until the next one (zero-order hold); the last sample
    holds for the median sample period.

    Raises:
        ValueError: ``mask`` not boolean or not the length of ``t_s``, fewer
            than 2 samples, or ``t_s`` not strictly increasing.
    """
    t = _time_vector(t_s, "t_s")
    held = np.asarray(mask)
    if held.dtype != np.bool_:
        raise ValueError(f"mask must be a boolean array, got dtype {held.dtype}")
    if held.shape != t.shape:
        raise ValueError(f"mask must have the shape of t_s {t.shape}, got {held.shape}")
    if t.size < 2:
        raise ValueError(f"time_where needs at least 2 samples to know the sample period, got {t.size}")
    dt = np.diff(t)
    hold_s = np.append(dt, np.median(dt))
    return float(hold_s[held].sum())


def peak_abs(y: ArrayLike) -> float:
    """Largest absolute value of ``y``, in the signal's unit.

    Raises:
        ValueError: ``y`` empty or not all finite.
    """
    values = np.asarray(y, dtype=float)
    if values.size == 0:
        raise ValueError("peak_abs needs at least one sample")
    if not np.all(np.isfinite(values)):
        raise ValueError("y must be finite (no NaN or inf)")
    return float(np.max(np.abs(values)))


# --- Long columns, a chunk at a time -------------------------------------------------------------------


def _check_instants(t_s: Column, start: int, name: str, rows: int) -> None:
    """:func:`_time_vector`'s check of rows [start, end), a chunk at a time."""
    previous = -math.inf
    for _, (t,) in blocks(t_s, start=start, rows=rows):
        if not (np.all(np.diff(t) > 0.0) and np.all(np.isfinite(t)) and t[0] > previous):
            raise ValueError(f"{name} must be finite and strictly increasing")
        previous = t[-1]


def time_where_chunked(t_s: Column, values: Column, predicate: Callable[[NDArray[np.float64]], NDArray[np.bool_]],
                       *, start: int = 0, hold_last_s: float | None = None, rows: int = CHUNK_ROWS) -> float:
    """:func:`time_where` of ``t_s[start:]`` and the mask ``predicate(values[start:])``, a chunk of ``rows``
    at a time; ``hold_last_s``: :func:`median_period_s` of the same rows if already known.

    Bit for bit :func:`time_where`'s up to ``rows`` rows; beyond, its sum is a chunked one
    (:func:`chunked_sum_bound`).

    Raises:
        ValueError: as :func:`time_where`.
    """
    if len(values) != len(t_s):
        raise ValueError(f"mask must have the shape of t_s ({len(t_s) - start},), got ({len(values) - start},)")
    if len(t_s) - start < 2:
        raise ValueError(f"time_where needs at least 2 samples to know the sample period, got {len(t_s) - start}")
    _check_instants(t_s, start, "t_s", rows)
    hold_last_s = median_period_s(t_s, start, rows) if hold_last_s is None else hold_last_s
    partials = []
    previous_t: NDArray[np.float64] = np.empty(0)
    previous_held: NDArray[np.bool_] = np.empty(0, dtype=bool)
    for begin, (t, value) in blocks(t_s, values, start=start, rows=rows):
        held = predicate(value)
        if held.dtype != np.bool_:
            raise ValueError(f"mask must be a boolean array, got dtype {held.dtype}")
        # the holds of this block's rows but its last, whose hold is the next row's instant minus its own
        dt = np.diff(np.concatenate([previous_t, t]))
        terms = dt[np.concatenate([previous_held, held[:-1]])]
        if begin + t.size == len(t_s) and held[-1]:
            terms = np.append(terms, hold_last_s)
        partials.append(np.sum(terms))
        previous_t, previous_held = t[-1:], held[-1:]
    return math.fsum(partials) if len(partials) > 1 else float(partials[0])


def score_step_chunked(
    t_s: Column,
    y: Column,
    *,
    step_time_s: float,
    start_value: float,
    target_value: float,
    reference: Column | None = None,
    final_value: float | None = None,
    settings: StepScoreSettings = StepScoreSettings(),
    rows: int = CHUNK_ROWS,
) -> StepScores:
    """:func:`score_step` of long columns, ``rows`` at a time: two passes over the columns (a check, and
    the scores) and memory for a few chunks, whatever their length.

    Every score but ``iae`` is the one :func:`score_step` gives, to the last bit (extrema, crossings and
    the settling instant are found row by row, with the row before a chunk carried over). ``iae`` is the
    same trapezoidal sum added a chunk at a time: within :func:`chunked_sum_bound` of the whole-array sum,
    equal to it for up to ``rows`` scored rows.

    Raises:
        ValueError: as :func:`score_step`.
    """
    length = len(t_s)
    if len(y) != length:
        raise ValueError(f"y must have the length of t_s ({length}), got shape ({len(y)},)")
    if reference is not None and len(reference) != length:
        raise ValueError(f"reference must have the length of t_s ({length}), got shape ({len(reference)},)")
    _check_instants(t_s, 0, "t_s", rows)
    for name, column in (("y", y), ("reference", reference)):
        if column is not None and not all(np.all(np.isfinite(block)) for _, (block,) in blocks(column, rows=rows)):
            raise ValueError(f"{name} must be finite (no NaN or inf)")
    step_time_s = _finite_scalar(step_time_s, "step_time_s")
    start_value = _finite_scalar(start_value, "start_value")
    target_value = _finite_scalar(target_value, "target_value")
    scored = where_span(lambda t: t >= step_time_s, t_s, rows=rows)
    first, n_scored = (scored[0], scored[2]) if scored else (length, 0)
    if n_scored < 2:
        raise ValueError(
            f"score_step needs at least 2 samples at or after step_time_s={step_time_s!r}, got {n_scored}"
        )
    y_last = float(y[length - 1:length][0])
    y_final = y_last if final_value is None else _finite_scalar(final_value, "final_value")
    step = y_final - start_value
    direction = math.copysign(1.0, step)
    lo, hi = settings.rise_time_limits
    basis = y_final if settings.settling_band_basis == "final_value" else step
    band = settings.settling_band * abs(basis)
    levels = {"lo": start_value + lo * step, "hi": start_value + hi * step}
    crossings = {"lo": step_time_s if lo == 0.0 else None, "hi": None}

    partials = []
    peak_row, peak_score = -1, -math.inf
    last_outside = -1
    previous: tuple[NDArray[np.float64], ...] = (np.empty(0),) * 3
    sources = (t_s, y) if reference is None else (t_s, y, reference)
    for begin, block in blocks(*sources, start=first, rows=rows):
        t, y_step = block[0], block[1]
        ref = target_value if reference is None else block[2]
        error = np.abs(ref - y_step)
        # the trapezoid from the previous block's last row to this block's first is this block's
        f, t_joined = np.concatenate([previous[2], error]), np.concatenate([previous[0], t])
        partials.append(np.sum((f[1:] + f[:-1]) * np.diff(t_joined)))
        if step != 0.0:
            y_joined = np.concatenate([previous[1], y_step])
            for name, level in levels.items():
                if crossings[name] is None:
                    crossings[name] = _first_crossing_after(t_joined, y_joined, level, direction, len(previous[0]))
            k = int(np.argmax(direction * y_step))
            if direction * y_step[k] > peak_score:
                peak_row, peak_score = begin + k, direction * y_step[k]
            outside = np.flatnonzero(np.abs(y_step - y_final) > band)
            last_outside = begin + int(outside[-1]) if outside.size else last_outside
        previous = (t[-1:], y_step[-1:], error[-1:])
    iae = float(0.5 * (math.fsum(partials) if len(partials) > 1 else partials[0]))

    nan = math.nan
    if step == 0.0:
        return StepScores(
            rise_time_s=nan, peak_time_s=nan, peak_value=nan, overshoot=nan, overshoot_pct=nan,
            settling_time_s=nan, steady_state_error=target_value - y_last, iae=iae, final_value=y_final,
            start_value=start_value,
        )
    t_lo, t_hi = (nan if crossings[name] is None else crossings[name] for name in ("lo", "hi"))
    peak_value = float(y[peak_row:peak_row + 1][0])
    overshoot = max(0.0, direction * (peak_value - y_final))
    if band <= 0.0 or last_outside == length - 1:
        settling_s = nan
    elif last_outside < 0:
        settling_s = step_time_s
    else:
        t_pair, y_pair = t_s[last_outside:last_outside + 2], y[last_outside:last_outside + 2]
        edge = y_final + math.copysign(band, y_pair[0] - y_final)
        fraction = (edge - y_pair[0]) / (y_pair[1] - y_pair[0])
        settling_s = float(t_pair[0] + fraction * (t_pair[1] - t_pair[0]))
    return StepScores(
        rise_time_s=t_hi - t_lo,
        peak_time_s=float(t_s[peak_row:peak_row + 1][0]) - step_time_s,
        peak_value=peak_value,
        overshoot=overshoot,
        overshoot_pct=100.0 * overshoot / abs(step),
        settling_time_s=settling_s - step_time_s,
        steady_state_error=target_value - y_last,
        iae=iae,
        final_value=y_final,
        start_value=start_value,
    )


def _first_crossing_after(t: NDArray[np.float64], y: NDArray[np.float64], level: float, direction: float,
                          carried: int) -> float | None:
    """:func:`_first_crossing` in a block whose first ``carried`` rows (0 or 1) are the previous block's
    last: None if not reached in the block's own rows."""
    reached = direction * (y[carried:] - level) >= 0.0
    k = int(np.argmax(reached))
    if not reached[k]:
        return None
    k += carried
    if k == 0:
        return float(t[0])
    fraction = (level - y[k - 1]) / (y[k] - y[k - 1])
    return float(t[k - 1] + fraction * (t[k] - t[k - 1]))


def _time_vector(t_s: ArrayLike, name: str) -> NDArray[np.float64]:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {t.shape}")
    if not np.all(np.diff(t) > 0.0) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name} must be finite and strictly increasing")
    return t


def _samples_like(t: NDArray[np.float64], samples: ArrayLike, name: str) -> NDArray[np.float64]:
    values = np.asarray(samples, dtype=float)
    if values.shape != t.shape:
        raise ValueError(f"{name} must have the length of t_s ({t.size}), got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return values


def _finite_scalar(value: float, name: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number


def _trapezoid(f: NDArray[np.float64], t: NDArray[np.float64]) -> float:
    return float(0.5 * np.sum((f[1:] + f[:-1]) * np.diff(t)))


def _first_crossing(
    t: NDArray[np.float64], y: NDArray[np.float64], level: float, direction: float
) -> float:
    """Interpolated instant at which ``y`` first reaches ``level`` moving in ``direction``; nan if never."""
    reached = direction * (y - level) >= 0.0
    k = int(np.argmax(reached))
    if not reached[k]:
        return math.nan
    if k == 0:
        return float(t[0])
    fraction = (level - y[k - 1]) / (y[k] - y[k - 1])
    return float(t[k - 1] + fraction * (t[k] - t[k - 1]))


def _settling_instant(
    t: NDArray[np.float64], y: NDArray[np.float64], final: float, band: float, step_time_s: float
) -> float:
    """Interpolated instant after which ``y`` stays within ``band`` of ``final``.

    ``step_time_s`` if no sample is outside the band; nan if the last sample
    is outside it or the band is empty (a final value of 0 on the
    ``"final_value"`` basis).
    """
    if band <= 0.0:
        return math.nan
    outside = np.abs(y - final) > band
    if outside[-1]:
        return math.nan
    outside_idx = np.flatnonzero(outside)
    if outside_idx.size == 0:
        return step_time_s
    k = int(outside_idx[-1])
    edge = final + math.copysign(band, y[k] - final)
    fraction = (edge - y[k]) / (y[k + 1] - y[k])
    return float(t[k] + fraction * (t[k + 1] - t[k]))
