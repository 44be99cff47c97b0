"""The rerun recording, read back with rerun's own reader (``rr.chunk.RrdReader``):
every logged series has the trace's values at the trace's instants, whether the
rows went in batches (a file alone), at the run's end, or as a run was cut short."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import rerun as rr

from harness.bench import run_scenario
from harness.kinds import PHASE_CURRENT, SPEED_LOOP, load_scenario
from harness.kinds.phase_current.views import MARKS as OUTPUT_LIMIT_MARKS
from harness.kinds import kind_of
from harness.record.trace import Trace, read_trace_csv
from harness.view.live import RerunLog
from harness.view.options import FLUSH_S, ViewerOptions
from harness.view.recording import BATCH_ROWS, SCENARIO_TIMELINE, WALL_TIMELINE, FlushPolicy
from harness.view.series import views_of
from harness.wire.bus import BusOptions

from conftest import run_process

pytestmark = pytest.mark.bus


def read_series(path) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], set[str], rr.chunk.RrdReader]:
    """{entity: (scenario_time ns, values)} of the recording's scalar series, and the timelines seen."""
    series, timelines, reader, _ = read_chunks(path)
    return series, timelines, reader


def read_chunks(path) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], set[str], rr.chunk.RrdReader,
                               dict[str, list[int]]]:
    """:func:`read_series`, and the rows of each entity's chunks in the order they were written."""
    reader = rr.chunk.RrdReader(path)
    series: dict[str, list] = {}
    timelines: set[str] = set()
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        timelines |= set(chunk.timeline_names)
        times = batch.column(SCENARIO_TIMELINE).to_numpy().astype("int64")
        values = np.array([v[0] for v in batch.column("Scalars:scalars").to_pylist()])
        series.setdefault(str(chunk.entity_path), []).append((times, values))
    merged = {}
    for entity, parts in series.items():
        times = np.concatenate([t for t, _ in parts])
        values = np.concatenate([v for _, v in parts])
        order = np.argsort(times, kind="stable")
        merged[entity] = (times[order], values[order])
    chunk_rows = {entity: [len(t) for t, _ in parts] for entity, parts in series.items()}
    return merged, timelines, reader, chunk_rows


def assert_series_are_the_trace(series, kind, scenario, strategy: str, folder) -> np.ndarray:
    """Every series of ``strategy`` that is in its trace file holds the file's values at its instants, exactly;
    returns the trace's ticks."""
    trace = read_trace_csv(folder / f"trace_{strategy}.csv")
    ticks = np.round(trace["t_s"] / scenario.control_period_s).astype(np.int64)
    period_ns = round(scenario.control_period_s * 1e9)
    for logged in (s for group in views_of(kind, scenario).values() for s in group):
        if logged.column not in trace:  # the wall-clock timing columns: not in the trace file
            continue
        column = trace[logged.column]
        keep = np.isfinite(column)
        times, values = series[f"/{strategy}/{logged.path}"]
        np.testing.assert_array_equal(times, ticks[keep] * period_ns)  # int64 ns, exactly
        np.testing.assert_array_equal(values, column[keep])  # the CSV's %.17g round-trips floats
    return ticks


def test_every_series_holds_the_trace_values_at_the_trace_instants(tmp_path):
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.08})
    rrd = tmp_path / "trace.rrd"
    report = run_scenario(scenario, ["conditioned", "none"], tmp_path, BusOptions(), "auto",
                          progress=lambda _: None, viewer=ViewerOptions(rrd_path=rrd))
    series, timelines, reader = read_series(rrd)
    assert reader.blueprints() and len(reader.recordings()) == 1
    assert timelines == {SCENARIO_TIMELINE}  # lockstep: no wall-time timeline
    for strategy in ("conditioned", "none"):
        ticks = assert_series_are_the_trace(series, SPEED_LOOP, scenario, strategy, tmp_path)
        result = report["results"][strategy]
        peak_t, peak_v = series[f"/{strategy}/scores/peak"]
        assert peak_t[0] == round(result["peak_time_s"] * 1e9) and peak_v[0] == result["peak_value"]
        upper = series[f"/{strategy}/scores/settling_band/upper"][1]
        assert upper[0] == pytest.approx(100.0 * 1.005)
        assert len(series[f"/{strategy}/plant/speed"][0]) == len(ticks)  # every tick
        # lockstep's round trip is the host's speed, and it has no deadlines: no wall-clock series
        assert f"/{strategy}/bus/latency" not in series and f"/{strategy}/bus/tick_lateness" not in series


def test_a_phase_current_run_logs_every_phase_signal(tmp_path):
    """Fig. 13's loop: each phase's current, error, output y, commands and flags, at the trace's instants."""
    scenario = load_scenario("ghoshal_fig13_current_tracking", {"scenario.duration_s": 0.02})
    rrd = tmp_path / "trace.rrd"
    run_scenario(scenario, ["pr_method2_fixed", "pr_fixed"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=rrd))
    series, _, reader = read_series(rrd)
    assert reader.blueprints()
    for strategy in ("pr_method2_fixed", "pr_fixed"):
        assert_series_are_the_trace(series, PHASE_CURRENT, scenario, strategy, tmp_path)
        upper, lower = (series[f"/{strategy}/{mark.path}"][1] for mark in OUTPUT_LIMIT_MARKS)
        assert list(upper) == [5.0, 5.0] and list(lower) == [-5.0, -5.0]
    assert "/pr_fixed/controller/output/c" in series and "/pr_fixed/plant/torque_limit" not in series


def test_realtime_adds_a_wall_time_timeline(tmp_path):
    scenario = load_scenario("espina_table2_1khz", {"scenario.duration_s": 0.03})
    run_scenario(scenario, ["clamp"], tmp_path, BusOptions(), "auto", mode="realtime", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=tmp_path / "trace.rrd"))
    series, timelines, _ = read_series(tmp_path / "trace.rrd")
    assert timelines == {SCENARIO_TIMELINE, WALL_TIMELINE}
    assert len(series["/clamp/plant/speed"][0]) == 31
    assert "/clamp/bus/latency" in series  # the round trips on the wall clock


def test_a_viewer_that_cannot_start_is_a_warning_and_the_run_goes_on(tmp_path, monkeypatch):
    out = tmp_path / "out"
    # No viewer binary to spawn (run_process copies the environment). Not PATH: the bench finds the binary
    # through the rerun_cli package, and a real viewer without a display may listen a moment before it
    # exits, which made this test pass or fail by timing.
    monkeypatch.setenv("HIL_RERUN_BINARY", str(tmp_path / "no-such-rerun"))
    result = run_process([sys.executable, "-m", "harness.cli", "run", "espina_table2_no_load", "--set",
                          "scenario.duration_s=0.01", "--strategy", "clamp", "--view", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert "the rerun viewer could not start" in result.stderr
    assert (out / "trace.rrd").stat().st_size > 0


def test_no_rrd_writes_no_recording(tmp_path):
    out = tmp_path / "out"
    result = run_process([sys.executable, "-m", "harness.cli", "run", "espina_table2_no_load", "--set",
                          "scenario.duration_s=0.01", "--strategy", "clamp", "--no-rrd", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert not (out / "trace.rrd").exists() and (out / "report.json").exists()


def test_a_run_longer_than_a_batch_goes_to_the_file_whole_in_one_chunk_a_series(tmp_path):
    """10,001 ticks to a file alone: every row, sent at the run's end (not every 50 ms, nor a batch at a
    time): each series in one chunk."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 1.0})
    assert scenario.periods + 1 > BATCH_ROWS
    rrd = tmp_path / "trace.rrd"
    run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=rrd))
    series, _, _, chunk_rows = read_chunks(rrd)
    ticks = assert_series_are_the_trace(series, SPEED_LOOP, scenario, "conditioned", tmp_path)
    assert len(ticks) == scenario.periods + 1
    speed_chunks = chunk_rows["/conditioned/plant/speed"]
    assert sum(speed_chunks) == len(ticks)
    assert speed_chunks == [len(ticks)]
    assert all(len(rows) == 1 for rows in chunk_rows.values()), chunk_rows


def test_a_run_cut_short_keeps_every_row_it_had(tmp_path):
    """A recorder closed without the run's end (the bench interrupted): the rows written so far are in the
    file, the ones not final yet included."""
    scenario = load_scenario("espina_table2_no_load")
    kind = kind_of(scenario)
    rrd = tmp_path / "trace.rrd"
    written = 1234  # fewer than a batch: nothing is due before the end
    speed = np.linspace(0.0, 100.0, written)
    log = RerunLog(ViewerOptions(rrd_path=rrd), scenario, ["clamp"], warn=lambda _: None)
    try:
        trace = log.new_trace(scenario.periods + 1, kind.columns)
        trace.columns["speed_rad_s"][:written] = speed
        trace.length = written
        log.follow("clamp", trace, lag_rows=1)
    finally:
        log.close(interrupted=True)
    series, _, _ = read_series(rrd)
    times, values = series["/clamp/plant/speed"]
    np.testing.assert_array_equal(times, np.arange(written) * 100_000)
    np.testing.assert_array_equal(values, speed)
    assert "/clamp/plant/iq" not in series  # a column left empty (NaN) is not logged
    assert "/clamp/scores/peak" not in series  # no end, no marks


def test_a_file_alone_waits_for_the_run_s_end_and_a_viewer_gets_the_rows_every_flush(tmp_path):
    to_file = FlushPolicy.of(ViewerOptions(rrd_path=tmp_path / "trace.rrd"))
    assert not to_file.due(10 * BATCH_ROWS, waited_s=3600.0)
    live = FlushPolicy.of(ViewerOptions(rrd_path=tmp_path / "trace.rrd", connect_url="rerun+http://127.0.0.1:1/proxy"))
    assert not live.due(10, waited_s=FLUSH_S / 2) and live.due(10, waited_s=FLUSH_S) and live.due(BATCH_ROWS, 0.0)
    assert not live.due(0, waited_s=3600.0)  # nothing final yet
    for viewer in (ViewerOptions(spawn=True), ViewerOptions(serve_web_bind="127.0.0.1")):
        assert FlushPolicy.of(viewer).latency_s == FLUSH_S


def test_a_ring_that_is_reused_gets_batches_of_a_quarter_of_it_at_most(tmp_path):
    columns = ("speed_rad_s",)
    fits = Trace(3 * BATCH_ROWS, columns, spill_dir=tmp_path / "a")  # the default ring holds it whole
    assert FlushPolicy.of(ViewerOptions()).for_trace(fits).batch_rows is None  # the whole run at its end
    viewer = ViewerOptions(spawn=True)
    assert FlushPolicy.of(viewer).for_trace(fits).batch_rows == BATCH_ROWS
    capacity = 4 * Trace.SPILL_ROWS
    ring = Trace(10 * capacity, columns, spill_dir=tmp_path / "b", capacity=capacity)
    assert FlushPolicy.of(ViewerOptions()).for_trace(ring).batch_rows == capacity // 4
    assert FlushPolicy.of(viewer).for_trace(ring).batch_rows == min(BATCH_ROWS, capacity // 4)
