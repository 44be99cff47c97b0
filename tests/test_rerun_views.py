"""The rerun views that show the point (issue 14, item 2), read back from the .rrd with rerun's own reader
(``rr.chunk.RrdReader``): the compare's speed zoomed on the transient as Espina et al.'s Fig. 13 is (its
range checked against report.json's scores), the reference, the marks and the limits on the compare, a
legend on every panel, the bus's wall-clock panels in realtime only, the ``/events`` log, and few chunks."""

from __future__ import annotations

import math
import socket
import subprocess
import threading
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest
import rerun as rr

from harness.bench import run_scenario
from harness.kinds import load_scenario
from harness.kinds.speed_loop import views as speed_views
from harness.record.trace import Trace
from harness.report import StrategyRun
from harness.view.live import run_events
from harness.view.options import ViewerOptions, rerun_binary
from harness.view.recording import EVENTS, SCENARIO_TIMELINE
from harness.wire.bus import BusOptions

pytestmark = pytest.mark.bus

TRANSIENT = "speed (rad/s): the transient"


def blueprints(path) -> list[dict[str, dict]]:
    """Each blueprint of the recording, in the file's order: {view name: what the view says}."""
    reader = rr.chunk.RrdReader(path)
    found = []
    for store in reader.blueprints():
        by_view: dict[str, dict] = {}
        for chunk in reader.stream(store=store):
            parts = str(chunk.entity_path).strip("/").split("/")
            if parts[0] != "view":
                continue
            batch = chunk.to_record_batch()
            by_view.setdefault(parts[1], {}).update(
                {name: batch.column(name).to_pylist()[-1] for name in batch.schema.names if ":" in name})
        found.append({view["ViewBlueprint:display_name"][0]: view for view in by_view.values()})
    return found


def chunks_per_path(path) -> Counter:
    """The chunks of each entity path, every store of the file (its recording and its blueprints) counted,
    as ``rerun rrd stats`` counts them."""
    reader = rr.chunk.RrdReader(path)
    counts: Counter = Counter()
    for store in [*reader.recordings(), *reader.blueprints()]:
        counts.update(str(chunk.entity_path) for chunk in reader.stream(store=store))
    return counts


def events(path) -> list[tuple[int, str, str]]:
    """The ``/events`` log: (scenario time in ns, level, text), in time order."""
    rows = []
    for chunk in rr.chunk.RrdReader(path).stream():
        if str(chunk.entity_path) == EVENTS:
            batch = chunk.to_record_batch()
            times = batch.column(SCENARIO_TIMELINE).to_numpy().astype("int64")
            rows += [(int(t), level[0], text[0]) for t, level, text in
                     zip(times, batch.column("TextLog:level").to_pylist(), batch.column("TextLog:text").to_pylist())]
    return sorted(rows)


def scalar_paths(path) -> set[str]:
    return {str(chunk.entity_path) for chunk in rr.chunk.RrdReader(path).stream()
            if not chunk.is_static and "Scalars:scalars" in chunk.to_record_batch().schema.names}


def test_the_compare_zooms_on_the_transient_of_the_strategies_that_settle(tmp_path):
    """Table II's step: the zoom holds every settling strategy's peak and settling band (report.json's scores,
    the band worked out here from the scenario file's 0.5 % of the 100 rad/s target), not the peak of
    ``none``, which never settles; its time runs from before the earliest rise to after the slowest settling."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.08})
    strategies = ["none", "clamp", "conditioned", "tracking_gain"]
    rrd = tmp_path / "trace.rrd"
    report = run_scenario(scenario, strategies, tmp_path, BusOptions(), "auto", progress=lambda _: None,
                          viewer=ViewerOptions(rrd_path=rrd))
    results = report["results"]
    settled = [s for s in strategies if results[s]["settling_time_s"] is not None
               and math.isfinite(results[s]["settling_time_s"])]
    assert settled == ["clamp", "conditioned", "tracking_gain"]
    guess, final = blueprints(rrd)  # the scenario's guess at the start, the scores' at the compare's end
    low, high = final[TRANSIENT]["ScalarAxis:range"][0]
    band = 0.005 * 100.0
    for strategy in settled:
        assert low <= 100.0 - band and results[strategy]["peak_value"] <= high and 100.0 + band <= high
    assert high < results["none"]["peak_value"]
    window = final[TRANSIENT]["TimeAxis:view_range"][0]
    assert 0 < window["start"] < min(results[s]["rise_time_s"] for s in settled) * 1e9  # the rise, not the ramp
    assert window["end"] > max(results[s]["settling_time_s"] for s in settled) * 1e9
    assert window["end"] <= 0.08e9
    assert guess[TRANSIENT]["ScalarAxis:range"][0] != [low, high]
    # the reference once; each strategy's speed and marks; the whole run beside, with every strategy
    contents = final[TRANSIENT]["ViewContents:query"]
    assert [c for c in contents if c.endswith("/reference/speed")] == ["/none/reference/speed"]
    for strategy in strategies:
        assert {f"/{strategy}/plant/speed", f"/{strategy}/scores/settling_band/upper"} <= set(contents)
    assert set(final["speed (rad/s): the whole run"]["ViewContents:query"]) >= {f"/{s}/plant/speed" for s in strategies}
    assert "/none/plant/torque_limit" in final["command (N.m)"]["ViewContents:query"]
    for name, view in final.items():  # a legend on every plot, shown without hovering
        if view["ViewBlueprint:class_identifier"] == ["TimeSeries"]:
            assert view["PlotLegend:visible"] == [True], name
    assert final["events"]["ViewBlueprint:class_identifier"] == ["TextLog"]
    # lockstep: no wall-clock panel, no wall-clock series
    assert "loop latency (s)" not in final and "tick lateness (s)" not in final
    assert not any("/bus/" in path for path in scalar_paths(rrd))
    assert max(chunks_per_path(rrd).values()) <= 2
    assert [text for _, _, text in events(rrd)] == [f"{s}: START" for s in sorted(strategies)]


def test_the_events_log_a_fault_injection_and_the_fault_at_their_times(tmp_path):
    """A controller silenced from 0.1 s ([[faults]]): the injection from its first instant, what the bench
    detected of it, and the run's fault with its message, each at report.json's time for it."""
    scenario = load_scenario("espina_table2_1khz", {
        "scenario.duration_s": 0.3, "scenario.answer_timeout_s": 0.5,
        "faults": [{"kind": "silence", "node": "controller", "start_s": 0.1, "duration_s": 0.02}]})
    rrd = tmp_path / "trace.rrd"
    report = run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                          viewer=ViewerOptions(rrd_path=rrd))
    result = report["results"]["conditioned"]
    assert result["fault"]  # the watchdog's controller timeout
    logged = events(rrd)
    assert (0, "INFO", "conditioned: START") in logged
    assert (round(result["fault_t_s"] * 1e9), "ERROR", f"conditioned: PLANT FAULT: {result['fault']}") in logged
    (fault,) = result["faults"]
    at_ns = {text: t for t, _, text in logged}
    what = f"conditioned: fault #1 silence on {', '.join(fault['frames'])}"
    injected = [text for text in at_ns if text.startswith(f"{what}: {fault['injected']} injected from ")]
    assert len(injected) == 1 and at_ns[injected[0]] == round(fault["first_t_s"] * 1e9)
    assert fault["detected"]
    for found in fault["detected"]:
        assert at_ns[f"{what}: {found['by']} detected {found['what']} x{found['count']}"] == round(
            found["first_t_s"] * 1e9)
    assert max(chunks_per_path(rrd).values()) <= 2


def test_realtime_keeps_the_bus_panels_and_few_chunks(tmp_path):
    scenario = load_scenario("espina_table2_1khz", {"scenario.duration_s": 0.03})
    rrd = tmp_path / "trace.rrd"
    run_scenario(scenario, ["clamp", "conditioned"], tmp_path, BusOptions(), "auto", mode="realtime",
                 progress=lambda _: None, viewer=ViewerOptions(rrd_path=rrd))
    final = blueprints(rrd)[-1]
    assert {"loop latency (s)", "tick lateness (s)"} <= set(final)
    assert {"/clamp/bus/latency", "/conditioned/bus/latency"} <= scalar_paths(rrd)
    assert max(chunks_per_path(rrd).values()) <= 2


def test_a_run_longer_than_the_trace_s_ring_is_compacted_to_a_chunk_a_series(tmp_path, monkeypatch):
    """A ring of 16,384 rows (the least a ring may be) under 20,001 ticks: the recorder sends it a quarter of
    the ring at a time, and the file it closes holds each series in one chunk, its style in another."""
    monkeypatch.setattr(Trace, "CAPACITY", 4 * Trace.SPILL_ROWS)
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 2.0})
    rrd = tmp_path / "trace.rrd"
    run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=rrd))
    counts = chunks_per_path(rrd)
    assert counts["/conditioned/plant/speed"] == 2 and max(counts.values()) <= 2
    rows = sum(chunk.num_rows for chunk in rr.chunk.RrdReader(rrd).stream()
               if str(chunk.entity_path) == "/conditioned/plant/speed" and not chunk.is_static)
    assert rows > 4 * Trace.SPILL_ROWS  # more than the ring held at any time


def test_the_zoom_is_set_by_the_strategies_that_settle_else_guessed_from_the_paper():
    scenario = load_scenario("espina_table2_no_load")
    nan = math.nan
    results = {"none": {"settling_time_s": nan, "final_value": 100.0, "peak_value": 190.0},
               "a": {"settling_time_s": 0.05, "final_value": 100.0, "peak_value": 103.0},
               "b": {"settling_time_s": 0.06, "final_value": 100.0, "peak_value": 100.2}}
    zoom = speed_views.zoom(scenario, results)
    assert zoom.path == "plant/speed"
    assert zoom.value[0] <= 99.5 and 103.0 <= zoom.value[1] < 190.0
    assert zoom.time_s[0] < scenario.step_time_s and 0.06 < zoom.time_s[1] <= scenario.duration_s
    guessed = speed_views.zoom(scenario, None)  # the paper's Table II: 4.0 rad/s at most, settled by 58.5 ms
    assert guessed.value[0] <= 96.0 and 104.0 <= guessed.value[1] and guessed.time_s[1] > 0.0585
    assert speed_views.zoom(scenario, {"none": results["none"]}) == guessed
    assert np.isfinite(guessed.value).all()


def test_a_phase_current_compare_draws_the_limits_and_the_reference_on_phase_a(tmp_path):
    """Ghoshal and John's loop zooms nothing: its output y with the controller's output limits, once, and the
    current with its reference, once."""
    scenario = load_scenario("ghoshal_fig13_current_tracking", {"scenario.duration_s": 0.02})
    rrd = tmp_path / "trace.rrd"
    run_scenario(scenario, ["pr_method2_fixed", "pr_fixed"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                 viewer=ViewerOptions(rrd_path=rrd))
    final = blueprints(rrd)[-1]
    assert not any(name.endswith(": the transient") for name in final)
    output = final["y a (V)"]["ViewContents:query"]
    assert sorted(p for p in output if "output_limit" in p) == ["/pr_method2_fixed/controller/output_limit/lower",
                                                               "/pr_method2_fixed/controller/output_limit/upper"]
    assert [p for p in final["current a (A)"]["ViewContents:query"] if "/reference/" in p] == [
        "/pr_method2_fixed/reference/current/a"]
    assert "reference a (A)" not in final
    assert max(chunks_per_path(rrd).values()) <= 2


def test_a_run_watched_live_leaves_a_file_of_few_chunks(tmp_path):
    """A viewer's gRPC server (rerun's own, on 127.0.0.1) gets the rows every FLUSH_S; the file, a stream of
    its own, each run whole at its end: one chunk a series, besides its style."""
    with socket.socket() as probe:  # a free port on loopback
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = subprocess.Popen([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    listening = threading.Event()

    def read_log() -> None:  # the server's log, to its end (a pipe left unread could fill and stall it)
        for line in server.stderr:
            if f"Listening for gRPC connections on 127.0.0.1:{port}" in line:
                listening.set()

    reader = threading.Thread(target=read_log, daemon=True)
    reader.start()
    try:
        assert listening.wait(timeout=60.0), f"rerun --serve-grpc did not listen (exit code {server.poll()})"
        scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.08})
        rrd = tmp_path / "trace.rrd"
        run_scenario(scenario, ["clamp", "conditioned"], tmp_path, BusOptions(), "auto", progress=lambda _: None,
                     viewer=ViewerOptions(rrd_path=rrd, connect_url=f"rerun+http://127.0.0.1:{port}/proxy"))
    finally:
        server.terminate()
        server.wait(timeout=30)
        reader.join(timeout=30)
    assert max(chunks_per_path(rrd).values()) <= 2
    assert [text for _, _, text in events(rrd)] == ["clamp: START", "conditioned: START"]


def test_a_run_s_end_events_say_a_criterion_failed_an_interruption_and_a_run_incomplete():
    failed = StrategyRun("clamp", complete=True, error=None, fault=None, fault_t_s=None, metrics={}, files={},
                         criteria=[{"passed": True, "why": "held"}, {"passed": False, "why": "overshoot_pct 9 > 5"}])
    assert run_events(failed, 0.3) == [(0.3, "ERROR", "clamp: CRITERION FAILED: overshoot_pct 9 > 5")]
    stopped = StrategyRun("none", complete=False, error="interrupted by the user", fault=None, fault_t_s=None,
                          metrics={}, files={})
    assert run_events(stopped, 0.1, "interrupted by the user") == [
        (0.1, "ERROR", "none: INTERRUPTED: interrupted by the user")]
    assert run_events(stopped, 0.1) == [(0.1, "ERROR", "none: INCOMPLETE: interrupted by the user")]
    assert run_events(replace(failed, criteria=[]), 0.3) == []
