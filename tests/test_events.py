"""Multi-event speed-loop scenarios: every reference step and load step scored over its own window.

References: a load step's response is the closed form of eq (9)'s loop with the disturbance input (the
scorer's own test), and on the bench an independent model of the loop (eqs (1)-(3), (5), (6) and the
sampled speed PI of eq (7) with its one period of delay, integrated here with numpy); a reference step's
event scores are the scored step's, which today's tests check against Table II.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from harness.analysis.chunks import chunked_sum_bound
from harness.analysis.step import score_disturbance, score_disturbance_chunked
from harness.api import Bench, load_scenario
from harness.errors import ScenarioError
from harness.kinds import KINDS
from harness.kinds.speed_loop.scores import score_events, score_trace
from harness.report import comparison_table
from harness.record.trace import SpilledColumn

PERIOD_S = 1e-4
J_KG_M2, B_NM_S, KP, KI = 0.8e-3, 5e-5, 0.393, 123.0      # Table I (B: docs/decisions.md), eq (7)
LOAD_AT_S = 0.15                                          # after Table II's step has settled (t_s 57 ms)
LOAD_NM = 0.64                                            # Table I's rated torque


def eq9_disturbance(t_s: np.ndarray, load_nm: float) -> np.ndarray:
    """The speed's deviation after a load step on eq (9)'s loop: w/T_L = -s / (J s^2 + (Kp + B) s + Ki),
    -T_L / (J w_d) e^(-zeta w_n t) sin(w_d t)."""
    wn = math.sqrt(KI / J_KG_M2)
    zeta = (KP + B_NM_S) / (2 * math.sqrt(J_KG_M2 * KI))
    wd = wn * math.sqrt(1 - zeta ** 2)
    return -load_nm / (J_KG_M2 * wd) * np.exp(-zeta * wn * t_s) * np.sin(wd * t_s)


def test_a_load_step_on_eq9s_loop_scores_as_its_closed_form():
    """Dip at t* = atan(w_d / (zeta w_n)) / w_d; IAE = T_L / (J w_d) * w_d / (a^2 + w_d^2) * (1 + q) / (1 - q),
    a = zeta w_n, q = exp(-a pi / w_d) (the half-waves' integrals, summed); recovery where the envelope's last
    crossing of the band is, found on a 100 times finer grid. Tolerances: the dip is a sample's, within
    (w_d T)^2 / 2 of the true peak relative; instants within a period; the trapezoid's IAE within 1e-3."""
    wn = math.sqrt(KI / J_KG_M2)
    zeta = (KP + B_NM_S) / (2 * math.sqrt(J_KG_M2 * KI))
    a, wd = zeta * wn, wn * math.sqrt(1 - zeta ** 2)
    t_s = np.arange(0, 4000) * PERIOD_S
    reference = np.full(t_s.size, 100.0)
    speed = 100.0 + eq9_disturbance(t_s, LOAD_NM)
    band = 0.05
    scores = score_disturbance(t_s, speed, reference, event_time_s=0.0, band=band)
    peak_s = math.atan(wd / a) / wd
    dip = float(-eq9_disturbance(np.array([peak_s]), LOAD_NM)[0])
    assert scores.dip == pytest.approx(dip, rel=(wd * PERIOD_S) ** 2 / 2)
    assert scores.dip_time_s == pytest.approx(peak_s, abs=PERIOD_S)
    assert scores.dip_value == pytest.approx(100.0 - dip, abs=dip * (wd * PERIOD_S) ** 2)
    q = math.exp(-a * math.pi / wd)
    iae = LOAD_NM / (J_KG_M2 * wd) * wd / (a ** 2 + wd ** 2) * (1 + q) / (1 - q)
    assert scores.iae == pytest.approx(iae, rel=1e-3)
    fine = np.linspace(0, t_s[-1], 100 * t_s.size)
    last_out_s = fine[np.flatnonzero(np.abs(eq9_disturbance(fine, LOAD_NM)) > band)[-1]]
    assert scores.recovery_time_s == pytest.approx(last_out_s, abs=PERIOD_S)
    assert score_disturbance(t_s, speed, reference, event_time_s=0.0, band=2.0).recovery_time_s == 0.0
    assert math.isnan(score_disturbance(t_s, speed, reference, event_time_s=0.0, band=0.0).recovery_time_s)
    assert math.isnan(score_disturbance(t_s[:30], speed[:30], reference[:30], event_time_s=0.0,
                                        band=band).recovery_time_s)  # outside the band at the window's end


@pytest.mark.parametrize("rows", [1_000, 333, 7])
def test_a_disturbance_scores_a_chunk_at_a_time_as_whole(tmp_path, rows):
    t_s = np.arange(0, 4000) * PERIOD_S
    columns = {"t": t_s, "y": 100.0 + eq9_disturbance(t_s - 0.1, LOAD_NM) * (t_s >= 0.1), "r": np.full(t_s.size, 100.0)}
    whole = score_disturbance(columns["t"], columns["y"], columns["r"], event_time_s=0.1, band=0.05).as_dict()
    spilled = spill(tmp_path, columns)
    chunked = score_disturbance_chunked(spilled["t"], spilled["y"], spilled["r"], event_time_s=0.1, band=0.05,
                                        rows=rows).as_dict()
    assert {k: v for k, v in chunked.items() if k != "iae"} == {k: v for k, v in whole.items() if k != "iae"}
    assert abs(chunked["iae"] - whole["iae"]) <= chunked_sum_bound(2 * whole["iae"], t_s.size, rows)


def spill(tmp_path: Path, columns: dict[str, np.ndarray]) -> dict[str, SpilledColumn]:
    """The columns as a long run's spill: a raw float64 file each, read a slice at a time."""
    folder = tmp_path / "spill"
    folder.mkdir(exist_ok=True)
    for name, values in columns.items():
        np.asarray(values, dtype=np.float64).tofile(folder / f"{name}.f64")
    return {name: SpilledColumn(folder / f"{name}.f64", len(values)) for name, values in columns.items()}


# --- the scenario's events ---------------------------------------------------------------------------


def test_every_reference_and_load_step_is_an_event_with_its_window():
    scenario = load_scenario("espina_table2_no_load", {
        "scenario.duration_s": 0.3,
        "reference.steps": [{"time_s": 0.0, "speed_rad_s": 100.0}, {"time_s": 0.2, "speed_rad_s": -50.0}],
        "load.steps": [{"time_s": 0.1, "torque_nm": 0.64}, {"time_s": 0.2, "torque_nm": 0.0}],
        "scoring.recovery_band_rad_s": 0.2})
    assert [(e.kind, e.time_s, e.tick, e.end_tick) for e in scenario.events] == [
        ("reference", 0.0, 0, 1000), ("load", 0.1, 1000, 2000), ("reference", 0.2, 2000, 3001)]
    merged = scenario.events[2]  # the load removed at the reversal's tick is part of it
    assert (merged.reference_from, merged.reference_to, merged.load_from_nm, merged.load_to_nm) == (100, -50, 0.64, 0)
    assert merged.label == "#3 reference 100 -> -50 rad/s with load 0.64 -> 0 N.m at 200 ms"
    assert scenario.step_end_tick == 1000 and scenario.recovery_band(scenario.events[1]) == 0.2
    single = load_scenario("espina_table2_no_load")
    assert len(single.events) == 1 and single.step_end_tick is None
    assert single.recovery_band(single.events[0]) == 0.005 * 100.0  # the settling band of the held reference


def test_a_scenario_names_what_compare_runs():
    scenario = load_scenario("espina_table2_no_load", {"scenario.strategies": ["clamp", "none"]})
    assert KINDS["speed_loop"].default_strategies(scenario) == ["clamp", "none"]
    assert KINDS["speed_loop"].default_strategies(load_scenario("espina_table2_no_load"))[0] == "none"
    with pytest.raises(ScenarioError, match="strategies"):
        load_scenario("espina_table2_no_load", {"scenario.strategies": ["clamp", "clamp"]})
    with pytest.raises(ScenarioError, match="recovery_band_rad_s"):
        load_scenario("espina_table2_no_load", {"scoring.recovery_band_rad_s": 0.0})


# --- on the bench --------------------------------------------------------------------------------------


def drive_model(load_nm: float, speed_rad_s: float, periods: int, substeps: int = 20) -> np.ndarray:
    """An independent model of the loop after a load step from the steady state at ``speed_rad_s``: eqs
    (1)-(3) and (6) with Table I's motor (B = 5e-5), eq (5)'s current PIs in continuous time, the speed PI of
    eq (7) sampled every 100 us (forward-Euler integrator) and its answer applied one period later;
    classic RK4, ``substeps`` a period. The speed at each tick."""
    r, ld, lq, lam, pp = 2.5, 8.3e-3, 8.6e-3, 0.046, 4
    kt, kpc, kic = 1.5 * pp * lam, 16.06, 20200.0
    iq = B_NM_S * speed_rad_s / kt
    state = np.array([0.0, iq, -lq * pp * speed_rad_s * iq, r * iq + lam * pp * speed_rad_s, speed_rad_s])
    integrator, applied = B_NM_S * speed_rad_s, B_NM_S * speed_rad_s

    def derivative(s: np.ndarray, iq_ref: float) -> np.ndarray:
        i_d, i_q, xd, xq, w = s
        we = pp * w
        vd, vq = kpc * -i_d + xd, kpc * (iq_ref - i_q) + xq
        torque = 1.5 * pp * (lam * i_q + (ld - lq) * i_d * i_q)
        return np.array([(vd - r * i_d + lq * we * i_q) / ld, (vq - r * i_q - ld * we * i_d - lam * we) / lq,
                         -kic * i_d, kic * (iq_ref - i_q), (torque - load_nm - B_NM_S * w) / J_KG_M2])

    h = PERIOD_S / substeps
    speeds = [speed_rad_s]
    for _ in range(periods):
        error = speed_rad_s - state[4]
        command = KP * error + integrator
        integrator += PERIOD_S * KI * error
        iq_ref, applied = applied / kt, command
        for _ in range(substeps):
            k1 = derivative(state, iq_ref)
            k2 = derivative(state + h / 2 * k1, iq_ref)
            k3 = derivative(state + h / 2 * k2, iq_ref)
            k4 = derivative(state + h * k3, iq_ref)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        speeds.append(state[4])
    return np.array(speeds)


@pytest.fixture(scope="module")
def load_runs(tmp_path_factory):
    """Table II's step, then the rated load applied at 150 ms and removed at 250 ms, then a reversal to
    -50 rad/s at 350 ms: conditioned and clamp, with their rerun recording."""
    scenario = load_scenario("espina_table2_no_load", {
        "scenario.duration_s": 0.5,
        "reference.steps": [{"time_s": 0.0, "speed_rad_s": 100.0}, {"time_s": 0.35, "speed_rad_s": -50.0}],
        "load.steps": [{"time_s": LOAD_AT_S, "torque_nm": LOAD_NM}, {"time_s": 0.25, "torque_nm": 0.0}],
        "scenario.strategies": ["conditioned", "clamp"]})
    return scenario, Bench(tmp_path_factory.mktemp("events")).compare(scenario)


def test_a_load_step_on_the_bench_scores_as_the_independent_model(load_runs):
    """The linear loop (no saturation: the torque command stays within +-1.6 N.m) against drive_model: the
    model starts from the exact steady state, the bench from its step's tail (measured: within 2e-4 rad/s of
    100 rad/s at 150 ms), so the dip agrees within 1e-3 rad/s; its instant to the tick; the recovery within a
    period; the IAE within 1 %. Eq (9)'s loop alone (no current loop, no delay) dips 0.995 rad/s, 13 % less."""
    scenario, report = load_runs
    result = report["conditioned"]
    trace = result.trace
    window = (trace.t_s >= LOAD_AT_S) & (trace.t_s < 0.25)
    assert np.all(np.abs(trace.torque_command_nm[window]) < 1.6)
    assert abs(trace.speed_rad_s[round(LOAD_AT_S / PERIOD_S)] - 100.0) < 2e-4
    event = report.data["results"]["conditioned"]["events"][1]
    assert event["kind"] == "load" and event["recovery_band_rad_s"] == 0.5
    model = drive_model(LOAD_NM, 100.0, 1000)
    deviation = np.abs(100.0 - model)
    k = int(np.argmax(deviation))
    assert event["dip_rad_s"] == pytest.approx(deviation[k], abs=1e-3)
    assert event["dip_time_s"] == pytest.approx(k * PERIOD_S, abs=1e-9)
    assert event["dip_speed_rad_s"] == pytest.approx(model[k], abs=1e-3)
    outside = np.flatnonzero(deviation > 0.5)
    assert outside[-1] * PERIOD_S <= event["recovery_time_s"] <= (outside[-1] + 1) * PERIOD_S
    iae = float(np.sum(0.5 * (deviation[1:] + deviation[:-1])) * PERIOD_S)
    assert event["iae"] == pytest.approx(iae, rel=1e-2)
    eq9_dip = float(np.max(np.abs(eq9_disturbance(np.arange(1000) * PERIOD_S, LOAD_NM))))
    assert 0.1 < 1 - eq9_dip / event["dip_rad_s"] < 0.15


def test_a_load_removed_mirrors_the_load_applied(load_runs):
    """Linear: the same step of load the other way dips as far the other way (within the tail of the
    response before it, 2e-3 rad/s), and is as fast."""
    _, report = load_runs
    applied, removed = report.data["results"]["conditioned"]["events"][1:3]
    assert removed["dip_speed_rad_s"] > 100.0 > applied["dip_speed_rad_s"]
    assert removed["dip_rad_s"] == pytest.approx(applied["dip_rad_s"], abs=2e-3)
    assert removed["dip_time_s"] == pytest.approx(applied["dip_time_s"], abs=PERIOD_S)
    assert removed["recovery_time_s"] == pytest.approx(applied["recovery_time_s"], abs=PERIOD_S)


def test_a_reference_step_event_scores_as_the_scored_step(load_runs, tmp_path):
    """The first event is the scored step: the same scores, to the bit (the same window); and a single-step
    scenario's only event is its whole run's scores."""
    scenario, report = load_runs
    result = report.data["results"]["clamp"]
    first = result["events"][0]
    for key in ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s", "iae", "steady_state_error"):
        assert first[key] == result[key], key
    assert first["end_s"] == LOAD_AT_S
    reversal = result["events"][3]
    assert reversal["start_value"] == 100.0 and reversal["final_value"] == -50.0
    assert reversal["peak_value"] < -50.0 and reversal["settling_time_s"] > reversal["rise_time_s"] > 0
    single = Bench(tmp_path, rrd=False, page=False).run(
        load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.1}), "conditioned")
    data = json.loads((single.files["folder"] / "report.json").read_text())["results"]["conditioned"]
    assert len(data["events"]) == 1
    assert all(data["events"][0][key] == data[key] for key in ("rise_time_s", "overshoot", "settling_time_s", "iae"))


@pytest.mark.parametrize("rows", [4_096, 777])
def test_events_score_a_chunk_at_a_time_as_whole(load_runs, tmp_path, rows):
    scenario, report = load_runs
    trace = report["clamp"].trace
    columns = {name: np.asarray(trace[name]) for name in ("t_s", "speed_rad_s", "speed_ref_rad_s")}
    whole = score_events(scenario, columns)
    chunked = score_events(scenario, spill(tmp_path, columns), chunk_rows=rows)
    for w, c in zip(whole, chunked, strict=True):
        assert {k: v for k, v in c.items() if k != "iae"} == {k: v for k, v in w.items() if k != "iae"}
        assert abs(c["iae"] - w["iae"]) <= chunked_sum_bound(2 * w["iae"], len(columns["t_s"]), rows)
    everything = {name: np.asarray(trace[name]) for name in KINDS["speed_loop"].columns if name in trace}
    top_whole = score_trace(scenario, everything)
    top_chunked = score_trace(scenario, spill(tmp_path, everything), chunk_rows=rows)
    assert top_chunked["settling_time_s"] == top_whole["settling_time_s"] == whole[0]["settling_time_s"]


def test_the_reports_show_every_event(load_runs):
    _, report = load_runs
    folder = report.folder
    markdown = (folder / "report.md").read_text()
    assert "## Events" in markdown and markdown.count("### #") == 4
    assert "### #2 load 0 -> 0.64 N.m at 150 ms (window 150 to 250 ms), recovery band +-0.5 rad/s" in markdown
    page = (folder / "report.html").read_text()
    assert page.count("<table class=\"event\"") == 4 and "dip (rad/s)" in page
    terminal = comparison_table(KINDS["speed_loop"], report.data)
    dip = report.data["results"]["clamp"]["events"][1]["dip_rad_s"]
    assert any(line.split()[:2] == ["dip", "(rad/s)"] and f"{dip:.3f}" in line for line in terminal.splitlines())
    assert "#4 reference 100 -> -50 rad/s at 350 ms (window 350 to 500 ms)" in terminal.splitlines()


def test_rerun_marks_and_logs_every_event(load_runs):
    scenario, report = load_runs
    kind = KINDS["speed_loop"]
    assert {"events/dip", "events/recovery", "events/peak"} <= {mark.path for mark in kind.marks(scenario)}
    metrics = report.data["results"]["conditioned"]
    marks = kind.mark_values(scenario, metrics, 0.5)
    dips_t, dips = marks["events/dip"]
    load = metrics["events"][1:3]
    assert list(dips_t) == [e["time_s"] + e["dip_time_s"] for e in load]
    assert list(dips) == [e["dip_speed_rad_s"] for e in load]
    assert len(marks["events/peak"][0]) == 2  # the two reference steps'
    lines = kind.event_log(scenario, "conditioned", metrics)
    assert [t for t, _, _ in lines] == [0.0, LOAD_AT_S, 0.25, 0.35]
    assert lines[1][2].startswith("conditioned: #2 load 0 -> 0.64 N.m at 150 ms: dip ")
    assert kind.event_log(load_scenario("espina_table2_no_load"), "x", {"events": metrics["events"][:1]}) == []


def test_the_recording_holds_every_events_marks_and_lines(load_runs):
    """trace.rrd read back (rr.chunk.RrdReader, docs/design.md "rerun"): each strategy's event marks on the
    speed, and a line of each event on /events."""
    import rerun as rr

    _, report = load_runs
    paths, lines = set(), []
    for chunk in rr.chunk.RrdReader(report.folder / "trace.rrd").stream():
        path = str(chunk.entity_path)
        paths.add(path)
        if path == "/events":
            batch = chunk.to_record_batch()
            lines += [str(row) for name in batch.schema.names if "Text" in name
                      for row in batch.column(name).to_pylist()]
    for strategy in ("clamp", "conditioned"):
        assert {f"/{strategy}/events/{mark}" for mark in ("rise", "peak", "settling", "dip", "recovery")} <= paths
        assert sum(f"{strategy}: #" in line for line in lines) == 4
