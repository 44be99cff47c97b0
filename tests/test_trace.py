"""The trace's ring: a run longer than the ring spills its final rows to disk and reads them back whole,
bit for bit; its memory does not grow with the run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.bench import run_scenario
from harness.kinds import load_scenario
from harness.record.trace import TIMING_COLUMNS, Trace
from harness.wire.bus import BusOptions

COLUMNS = ("t_s", "a_v", "b_a")
CHUNK = Trace.SPILL_ROWS


def value(name: str, tick: int) -> float:
    """A different, exactly representable value for every column and tick."""
    return tick * (COLUMNS + TIMING_COLUMNS).index(name) + 0.25


def fill(trace: Trace, ticks: int, lag: int) -> None:
    """Write every tick as a loop would, declaring ticks final ``lag`` ticks late, then finish."""
    for k in range(ticks):
        trace.keep(k, k - lag)
        row = trace.row(k)
        for name, column in trace.columns.items():
            column[row] = value(name, k)
        if k >= lag:  # a late answer fills an older row, still in the ring
            trace.columns["b_a"][trace.row(k - lag)] = value("b_a", k - lag)
        trace.length = k + 1
    trace.finish()


@pytest.mark.parametrize("lag", [0, 300])
def test_a_run_longer_than_the_ring_reads_back_whole(tmp_path, lag):
    ticks = 10 * CHUNK + 123
    trace = Trace(ticks, COLUMNS, spill_dir=tmp_path / "spill", capacity=4 * CHUNK)
    assert trace.capacity == 4 * CHUNK and trace._block.size == len(COLUMNS + TIMING_COLUMNS) * 4 * CHUNK + 2
    fill(trace, ticks, lag)
    columns = trace.valid()
    for name in COLUMNS + TIMING_COLUMNS:
        np.testing.assert_array_equal(columns[name], [value(name, k) for k in range(ticks)])


def test_the_csv_of_a_spilled_run_is_the_csv_of_one_kept_whole(tmp_path):
    ticks = 5 * CHUNK + 7
    spilled = Trace(ticks, COLUMNS, spill_dir=tmp_path / "spill", capacity=4 * CHUNK)
    whole = Trace(ticks, COLUMNS)
    for trace in (spilled, whole):
        fill(trace, ticks, 1)
        trace.write_csv(tmp_path / f"{id(trace)}.csv")
    assert whole.spill_dir is None and not (tmp_path / "spill2").exists()
    assert (tmp_path / f"{id(spilled)}.csv").read_bytes() == (tmp_path / f"{id(whole)}.csv").read_bytes()
    header, first, *_ = (tmp_path / f"{id(whole)}.csv").read_text().splitlines()
    assert header == "t_s,a_v,b_a" and first == "0.25,0.25,0.25"


def test_rows_wrapping_round_the_ring_come_back_in_order(tmp_path):
    trace = Trace(6 * CHUNK, COLUMNS, spill_dir=tmp_path / "spill", capacity=4 * CHUNK)
    for k in range(5 * CHUNK):
        trace.keep(k, k)
        trace.columns["a_v"][trace.row(k)] = k
        trace.length = k + 1
    start = 4 * CHUNK - 10
    np.testing.assert_array_equal(trace.rows("a_v", start, start + 20), np.arange(start, start + 20))


def test_a_row_is_never_reused_before_it_is_on_disk(tmp_path):
    trace = Trace(10 * CHUNK, COLUMNS, spill_dir=tmp_path / "spill", capacity=4 * CHUNK)
    with pytest.raises(RuntimeError, match="would overwrite ticks not spilled yet"):
        for k in range(10 * CHUNK):
            trace.keep(k, 0)  # nothing ever final


def test_a_ring_must_hold_whole_chunks(tmp_path):
    with pytest.raises(ValueError, match="whole number"):
        Trace(10 * CHUNK, COLUMNS, spill_dir=tmp_path, capacity=4 * CHUNK + 1)


@pytest.mark.bus
def test_a_bench_run_that_spills_scores_and_writes_like_one_that_does_not(tmp_path, monkeypatch):
    """Table II's step over 2.5 s at 10 kHz (25,001 ticks) with a ring of 16,384 rows, against the same run
    kept whole: the same trace file to the byte, the same scores; the spill is gone afterwards."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 2.5})
    whole = run_scenario(scenario, ["conditioned"], tmp_path / "whole", BusOptions(), "auto", progress=lambda _: None)
    monkeypatch.setattr(Trace, "CAPACITY", 4 * CHUNK)
    spills = []
    spill_until = Trace._spill_until
    monkeypatch.setattr(Trace, "_spill_until", lambda trace, end: (spills.append(end), spill_until(trace, end)))
    spilled = run_scenario(scenario, ["conditioned"], tmp_path / "spilled", BusOptions(), "auto",
                           progress=lambda _: None)
    assert ((tmp_path / "spilled" / "trace_conditioned.csv").read_bytes()
            == (tmp_path / "whole" / "trace_conditioned.csv").read_bytes())
    for key in ("rise_time_s", "overshoot", "settling_time_s", "iae", "peak_torque_nm"):
        a, b = spilled["results"]["conditioned"][key], whole["results"]["conditioned"][key]
        assert a == b or (math.isnan(a) and math.isnan(b))
    assert spills[0] == CHUNK and spills[-1] == 25_001  # chunk by chunk, then the rest at the end
    assert not (tmp_path / "spilled" / ".trace_conditioned").exists()
