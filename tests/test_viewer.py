"""The rerun recording, read back with rerun's own reader (``rr.chunk.RrdReader``):
every logged series has the trace's values at the trace's instants."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import rerun as rr

from harness.bench import run_scenario
from harness.kinds import PHASE_CURRENT, SPEED_LOOP, load_scenario
from harness.kinds.phase_current.views import MARKS as OUTPUT_LIMIT_MARKS
from harness.record.trace import read_trace_csv
from harness.view.options import ViewerOptions
from harness.view.recording import SCENARIO_TIMELINE, WALL_TIMELINE, views_of
from harness.wire.bus import BusOptions

from conftest import run_process

pytestmark = pytest.mark.bus


def read_series(path) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], set[str], rr.chunk.RrdReader]:
    """{entity: (scenario_time ns, values)} of the recording's scalar series, and the timelines seen."""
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
    return merged, timelines, reader


def test_every_series_holds_the_trace_values_at_the_trace_instants(tmp_path, scenario_variant):
    scenario = load_scenario(scenario_variant("espina_table2_no_load", duration_s="0.08"))
    rrd = tmp_path / "trace.rrd"
    report = run_scenario(scenario, ["conditioned", "none"], tmp_path, BusOptions(), "auto",
                          progress=lambda _: None, viewer=ViewerOptions(rrd_path=rrd))
    series, timelines, reader = read_series(rrd)
    assert reader.blueprints() and len(reader.recordings()) == 1
    assert timelines == {SCENARIO_TIMELINE}  # lockstep: no wall-time timeline
    period_ns = 100_000
    for strategy in ("conditioned", "none"):
        trace = read_trace_csv(tmp_path / f"trace_{strategy}.csv")
        ticks = np.round(trace["t_s"] / scenario.control_period_s).astype(np.int64)
        for logged in (s for group in views_of(SPEED_LOOP, scenario).values() for s in group):
            if logged.column not in trace:  # the wall-clock timing columns: not in the trace file
                continue
            column = trace[logged.column]
            keep = np.isfinite(column)
            times, values = series[f"/{strategy}/{logged.path}"]
            np.testing.assert_array_equal(times, ticks[keep] * period_ns)  # int64 ns, exactly
            np.testing.assert_array_equal(values, column[keep])  # the CSV's %.17g round-trips floats
        result = report["results"][strategy]
        peak_t, peak_v = series[f"/{strategy}/scores/peak"]
        assert peak_t[0] == round(result["peak_time_s"] * 1e9) and peak_v[0] == result["peak_value"]
        upper = series[f"/{strategy}/scores/settling_band/upper"][1]
        assert upper[0] == pytest.approx(100.0 * 1.005)
        assert len(series[f"/{strategy}/bus/latency"][0]) == len(ticks)  # every tick's round trip
        assert f"/{strategy}/bus/tick_lateness" not in series  # lockstep has no deadlines


def test_a_phase_current_run_logs_every_phase_signal(tmp_path, scenario_variant):
    """Fig. 13's loop: each phase's current, error, output y, commands and flags, at the trace's instants."""
    scenario = load_scenario(scenario_variant("ghoshal_fig13_current_tracking", duration_s="0.02"))
    rrd = tmp_path / "trace.rrd"
    run_scenario(scenario, ["pr_method2_fixed", "pr_fixed"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=rrd))
    series, _, reader = read_series(rrd)
    assert reader.blueprints()
    for strategy in ("pr_method2_fixed", "pr_fixed"):
        trace = read_trace_csv(tmp_path / f"trace_{strategy}.csv")
        ticks = np.round(trace["t_s"] / scenario.control_period_s).astype(np.int64)
        for logged in (s for group in views_of(PHASE_CURRENT, scenario).values() for s in group):
            if logged.column not in trace:
                continue
            column = trace[logged.column]
            keep = np.isfinite(column)
            times, values = series[f"/{strategy}/{logged.path}"]
            np.testing.assert_array_equal(times, ticks[keep] * 100_000)
            np.testing.assert_array_equal(values, column[keep])
        upper, lower = (series[f"/{strategy}/{mark.path}"][1] for mark in OUTPUT_LIMIT_MARKS)
        assert list(upper) == [5.0, 5.0] and list(lower) == [-5.0, -5.0]
    assert "/pr_fixed/controller/output/c" in series and "/pr_fixed/plant/torque_limit" not in series


def test_realtime_adds_a_wall_time_timeline(tmp_path, scenario_variant):
    scenario = load_scenario(scenario_variant("espina_table2_1khz", duration_s="0.03"))
    run_scenario(scenario, ["clamp"], tmp_path, BusOptions(), "auto", mode="realtime", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=tmp_path / "trace.rrd"))
    series, timelines, _ = read_series(tmp_path / "trace.rrd")
    assert timelines == {SCENARIO_TIMELINE, WALL_TIMELINE}
    assert len(series["/clamp/plant/speed"][0]) == 31


def test_a_viewer_that_cannot_start_is_a_warning_and_the_run_goes_on(tmp_path, scenario_variant, monkeypatch):
    path = scenario_variant("espina_table2_no_load", duration_s="0.01")
    out = tmp_path / "out"
    # No viewer binary to spawn (run_process copies the environment). Not PATH: the bench finds the binary
    # through the rerun_cli package, and a real viewer without a display may listen a moment before it
    # exits, which made this test pass or fail by timing.
    monkeypatch.setenv("HIL_RERUN_BINARY", str(tmp_path / "no-such-rerun"))
    result = run_process([sys.executable, "-m", "harness.cli", "run", str(path), "--strategy", "clamp",
                          "--view", "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert "the rerun viewer could not start" in result.stderr
    assert (out / "trace.rrd").stat().st_size > 0


def test_no_rrd_writes_no_recording(tmp_path, scenario_variant):
    path = scenario_variant("espina_table2_no_load", duration_s="0.01")
    out = tmp_path / "out"
    result = run_process([sys.executable, "-m", "harness.cli", "run", str(path), "--strategy", "clamp", "--no-rrd",
                          "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert not (out / "trace.rrd").exists() and (out / "report.json").exists()
