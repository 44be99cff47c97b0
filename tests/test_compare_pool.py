"""hil compare on a process pool (harness.bench._PooledRuns): the serial compare's results bit for bit.

The same scenario compared in turn and on two workers gives the same report.json (every number exactly,
the wall-clock timing aside), byte-identical trace files, the same frames in the BLF files (their
timestamps are the wall clock's) and a trace.rrd with the same entities, rows and speed values (rerun's
own reader). A task that fails is retried, then reported incomplete with its error; a SIGTERM ends the
workers, writes the report marked stopped and leaves no process behind.
"""

from __future__ import annotations

import json
import signal
import warnings
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest
import rerun as rr

from harness.api import Bench
from harness.bench import default_strategies
from harness.kinds import load_scenario

from pool_laws import Proportional, UnpicklableInWorker
from test_stops import EXIT_INTERRUPTED, Bench as HilProcess, _processes

SCENARIO = "espina_table2_no_load"
SHORT = {"scenario.duration_s": 0.08}


def _results(folder: Path) -> dict:
    """report.json's results, each without its timing (the wall clock's)."""
    results = json.loads((folder / "report.json").read_text())["results"]
    return {name: {key: value for key, value in result.items() if key != "timing"} for name, result in results.items()}


def _frames(path: Path) -> list[tuple]:
    return [(m.arbitration_id, m.is_extended_id, m.is_rx, m.dlc, bytes(m.data)) for m in can.BLFReader(str(path))]


def _recording(path: Path) -> tuple[Counter, dict[str, np.ndarray]]:
    """The rows by entity path of a .rrd (its static chunks aside), and each speed series' values."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a file without its footer
        reader = rr.chunk.RrdReader(path)
    rows: Counter = Counter()
    speeds: dict[str, list] = {}
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        path_text = str(chunk.entity_path)
        batch = chunk.to_record_batch()
        rows[path_text] += batch.num_rows
        if path_text.endswith("/plant/speed"):
            column = next(name for name in batch.schema.names if "Scalars:scalars" in name)
            speeds.setdefault(path_text, []).extend(v[0] for v in batch.column(column).to_pylist())
    return rows, {key: np.array(values) for key, values in speeds.items()}


@pytest.mark.bus
def test_the_pool_gives_the_serial_compare_bit_for_bit(tmp_path):
    laws = [Proportional(0.3)]
    scenario = load_scenario(SCENARIO, SHORT)
    controllers = [*default_strategies(scenario), *laws]
    serial = Bench(tmp_path, workers=1, page=False).compare(scenario, controllers, folder=tmp_path / "serial")
    pooled = Bench(tmp_path, workers=2, page=False).compare(scenario, controllers, folder=tmp_path / "pool")
    assert serial.complete and pooled.complete
    assert list(pooled.results) == list(serial.results) == [*default_strategies(scenario), "proportional"]
    assert _results(tmp_path / "pool") == _results(tmp_path / "serial")  # every metric exactly, NaN as null
    for name in serial.results:
        serial_trace = (tmp_path / "serial" / f"trace_{name}.csv").read_bytes()
        assert (tmp_path / "pool" / f"trace_{name}.csv").read_bytes() == serial_trace, name
        frames = _frames(tmp_path / "serial" / f"frames_{name}.blf")
        assert len(frames) > 2 * round(0.08 / scenario.control_period_s)  # feedback and command each tick
        assert _frames(tmp_path / "pool" / f"frames_{name}.blf") == frames, name
    serial_rows, serial_speeds = _recording(tmp_path / "serial" / "trace.rrd")
    pooled_rows, pooled_speeds = _recording(tmp_path / "pool" / "trace.rrd")
    assert pooled_rows == serial_rows
    assert serial_rows["/none/plant/speed"] == round(0.08 / scenario.control_period_s) + 1
    assert set(pooled_speeds) == {f"/{name}/plant/speed" for name in serial.results}
    for path, values in serial_speeds.items():
        np.testing.assert_array_equal(pooled_speeds[path], values)


@pytest.mark.bus
def test_a_task_that_fails_twice_is_reported_incomplete_with_its_error(tmp_path):
    """The controller's unpickling kills its worker (concurrent.futures' worker dies on a task it cannot
    read): the pool is made again, the task retried once, then its run reported incomplete, never lost. The
    run that shared the broken pool is run again, uncharged (harness.executors), and completes."""
    report = Bench(tmp_path, workers=2, page=False, rrd=False).compare(
        SCENARIO, ["none", UnpicklableInWorker(0.3)], overrides=SHORT, folder=tmp_path / "c")
    broken = report.results["broken"]
    assert not broken.complete
    assert broken.error.startswith("BrokenProcessPool: ") and broken.error.endswith("(the run failed 2 times)")
    saved = json.loads((tmp_path / "c" / "report.json").read_text())
    assert saved["complete"] is False and saved["stopped"] is None
    assert list(saved["results"]) == ["none", "broken"]
    assert report.results["none"].complete
    assert saved["results"]["broken"]["files"] == {} and saved["results"]["broken"]["timing"]["periods"] == 0


def test_workers_must_be_a_whole_number_of_at_least_one(tmp_path):
    from harness.errors import InputError

    for bad in (0, -1, 1.5, True):
        with pytest.raises(InputError):
            Bench(tmp_path, workers=bad)


@pytest.mark.bus
def test_a_sigterm_ends_the_workers_and_writes_the_report_marked_stopped(tmp_path):
    out = tmp_path / "out"
    bench = HilProcess(["compare", SCENARIO, "--set", "scenario.duration_s=2.0", "--workers", "2",
                        "--out", str(out)])
    bench.wait_for_line(f"{SCENARIO} / ")  # a first run is in, the next ones are running
    bench.look()
    bench.send(signal.SIGTERM)
    returncode, stderr = bench.finish()
    assert returncode == EXIT_INTERRUPTED, stderr
    assert "Traceback" not in stderr, stderr
    # An ended worker leaves its frame-log ring to multiprocessing's resource tracker, which unlinks it
    # (and says so) as the bench exits: nothing stays in /dev/shm.
    assert bench.leaked_shared_memory() == []
    assert [pid for pid, _ in _processes().items() if _group(pid) == bench.process.pid] == []
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False and report["stopped"] == "interrupted (signal SIGTERM)"
    strategies = default_strategies(load_scenario(SCENARIO))
    assert list(report["results"]) == strategies  # in their order, whichever ended first
    unfinished = [name for name, result in report["results"].items() if not result["complete"]]
    assert unfinished, "the SIGTERM came after every run"
    for name, result in report["results"].items():
        if result["complete"]:
            rows = len((out / result["files"]["trace"]).read_text().splitlines()) - 1
            assert rows == 20001
            assert len(list(can.BLFReader(str(out / result["files"]["frames"])))) == result["timing"]["frames_logged"]
        else:
            assert result["error"] == "interrupted (signal SIGTERM)" and result["files"] == {}


def _group(pid: int) -> int | None:
    """The process group of ``pid`` (None once it is gone, or a zombie's)."""
    try:
        state, _, group = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[:3]
    except OSError:
        return None
    return None if state in "ZX" else int(group)
