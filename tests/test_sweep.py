"""hil sweep (harness.sweep) and its executors (harness.executors): the sweep file, the same table on the
process pool and on a Dask cluster, each run the bench's own, retries, and a sweep killed and resumed.

The reference for a run's scores is the bench itself run the ordinary way (run_scenario with the point's
overrides, conftest.virtual_report): a sweep's point must be that run, bit for bit, whichever executor ran it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, run_hil, virtual_report
from harness import api
from harness.errors import InputError
from harness.executors import DaskCluster, ProcessPool, make_executor
from harness.sweep.files import JOURNAL, RESULTS_CSV, SWEEP_JSON
from harness.sweep.runner import read_journal, read_table, sweep
from harness.sweep.spec import SweepError, load_sweep
from test_stops import Bench as HilProcess

import sweep_tasks

INERTIA = "plant.motor.inertia_kg_m2"
TABLE1_INERTIA_KG_M2 = 0.8e-3  # plant/presets/espina_table1.toml: Espina et al., Table I


def sweep_file(folder: Path, body: str, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(body))
    return path


#: Table II's step, shortened to its transient (t_r 50 ms at the nominal inertia, about 65 ms at 1.3 times): 2 x 2.
SMALL = """
    [sweep]
    scenario = "espina_table2_no_load"
    strategies = ["clamp", "conditioned"]

    [settings]
    "scenario.duration_s" = 0.09

    [[axes]]
    path = "plant.motor.inertia_kg_m2"
    relative = true
    values = [0.7, 1.3]
"""


def test_a_grid_is_every_combination_in_order_with_numpy_s_ranges(tmp_path):
    spec = load_sweep(sweep_file(tmp_path, """
        [sweep]
        scenario = "espina_table2_no_load"
        [[axes]]
        path = "plant.motor.inertia_kg_m2"
        linear = { start = 0.4e-3, stop = 1.2e-3, count = 5 }
        [[axes]]
        path = "controller.torque_limit_nm"
        log = { start = 1.0, stop = 4.0, count = 3 }
        [[axes]]
        path = "plant.motor.viscous_friction_nm_s"
        values = [0.0, 1e-4]
    """))
    points = spec.points()
    inertia, limit, friction = np.linspace(0.4e-3, 1.2e-3, 5), np.geomspace(1.0, 4.0, 3), [0.0, 1e-4]
    assert [p.index for p in points] == list(range(5 * 3 * 2))
    expected = [(a, b, c) for a in inertia for b in limit for c in friction]  # the first axis slowest
    assert [tuple(v for _, v in p.values) for p in points] == expected
    assert spec.sample == "grid" and spec.seed is None


def test_a_random_sample_is_drawn_from_its_seed_within_each_range(tmp_path):
    body = """
        [sweep]
        scenario = "espina_table2_no_load"
        sample = "random"
        points = 400
        seed = {seed}
        [[axes]]
        path = "plant.motor.inertia_kg_m2"
        relative = true
        linear = {{ start = 0.5, stop = 1.5 }}
        [[axes]]
        path = "controller.torque_limit_nm"
        log = {{ start = 0.5, stop = 8.0 }}
        [[axes]]
        path = "controller.kp_nm_s_per_rad"
        values = [0.3, 0.393, 0.5]
    """
    first = load_sweep(sweep_file(tmp_path, body.format(seed=7), "a.toml")).points()
    again = load_sweep(sweep_file(tmp_path, body.format(seed=7), "b.toml")).points()
    other = load_sweep(sweep_file(tmp_path, body.format(seed=8), "c.toml")).points()
    assert first == again and first != other
    columns = np.array([[v for _, v in p.values] for p in first])
    assert columns[:, 0].min() >= 0.5 and columns[:, 0].max() <= 1.5
    assert columns[:, 1].min() >= 0.5 and columns[:, 1].max() <= 8.0
    assert set(columns[:, 2]) == {0.3, 0.393, 0.5}
    # log-uniform: half the draws below the geometric mean (2.0), within 4 standard deviations of a binomial
    below = int((columns[:, 1] < 2.0).sum())
    assert abs(below - 200) <= 4 * math.sqrt(400 * 0.25)


@pytest.mark.parametrize("axis, message", [
    ('path = "plant.motor.inertia"\nvalues = [1e-3]', "plant.motor.inertia"),
    ('path = "plant.motor.inertia_kg_m2"\nvalues = [1e-3, -1e-3]', "[[axes]] plant.motor.inertia_kg_m2 = -0.001: "),
    ('path = "controler.kp_nm_s_per_rad"\nvalues = [0.3]', "controler"),
    ('path = "plant.motor.inertia_kg_m2"\nlinear = { start = 1, stop = 2 }', "count"),
])
def test_a_bad_axis_is_one_line_and_exit_status_2(tmp_path, axis, message):
    path = sweep_file(tmp_path, f'[sweep]\nscenario = "espina_table2_no_load"\n[[axes]]\n{axis}\n')
    result = run_hil("sweep", str(path), "--out", str(tmp_path / "out"), timeout_s=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error: ") and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_the_sweep_file_s_own_mistakes_are_sweep_errors(tmp_path):
    with pytest.raises(SweepError, match="seed"):
        load_sweep(sweep_file(tmp_path, '[sweep]\nscenario = "x"\nsample = "random"\npoints = 3\n'
                                        '[[axes]]\npath = "a.b"\nvalues = [1]\n'))
    with pytest.raises(SweepError, match="swept twice"):
        load_sweep(sweep_file(tmp_path, '[sweep]\nscenario = "x"\n[[axes]]\npath = "a.b"\nvalues = [1]\n'
                                        '[[axes]]\npath = "a.b"\nvalues = [2]\n'))
    with pytest.raises(InputError, match="--scheduler"):
        make_executor("dask")
    with pytest.raises(InputError, match="tcp://HOST:PORT"):
        make_executor("dask", scheduler="localhost")  # before any connection is tried


@pytest.fixture(scope="module")
def small_pool_sweep(tmp_path_factory):
    """SMALL on the process pool (two workers): the table every other path must give."""
    folder = tmp_path_factory.mktemp("sweep-pool")
    path = sweep_file(folder, SMALL)
    outcome = api.sweep(path, folder / "out", workers=2)
    return load_sweep(path), folder / "out", outcome


def test_each_point_is_the_bench_s_own_run_bit_for_bit(small_pool_sweep, tmp_path):
    spec, out, outcome = small_pool_sweep
    assert outcome.complete and outcome.failed == 0 and len(outcome.rows) == 4
    rows = read_table(out / RESULTS_CSV)
    assert [(r["point"], r["strategy"]) for r in rows] == [(0, "clamp"), (0, "conditioned"), (1, "clamp"),
                                                           (1, "conditioned")]
    for row in rows:
        overrides = {"scenario.duration_s": 0.09, INERTIA: row[INERTIA] * TABLE1_INERTIA_KG_M2}
        reference = virtual_report("espina_table2_no_load", row["strategy"], tmp_path / f"{row['point']}-{row['strategy']}",
                                   overrides)["results"][row["strategy"]]
        for name in ("rise_time_s", "peak_time_s", "overshoot", "settling_time_s", "iae", "peak_torque_nm"):
            assert row[name] == reference[name] or (math.isnan(row[name]) and reference[name] is None), name
        assert row["complete"] and row["attempts"] == 1
    # a heavier rotor rises more slowly under the same torque limit (Espina et al., eq (1)): t_r grows
    for strategy in ("clamp", "conditioned"):
        light, heavy = (r for r in rows if r["strategy"] == strategy)
        assert heavy["rise_time_s"] > light["rise_time_s"]
    document = json.loads((out / SWEEP_JSON).read_text())
    assert document["complete"] and document["runs_done"] == 4
    assert document["base_values"] == {INERTIA: TABLE1_INERTIA_KG_M2}


def test_a_dask_cluster_gives_the_pool_s_table_bit_for_bit(small_pool_sweep, tmp_path):
    """A dask.distributed LocalCluster started here (its scheduler and workers on 127.0.0.1)."""
    distributed = pytest.importorskip("distributed")  # the test extra installs it: CI runs this test
    spec, pool_out, _ = small_pool_sweep
    # two threads in one worker process: two runs at once in one process, each on a virtual channel of its own
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        executor = make_executor("dask", scheduler=cluster.scheduler_address)
        assert isinstance(executor, DaskCluster) and executor.workers == 2
        outcome = sweep(spec, tmp_path / "out", executor)
        kept = load_sweep(sweep_file(tmp_path, SMALL.replace("[settings]", "keep_files = true\n    [settings]"),
                                     "kept.toml"))
        with pytest.raises(SweepError, match="keep_files"):  # its workers may not start a frame-log writer
            sweep(kept, tmp_path / "kept", make_executor("dask", scheduler=cluster.scheduler_address))
    assert outcome.complete and outcome.failed == 0
    assert (tmp_path / "out" / RESULTS_CSV).read_bytes() == (pool_out / RESULTS_CSV).read_bytes()


def test_a_task_that_fails_is_retried_once_then_reported(tmp_path):
    folders = {name: tmp_path / name for name in ("once", "always", "dies")}
    for folder in folders.values():
        folder.mkdir()
    with ProcessPool(2) as pool:
        outcomes = {o.key: o for o in pool.run(sweep_tasks.fails_once, {"once": folders["once"]})}
        outcomes |= {o.key: o for o in pool.run(sweep_tasks.always_fails, {"always": folders["always"]})}
        outcomes |= {o.key: o for o in pool.run(sweep_tasks.kills_its_worker_once, {"dies": folders["dies"]})}
        squares = {o.key: o.result for o in pool.run(sweep_tasks.square, {str(i): i for i in range(6)})}
    assert outcomes["once"].ok and outcomes["once"].result == "second try" and outcomes["once"].attempts == 2
    assert not outcomes["always"].ok and outcomes["always"].attempts == 2
    assert outcomes["always"].error == "RuntimeError: this task always fails"
    assert outcomes["dies"].ok and outcomes["dies"].attempts == 2  # on a new pool: the first one broke
    assert squares == {str(i): i * i for i in range(6)}  # the new pool works on
    assert [len(list(f.iterdir())) for f in folders.values()] == [2, 2, 2]


def test_a_task_that_kills_its_worker_costs_its_neighbours_nothing(tmp_path):
    """The tasks in the pool when a worker dies die with it; each is run again by itself, uncharged, and only
    the one that kills its worker alone is charged and, twice, reported."""
    killer = tmp_path / "killer"
    killer.mkdir()
    tasks = {"killer": killer, **{str(i): i for i in range(8)}}
    with ProcessPool(2) as pool:
        outcomes = {o.key: o for o in pool.run(sweep_tasks.kills_its_worker_or_squares, tasks)}
    assert not outcomes["killer"].ok and outcomes["killer"].attempts == 2
    assert outcomes["killer"].error.startswith("BrokenProcessPool: ")
    assert {key: (o.result, o.attempts) for key, o in outcomes.items() if key != "killer"} == {
        str(i): (i * i, 1) for i in range(8)}
    assert len(list(killer.iterdir())) >= 2  # it ran at least twice (more if it broke the pool beside others)


def test_a_worker_ends_with_its_bench_even_when_the_stop_signals_are_held(tmp_path):
    """The kernel's parent-death SIGTERM is held back while a run writes itself up; the worker's lifeline thread,
    on the bench's sentinel, ends it all the same when the bench is killed."""
    bench = subprocess.Popen([sys.executable, str(Path(sweep_tasks.__file__)), str(tmp_path)],
                             env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (marks := list(tmp_path.glob("worker-*"))):
            assert time.monotonic() < deadline, "the worker never started its task"
            with contextlib.suppress(subprocess.TimeoutExpired):  # between two looks at the folder, over at once
                bench.wait(timeout=0.05)                           # if the bench ends (the assert below says so)
            assert bench.returncode is None, "the bench ended before its worker started its task"
        worker = int(marks[0].name.split("-")[1])
        pidfd = os.pidfd_open(worker)
        bench.kill()
        bench.wait()
        ended, _, _ = select.select([pidfd], [], [], 60)
        os.close(pidfd)
        assert ended, f"worker {worker} outlived its bench"
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait()


def _stop_the_worker(bench: HilProcess) -> int:
    """Note the bench's children, and stop (SIGSTOP) its one pool worker: no run ends until it is continued."""
    bench.look()
    workers = [child.pid for child in bench.children if "spawn_main" in child.command]
    assert len(workers) == 1, bench.children
    os.kill(workers[0], signal.SIGSTOP)
    return workers[0]


#: Six runs of Table II's whole step, one worker (stopped while the bench is signalled: _stop_the_worker).
RESUMABLE = """
    [sweep]
    scenario = "espina_table2_no_load"
    strategies = ["conditioned"]
    [[axes]]
    path = "plant.motor.inertia_kg_m2"
    relative = true
    values = [0.6, 0.8, 1.0, 1.2, 1.4, 1.6]
"""


def _resumable(tmp_path: Path) -> Path:
    return sweep_file(tmp_path, RESUMABLE)


@pytest.fixture(scope="module")
def resumable_reference(tmp_path_factory):
    """RESUMABLE's table, run without a stop."""
    folder = tmp_path_factory.mktemp("resumable")
    return api.sweep(sweep_file(folder, RESUMABLE), folder / "out", workers=2).out / RESULTS_CSV


def test_a_killed_sweep_resumes_without_redoing_its_finished_runs(tmp_path, resumable_reference):
    path = _resumable(tmp_path)
    out = tmp_path / "out"
    bench = HilProcess(["sweep", str(path), "--out", str(out), "--workers", "1"])
    bench.wait_for_line("sweep: 2/6 runs")
    worker = _stop_the_worker(bench)  # no run ends meanwhile, however slowly the test goes on
    bench.send(signal.SIGKILL)
    os.kill(worker, signal.SIGCONT)
    status, _ = bench.finish()  # fails if the worker outlived it
    assert status == -signal.SIGKILL
    before = read_journal(out)
    assert 2 <= len(before) <= 3  # the two the line counted, and the one the worker may have sent meanwhile
    result = run_hil("sweep", str(path), "--out", str(out), "--workers", "1", timeout_s=300)
    assert result.returncode == 0, result.stderr
    assert f"{len(before)} of 6 runs are in" in result.stderr
    lines = (out / JOURNAL).read_text().splitlines()
    keys = [json.loads(line)["key"] for line in lines]
    assert len(keys) == len(set(keys)) == 6  # each run once: the finished ones were not run again
    assert (out / RESULTS_CSV).read_bytes() == resumable_reference.read_bytes()


def test_a_sigterm_leaves_the_table_and_an_incomplete_page_then_resumes(tmp_path, resumable_reference):
    path = _resumable(tmp_path)
    out = tmp_path / "out"
    bench = HilProcess(["sweep", str(path), "--out", str(out), "--workers", "1"])
    bench.wait_for_line("sweep: 1/6 runs")
    worker = _stop_the_worker(bench)
    bench.send(signal.SIGTERM)
    os.kill(worker, signal.SIGCONT)  # the bench has stopped taking results: it ends the worker
    status, stderr = bench.finish()
    assert status == 130, stderr
    assert "the same command resumes" in stderr
    document = json.loads((out / SWEEP_JSON).read_text())
    assert not document["complete"] and 1 <= document["runs_done"] < 6
    assert len(read_table(out / RESULTS_CSV)) == document["runs_done"]
    assert "INCOMPLETE" in (out / "sweep.html").read_text()
    again = run_hil("sweep", str(path), "--out", str(out), timeout_s=300)
    assert again.returncode == 0, again.stderr
    assert json.loads((out / SWEEP_JSON).read_text())["complete"]
    assert (out / RESULTS_CSV).read_bytes() == resumable_reference.read_bytes()


def test_another_sweep_s_folder_is_refused(small_pool_sweep, tmp_path):
    _, out, _ = small_pool_sweep
    other = _resumable(tmp_path)
    result = run_hil("sweep", str(other), "--out", str(out), timeout_s=120)
    assert result.returncode == 2 and "holds another sweep's results" in result.stderr, result.stderr


def test_the_conditioned_pi_s_overshoot_depends_less_on_the_inertia_than_tracking_s(tmp_path):
    """Espina et al., Section VI: tracking "strongly depends on the plant parameters", the conditioned PI is
    "more parameter independent". Table II's full step at 0.5, 1 and 1.5 times Table I's inertia (the README's
    21-point map has these three among its points): the spread of M_p over them, from the rows themselves, is
    sweep.json's, and the conditioned PI's is less than half the tracking strategy's (0.60 against 1.36 rad/s
    on the 21 points)."""
    path = sweep_file(tmp_path, """
        [sweep]
        scenario = "espina_table2_no_load"
        strategies = ["conditioned", "tracking"]
        [[axes]]
        path = "plant.motor.inertia_kg_m2"
        relative = true
        values = [0.5, 1.0, 1.5]
    """)
    outcome = api.sweep(path, tmp_path / "out")
    assert outcome.complete and outcome.failed == 0
    overshoot = {strategy: [r["overshoot"] for r in outcome.rows if r["strategy"] == strategy]
                 for strategy in ("conditioned", "tracking")}
    spreads = {strategy: max(values) - min(values) for strategy, values in overshoot.items()}
    summary = json.loads((tmp_path / "out" / SWEEP_JSON).read_text())["summary"]["axes"][INERTIA]["strategies"]
    for strategy, spread in spreads.items():
        assert summary[strategy]["overshoot"]["spread"] == spread
    assert spreads["conditioned"] < 0.5 * spreads["tracking"]
    # tracking's overshoot grows with the inertia it was not tuned for (0.21, 1.26, 1.56 rad/s)
    assert overshoot["tracking"] == sorted(overshoot["tracking"])


def test_a_journal_line_a_kill_cut_short_is_dropped_and_its_run_done_again(small_pool_sweep, tmp_path):
    spec, pool_out, _ = small_pool_sweep
    out = tmp_path / "out"
    shutil.copytree(pool_out, out)
    lines = (out / JOURNAL).read_text().splitlines(keepends=True)
    (out / JOURNAL).write_text("".join(lines[:-1]) + lines[-1][:25])  # the last run's line, half written
    outcome = sweep(spec, out, ProcessPool(1))
    assert outcome.complete
    again = (out / JOURNAL).read_text().splitlines()
    assert len(again) == 4 and all(json.loads(line)["key"] for line in again)
    assert (out / RESULTS_CSV).read_bytes() == (pool_out / RESULTS_CSV).read_bytes()


def test_a_resumed_sweep_whose_scenario_changed_is_refused(small_pool_sweep, tmp_path):
    """The same sweep file over a base scenario edited since: its table would mix two plants."""
    scenario = tmp_path / "table2.toml"
    shutil.copy(ROOT / "scenarios" / "espina_table2_no_load.toml", scenario)
    path = sweep_file(tmp_path, SMALL.replace('"espina_table2_no_load"', '"table2.toml"'))
    assert api.sweep(path, tmp_path / "out", workers=1).complete
    scenario.write_text(scenario.read_text().replace("kp_nm_s_per_rad = 0.393", "kp_nm_s_per_rad = 0.4"))
    result = run_hil("sweep", str(path), "--out", str(tmp_path / "out"), timeout_s=120)
    assert result.returncode == 2 and "its base scenario has changed since" in result.stderr, result.stderr


def test_a_sweep_of_another_kind_meets_ghoshal_s_eq_9_at_every_point(tmp_path):
    """Ghoshal and John, eq (9): a tracking PI held in saturation by a constant error E settles at
    Y_ss = Y_max + E / K_lim. Fig. 6's open loop (E = 1.25 V, Y_max = 5 V, 1 s) over K_lim: the floating-point
    PI's final output at each point is eq (9)'s within the telemetry's quantum (0.001 V, OutputA of the DBC)."""
    path = sweep_file(tmp_path, """
        [sweep]
        scenario = "ghoshal_fig6_pi_tracking"
        strategies = ["pi_tracking_float"]
        [[axes]]
        path = "controller.k_lim"
        values = [0.5, 1.0, 2.0, 4.0]
    """)
    outcome = api.sweep(path, tmp_path / "out", workers=2)
    assert outcome.complete and len(outcome.rows) == 4
    for row in outcome.rows:
        assert row["final_output_v"] == pytest.approx(5.0 + 1.25 / row["controller.k_lim"], abs=0.001 + 1e-9)
    page = (tmp_path / "out" / "sweep.md").read_text()
    assert "final_output" in page and "Espina" not in page  # its own kind's scores; no claim of the other paper


def test_a_dry_run_lists_the_points_and_runs_nothing(tmp_path):
    result = run_hil("sweep", str(ROOT / "examples" / "sweeps" / "espina_random_plant.toml"), "--dry-run",
                     timeout_s=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("espina_random_plant: 40 points (a random sample, seed 20261223) x 2 strategies")
    assert len(lines) == 1 + 20 + 1 and lines[-1] == "  ... and 20 more"
    # the relative axis's factor, then in brackets the inertia the scenario gets (x Table I's 0.8e-3 kg.m^2)
    factor, inertia = re.search(r"plant.motor.inertia_kg_m2=([0-9.e-]+) \(([0-9.e-]+)\)", lines[1]).groups()
    assert float(inertia) == pytest.approx(float(factor) * TABLE1_INERTIA_KG_M2, rel=1e-5)


def test_a_kept_run_is_hil_run_s_trace_and_frames(tmp_path):
    """keep_files: a point's trace file is byte for byte, and its frame log frame for frame, what hil run writes
    with the point's settings (docs/sweeps.md: "the same run, bit for bit, frames and trace included")."""
    import can

    path = sweep_file(tmp_path, SMALL.replace("[settings]", "keep_files = true\n    [settings]")
                      .replace('strategies = ["clamp", "conditioned"]', 'strategies = ["conditioned"]')
                      .replace("values = [0.7, 1.3]", "values = [1.3]"))
    assert api.sweep(path, tmp_path / "out", workers=1).complete
    kept = tmp_path / "out" / "runs" / "000000-conditioned"
    overrides = {"scenario.duration_s": 0.09, INERTIA: 1.3 * TABLE1_INERTIA_KG_M2}
    virtual_report("espina_table2_no_load", "conditioned", tmp_path / "run", overrides)
    name = "trace_conditioned.csv"
    assert (kept / name).read_bytes() == (tmp_path / "run" / name).read_bytes()

    def frames(blf: Path) -> list[tuple]:
        return [(m.arbitration_id, bytes(m.data), m.is_rx) for m in can.BLFReader(str(blf))]

    ours, theirs = frames(kept / "frames_conditioned.blf"), frames(tmp_path / "run" / "frames_conditioned.blf")
    assert len(ours) > 1000 and ours == theirs


def test_a_folder_with_a_sweep_s_names_but_no_sweep_json_is_not_emptied(tmp_path):
    """Files under a sweep's names (results.csv, runs/) but no sweep.json: another program's, or a sweep's that
    lost its identity. Refused, and nothing deleted, unless --force; an empty runs/ alone (a sweep killed as it
    started) is no obstacle."""
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / "mine.txt").write_text("a user's file")
    (out / "results.csv").write_text("a user's table")
    path = sweep_file(tmp_path, SMALL)
    result = run_hil("sweep", str(path), "--out", str(out), timeout_s=120)
    assert result.returncode == 2 and "no sweep.json" in result.stderr, result.stderr
    assert (out / "runs" / "mine.txt").exists() and (out / "results.csv").read_text() == "a user's table"
    empty = tmp_path / "empty"
    (empty / "runs").mkdir(parents=True)
    assert api.sweep(path, empty, workers=1).complete
