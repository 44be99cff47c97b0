"""Scoring a long run a chunk at a time: the scores of columns read from a trace's spill, chunk by chunk,
against the whole-array scores of the same columns and against closed forms.

Order statistics, extrema, crossings, counts, events and fits must be the whole-array ones to the last
bit; sums may differ by rounding, within ``chunked_sum_bound``. The traces span several chunks (the
chunk size is a parameter, so a few hundred thousand rows cross many chunk boundaries).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from harness.analysis.chunks import (CHUNK_ROWS, chunked_sum_bound, median_period_s, order_statistics,
                                     pairwise_depth, percentiles)
from harness.analysis.step import StepScoreSettings, score_step, score_step_chunked, time_where, time_where_chunked
from harness.kinds import load_scenario
from harness.kinds.phase_current.layout import COLUMNS as PHASE_COLUMNS
from harness.kinds.phase_current.scores import score_long_phase_trace, score_phase_trace
from harness.kinds.speed_loop.scores import score_trace
from harness.record.timing import _percentiles
from harness.record.trace import TIMING_COLUMNS, SpilledColumn, Trace

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 1e-4
ZETA, OMEGA_N_RAD_S = 0.3, 1.0     # a slow step: its peak, 3.3 s after the step, is 33,000 rows in
STEP_TIME_S = 0.5
TICKS = 250_001                    # 25 s at 10 kHz: four chunks of the ring's 65,536 rows


def second_order_step(t_s: np.ndarray) -> np.ndarray:
    """Unit step response of w_n^2 / (s^2 + 2 zeta w_n s + w_n^2), zero before the step."""
    tau = np.maximum(t_s - STEP_TIME_S, 0.0)
    omega_d = OMEGA_N_RAD_S * math.sqrt(1 - ZETA ** 2)
    phase = math.acos(ZETA)
    return 1.0 - np.exp(-ZETA * OMEGA_N_RAD_S * tau) * np.sin(omega_d * tau + phase) / math.sqrt(1 - ZETA ** 2)


def spill(tmp_path: Path, columns: dict[str, np.ndarray]) -> dict[str, SpilledColumn]:
    """The columns as a spilled trace's: one raw float64 file each, read back a slice at a time."""
    folder = tmp_path / "spill"
    folder.mkdir(exist_ok=True)
    for name, values in columns.items():
        values.astype(np.float64).tofile(folder / f"{name}.f64")
    return {name: SpilledColumn(folder / f"{name}.f64", len(values)) for name, values in columns.items()}


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@pytest.fixture(scope="module")
def speed_run() -> tuple[SimpleNamespace, dict[str, np.ndarray]]:
    """A speed loop's scenario and a long trace of it: the closed-form step from 0 to 100 rad/s, a torque
    limited while the error exceeds 20 rad/s, an integrator saturated on some ticks, NaN before the
    controller answers."""
    t_s = np.arange(TICKS) * PERIOD_S
    target = 100.0
    speed = target * second_order_step(t_s)
    reference = np.where(t_s >= STEP_TIME_S, target, 0.0)
    rng = np.random.default_rng(7)
    saturated = (np.abs(reference - speed) > 20.0).astype(float)
    saturated[:3] = np.nan
    columns = {
        "t_s": t_s, "speed_rad_s": speed, "speed_ref_rad_s": reference,
        "torque_nm": np.where(t_s < 1e-3, np.nan, 5.0 * np.sin(t_s)),
        "torque_limited": saturated.copy(),
        "voltage_limited_s": np.where(rng.random(TICKS) < 0.01, rng.random(TICKS) * PERIOD_S, np.nan),
        "saturated": saturated,
        "integrator_nm": np.cos(3 * t_s) * np.exp(-t_s),
    }
    scenario = SimpleNamespace(step_time_s=STEP_TIME_S, step_start_rad_s=0.0, step_target_rad_s=target,
                               scoring=StepScoreSettings(rise_time_limits=(0.0, 1.0)), final_value_is_target=True,
                               step_end_tick=None)
    return scenario, columns


def trapezoid_terms(columns: dict[str, np.ndarray]) -> np.ndarray:
    scored = columns["t_s"] >= STEP_TIME_S
    error = np.abs(columns["speed_ref_rad_s"][scored] - columns["speed_rad_s"][scored])
    return 0.5 * (error[1:] + error[:-1]) * np.diff(columns["t_s"][scored])


SUMS = ("iae", "torque_limited_time_s", "voltage_limited_time_s", "saturated_time_s")


@pytest.mark.parametrize("rows", [CHUNK_ROWS, 4_097, 1_000])
def test_a_long_speed_run_scores_as_its_whole_columns(tmp_path, speed_run, rows):
    scenario, columns = speed_run
    whole = score_trace(scenario, columns)
    chunked = score_trace(scenario, spill(tmp_path, columns), chunk_rows=rows)
    assert chunked.keys() == whole.keys()
    for key in whole.keys() - set(SUMS):
        assert same(chunked[key], whole[key]), (key, chunked[key], whole[key])
    terms = trapezoid_terms(columns)
    iae_bound = chunked_sum_bound(float(np.sum(np.abs(terms))), terms.size, rows)
    assert abs(chunked["iae"] - whole["iae"]) <= iae_bound
    assert iae_bound < 1e-3 * float(np.median(terms))  # a term lost at a chunk's edge would show
    for key in SUMS[1:]:
        bound = chunked_sum_bound(whole[key], TICKS, rows)  # at most TICKS positive terms: sum |x| is the sum
        assert abs(chunked[key] - whole[key]) <= bound, key


def test_a_long_step_scores_as_its_closed_form(tmp_path, speed_run):
    """Peak at pi / w_d, overshoot exp(-zeta pi / sqrt(1 - zeta^2)), 0-100 % rise (pi - acos zeta) / w_d,
    settling into 0.5 % where the response last leaves the band (found on a 100 times finer grid)."""
    scenario, columns = speed_run
    scores = score_trace(scenario, spill(tmp_path, columns))
    omega_d = OMEGA_N_RAD_S * math.sqrt(1 - ZETA ** 2)
    assert scores["peak_time_s"] == pytest.approx(math.pi / omega_d, abs=PERIOD_S)
    assert scores["overshoot"] == pytest.approx(100 * math.exp(-ZETA * math.pi / math.sqrt(1 - ZETA ** 2)), rel=1e-6)
    assert scores["rise_time_s"] == pytest.approx((math.pi - math.acos(ZETA)) / omega_d, abs=1e-7)
    t_s = columns["t_s"]
    last_s = t_s[np.flatnonzero(np.abs(100 * second_order_step(t_s) - 100) > 0.5)[-1]]
    fine_t = np.linspace(last_s, last_s + PERIOD_S, 101)
    outside = np.flatnonzero(np.abs(100 * second_order_step(fine_t) - 100) > 0.5)
    assert scores["settling_time_s"] == pytest.approx(fine_t[outside[-1]] - STEP_TIME_S, abs=PERIOD_S / 100)
    assert scores["peak_time_s"] > CHUNK_ROWS * PERIOD_S - STEP_TIME_S - 4  # several chunks are crossed
    assert scores["settling_time_s"] > 2 * CHUNK_ROWS * PERIOD_S


def test_up_to_one_chunk_the_chunked_scores_are_the_whole_ones_to_the_bit(speed_run):
    scenario, columns = speed_run
    short = {name: column[:60_000] for name, column in columns.items()}
    whole = score_trace(scenario, short)
    chunked = score_trace(scenario, {name: list_like(column) for name, column in short.items()})
    assert all(same(chunked[key], whole[key]) for key in whole), (chunked, whole)


class list_like:  # noqa: N801 - a column that is not an ndarray (as a spilled one), read a slice at a time
    def __init__(self, values: np.ndarray) -> None:
        self.values = values

    def __len__(self) -> int:
        return len(self.values)

    def __getitem__(self, index: slice) -> np.ndarray:
        return self.values[index].copy()


def test_step_errors_are_the_same_as_the_whole_arrays(speed_run):
    _, columns = speed_run
    t_s = columns["t_s"].copy()
    t_s[100_000] = t_s[99_999]
    arguments = dict(step_time_s=STEP_TIME_S, start_value=0.0, target_value=100.0)
    for t, y in ((t_s, columns["speed_rad_s"]), (columns["t_s"], np.where(columns["t_s"] > 20, np.nan, 1.0))):
        with pytest.raises(ValueError) as whole:
            score_step(t, y, **arguments)
        with pytest.raises(ValueError) as chunked:
            score_step_chunked(list_like(t), list_like(y), **arguments, rows=4_096)
        assert str(chunked.value) == str(whole.value)


def test_the_median_period_and_time_where_are_the_whole_arrays_ones():
    t_s = np.cumsum(np.random.default_rng(3).choice([1e-4, 1e-4 + 1e-12, 2e-4], size=200_001))
    flags = (np.sin(t_s * 50) > 0.3).astype(float)
    for start in (0, 1, 70_000):
        assert median_period_s(list_like(t_s), start, 4_096) == np.median(np.diff(t_s[start:]))
        whole = time_where(t_s[start:], flags[start:] == 1)
        chunked = time_where_chunked(list_like(t_s), list_like(flags), lambda f: f == 1, start=start, rows=4_096)
        assert abs(chunked - whole) <= chunked_sum_bound(whole, len(t_s) - start, 4_096)


def test_numpy_sums_as_the_bound_assumes():
    """np.sum of a contiguous float64 array is the pairwise tree of ``pairwise_depth``: summed by that tree
    here (np.sum at its leaves of <= 128 terms), the same sum to the bit."""
    def pairwise(values: np.ndarray) -> float:
        if values.size <= 128:
            return np.add.reduce(values)
        half = values.size // 2
        half -= half % 8
        return pairwise(values[:half]) + pairwise(values[half:])

    values = np.random.default_rng(5).standard_normal(1_000_003)
    assert pairwise(values) == np.sum(values)
    assert pairwise_depth(128) == 15 + 3 + 7 and pairwise_depth(129) == 26  # 8 accumulators of 16, joined, 7 left
    depths = [pairwise_depth(n) for n in range(1, 100_000, 7)]
    assert depths == sorted(depths) and pairwise_depth(6_000_001) <= 45


def lateness_column() -> tuple[np.ndarray, dict[str, float]]:
    """200,001 distinct lateness values k microseconds, shuffled, with NaN between: p50 is the 100,000th,
    p99 the 198,000th (both exact order statistics), the maximum 200,000 us."""
    values = np.random.default_rng(11).permutation(np.arange(200_001) * 1e-6)
    column = np.full(values.size + 20_000, np.nan)
    column[np.sort(np.random.default_rng(12).choice(column.size, values.size, replace=False))] = values
    return column, {"p50": 100_000 * 1e-6, "p99": 198_000 * 1e-6, "max": 200_000 * 1e-6}


def test_long_lateness_percentiles_are_exact(tmp_path):
    column, closed_form = lateness_column()
    chunked = _percentiles(spill(tmp_path, {"tick_lateness_s": column})["tick_lateness_s"])
    assert chunked == _percentiles(column) == closed_form


@pytest.mark.parametrize("rows", [CHUNK_ROWS, 2_000])
def test_percentiles_match_numpy_to_the_bit(rows):
    """Ties, zeros, negative values and quantiles between samples, interpolated as numpy does."""
    rng = np.random.default_rng(rows)
    for values in (rng.standard_normal(150_001), np.round(rng.normal(0, 3e-6, 100_000), 7),
                   np.repeat([5e-5, -1e-6, 2e-5], 40_000), rng.exponential(1e-4, 70_001)):
        column = values.copy()
        column[rng.random(column.size) < 0.1] = np.nan
        q = [0, 50, 99, 37.3, 99.9, 100]
        expected = np.percentile(column[np.isfinite(column)], q)
        assert np.array_equal(percentiles(list_like(column), q, rows), expected), values[:3]


def test_order_statistics_are_exact_in_bounded_memory():
    """Ranks of 120,000 samples with a 1,000-row limit: the radix passes, not one sort, find them."""
    values = np.random.default_rng(2).standard_normal(120_000) * 1e-3
    blocks_seen = []

    def source():
        for start in range(0, values.size, 1_000):
            blocks_seen.append(start)
            yield values[start:start + 1_000]

    ranks = [0, 59_999, 60_000, 118_800, 119_999]
    assert order_statistics(source, ranks, limit_rows=1_000) == list(np.sort(values)[ranks])
    assert len(blocks_seen) <= 6 * 120  # a count and at most five passes over the blocks
    with pytest.raises(ValueError, match="outside"):
        order_statistics(source, [120_000])


def phase_columns(scenario, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A phase-current trace: a reference and a current lagging it with a 3rd harmonic, an output that rolls
    over and saturates, telemetry lost on some ticks."""
    t_s = np.arange(TICKS) * scenario.control_period_s
    omega = scenario.waveform.omega_rad_s if scenario.waveform.shape == "sine" else 314.0
    columns = {name: np.zeros(TICKS) for name in PHASE_COLUMNS + TIMING_COLUMNS}
    columns["t_s"] = t_s
    for i, phase in enumerate("abc"):
        angle = omega * t_s - 2 * math.pi * i / 3
        columns[f"i{phase}_ref_a"] = 5.0 * np.sin(angle)
        columns[f"i{phase}_a"] = 4.9 * np.sin(angle - 0.05) + 0.1 * np.sin(3 * angle)
        columns[f"e{phase}_v"] = 0.5 * np.sin(angle + 0.3)
        columns[f"v{phase}_command_v"] = np.clip(8 * np.sin(angle), -5, 5)
        y = 8 * np.sin(angle) + 0.5 * np.sin(0.7 * t_s)
        y = (y + 6) % 12 - 6  # rolls over at +-6 V
        y[rng.random(TICKS) < 0.02] = np.nan
        columns[f"y{phase}_v"] = y
        columns[f"saturated_{phase}"] = (np.abs(y) > 5).astype(float)
        columns[f"voltage_limited_{phase}"] = (np.abs(8 * np.sin(angle)) > 5).astype(float)
    columns["ya_v"][:40] = np.nan
    columns["saturated_a"][-1000:] = 0.0
    return columns


@pytest.mark.parametrize("name", ["ghoshal_fig13_current_tracking", "ghoshal_pi_error_reversal",
                                  "ghoshal_fig7_pr_frequency_response", "ghoshal_fig2_pi_rollover"])
def test_a_long_phase_run_scores_as_its_whole_columns_to_the_bit(tmp_path, name):
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    columns = phase_columns(scenario, np.random.default_rng(len(name)))
    whole = score_phase_trace(scenario, "pi_fixed", columns, telemetry_limit_v=5.5)
    spilled = spill(tmp_path, columns)
    for rows in (CHUNK_ROWS, 4_096):
        chunked = score_long_phase_trace(scenario, "pi_fixed", spilled, 5.5, rows)
        assert chunked.keys() == whole.keys()
        for key, value in whole.items():
            if key == "frequency_response":
                assert chunked[key] == value and len(value) == len(scenario.waveform.omegas_rad_s)
            else:
                assert same(chunked[key], value), (key, chunked[key], value)
    assert whole["rollovers"] > 100 and whole["telemetry_clipped_time_s"] > 0


def test_a_long_sine_run_scores_its_closed_form(tmp_path):
    """The current 4.9 A at -0.05 rad with a 0.1 A 3rd harmonic against a 5 A reference."""
    scenario = load_scenario(ROOT / "scenarios" / "ghoshal_fig13_current_tracking.toml")
    columns = phase_columns(scenario, np.random.default_rng(1))
    scores = score_phase_trace(scenario, "pr_fixed", spill(tmp_path, columns), telemetry_limit_v=5.5)
    assert scores["reference_amplitude_a"] == pytest.approx(5.0, rel=1e-9)
    assert scores["amplitude_error_pct"] == pytest.approx(100 * (4.9 - 5.0) / 5.0, rel=1e-6)
    assert scores["phase_error_deg"] == pytest.approx(math.degrees(-0.05), rel=1e-6)
    assert scores["current_thd_pct"] == pytest.approx(100 * 0.1 / 4.9, rel=1e-6)
    assert scores["final_output_v"] == columns["ya_v"][np.isfinite(columns["ya_v"])][-1]


def test_a_spilled_trace_gives_columns_read_a_slice_at_a_time(tmp_path):
    ticks = 5 * Trace.SPILL_ROWS + 3
    trace = Trace(ticks, ("t_s",), spill_dir=tmp_path / "spill", capacity=4 * Trace.SPILL_ROWS)
    for k in range(ticks):
        trace.keep(k, k)
        trace.columns["t_s"][trace.row(k)] = k * PERIOD_S
        trace.length = k + 1
    trace.finish()
    column = trace.valid()["t_s"]
    assert isinstance(column, SpilledColumn) and len(column) == ticks
    np.testing.assert_array_equal(column[100:20_000], np.arange(100, 20_000) * PERIOD_S)
    assert column[-1] == (ticks - 1) * PERIOD_S and column[ticks:ticks + 5].size == 0
    with pytest.raises(IndexError):
        column[ticks]


def test_a_flat_peak_across_chunks_is_timed_at_its_first_sample():
    """np.argmax's first maximum: a response clipped at its peak holds it over chunk boundaries."""
    t_s = np.arange(TICKS) * PERIOD_S
    y = np.minimum(second_order_step(t_s), 1.2)
    arguments = dict(step_time_s=STEP_TIME_S, start_value=0.0, target_value=1.0, final_value=1.0)
    whole = score_step(t_s, y, **arguments)
    for rows in (1_000, 4_097):
        chunked = score_step_chunked(list_like(t_s), list_like(y), **arguments, rows=rows)
        assert chunked.peak_time_s == whole.peak_time_s and chunked.rise_time_s == whole.rise_time_s
    assert np.count_nonzero(y == 1.2) > 4_097
