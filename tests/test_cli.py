"""The ``hil`` command: a user's mistake gets one clear line and a non-zero exit, never a traceback."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import can
import pytest

from harness.kinds import load_scenario
from harness.errors import InputError
from harness.limits import trace_disk_bytes
from harness.out_folder import prepare, run_files

from conftest import ROOT, SCENARIOS, run_hil, signal_mid_run


def _one_line_error(result) -> str:
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("hil")]
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["run", "no_such_scenario", "--strategy", "clamp", "--out", "{tmp}"],
         "no_such_scenario: no such bundled scenario (bundled scenarios: espina_fig14_speed_reversal, espina_fig17_load_impact"),
        (["run", "../../x", "--strategy", "clamp", "--out", "{tmp}"], "hil: error: ../../x: no such scenario file"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "{tmp}", "-i", "nonsense"],
         "unknown CAN interface 'nonsense'"),
        (["compare", "espina_table2_no_load", "--out", "{tmp}", "--controller", "external"],
         "use 'hil run --controller external'"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "{tmp}", "--controller", "process"],
         "--controller process cannot reach a virtual bus"),
        (["run", "espina_table2_no_load", "--out", "{tmp}", "--controller", "external"],
         "an external controller cannot reach a virtual bus"),
        (["run", "espina_table2_no_load", "--out", "{tmp}"], "--strategy is required unless --controller external"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "{tmp}", "-c", "vcan0"],
         "channel 'vcan0' needs an interface"),
        (["run", "ghoshal_fig2_pi_rollover", "--strategy", "clamp", "--out", "{tmp}"],
         "strategy 'clamp' is not for open_loop scenarios; allowed: pi_float, pi_fixed"),
        (["run", "espina_table2_no_load", "--strategy", "pr_fixed", "--out", "{tmp}"],
         "strategy 'pr_fixed' is not for speed_loop scenarios; allowed: none, clamp"),
        (["controller", "--scenario", "ghoshal_fig2_pi_rollover", "--strategy", "tracking"],
         "strategy 'tracking' is not for open_loop scenarios"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "{tmp}", "-b", "-5"],
         "argument -b/--bitrate: '-5' is not a bitrate (a positive number of bit/s)"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out="],
         "argument --out: an empty path: give the output folder"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "{tmp}", "--connect", "not-a-url"],
         "argument --connect: 'not-a-url' is not a viewer URL (rerun+http://HOST:PORT/proxy)"),
        (["controller", "--scenario", "espina_table2_no_load", "--strategy", "clamp", "--answer-lag", "-3"],
         "argument --answer-lag: '-3' is not a number of periods (0 or more)"),
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "{tmp}", "--rrd", "{tmp}.toml"],
         "--rrd {tmp}.toml: expected a file name ending in .rrd (a rerun recording)"),
        # /sys refuses a new folder even to root (sysfs; read-only in a container): not writable for whoever runs
        (["run", "espina_table2_no_load", "--strategy", "clamp", "--out", "/sys/hil-bench-test"],
         "hil: error: --out /sys/hil-bench-test: cannot write there: "),
    ],
)
def test_user_mistakes_get_one_line(tmp_path, args, expected):
    result = run_hil(*[a.replace("{tmp}", str(tmp_path / "out")) for a in args])
    assert result.returncode == 2  # bad input, as argparse's usage errors
    assert expected.replace("{tmp}", str(tmp_path / "out")) in _one_line_error(result)
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_an_out_folder_that_is_a_file_or_under_one_is_refused(tmp_path):
    (tmp_path / "f").write_text("mine\n")
    for out, expected in ((tmp_path / "f", f"--out {tmp_path}/f: a file, not a folder"),
                          (tmp_path / "f" / "sub", f"--out {tmp_path}/f/sub: {tmp_path}/f is a file, not a folder")):
        result = run_hil("run", "espina_table2_no_load", "--strategy", "clamp", "--out", str(out))
        assert result.returncode == 2
        assert _one_line_error(result) == f"hil: error: {expected}"
    assert (tmp_path / "f").read_text() == "mine\n"


def test_a_scenario_that_is_a_folder_or_the_rrd_itself_is_refused(tmp_path):
    result = run_hil("run", str(tmp_path), "--strategy", "clamp", "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert _one_line_error(result) == f"hil: error: {tmp_path}: a folder, not a scenario file"
    scenario = tmp_path / "s.rrd"  # given by its path: a scenario may be named anything
    scenario.write_text((SCENARIOS / "espina_table2_1khz.toml").read_text())
    result = run_hil("run", str(scenario), "--strategy", "clamp", "--out", str(tmp_path / "out"), "--rrd", str(scenario))
    assert result.returncode == 2
    assert _one_line_error(result) == f"hil: error: --rrd {scenario}: the scenario file itself"
    assert scenario.read_text() == (SCENARIOS / "espina_table2_1khz.toml").read_text()
    assert not (tmp_path / "out").exists()


def test_a_reused_out_folder_is_refused_unless_force_which_clears_only_the_benchs_files(tmp_path):
    """A second run into a folder once left the first run's traces of other strategies beside a report that did
    not list them."""
    scenario = ["espina_table2_1khz", "--set", "scenario.duration_s=0.05"]
    out = tmp_path / "out"
    assert run_hil("compare", *scenario, "--out", str(out)).returncode == 0
    first = sorted(p.name for p in out.iterdir())
    assert "trace_none.csv" in first and "frames_tracking_gain.blf" in first and "trace.rrd" in first
    assert [p.name for p in run_files(out)] == first  # every file a run writes is one of the bench's names
    (out / ".trace_none").mkdir()  # the spill a killed run leaves
    (out / "notes.txt").write_text("mine\n")
    (out / "controller.log").write_text("mine\n")  # not one of the bench's names (controller_*.log)
    refused = run_hil("run", *scenario, "--strategy", "conditioned", "--out", str(out))
    assert refused.returncode == 2
    assert _one_line_error(refused) == (f"hil: error: --out {out}: holds another run's files (.trace_none, "
                                        "frames_clamp.blf, frames_conditioned.blf, frames_dead_zone.blf, ...); give a "
                                        "new folder, or --force to delete them")
    assert sorted(p.name for p in out.iterdir()) == sorted([*first, ".trace_none", "notes.txt", "controller.log"])
    forced = run_hil("run", *scenario, "--strategy", "conditioned", "--no-rrd", "--out", str(out), "--force")
    assert forced.returncode == 0, forced.stderr
    report = json.loads((out / "report.json").read_text())
    listed = set(report["results"]["conditioned"]["files"].values())
    assert listed == {"trace_conditioned.csv", "frames_conditioned.blf"}
    assert sorted(p.name for p in out.iterdir()) == sorted([*listed, "report.json", "report.md", "report.html",
                                                            "notes.txt", "controller.log"])
    assert (out / "notes.txt").read_text() == "mine\n"
    columns = (out / "trace_conditioned.csv").read_text().splitlines()[0].count(",") + 1
    assert (out / "trace_conditioned.csv").stat().st_size <= trace_disk_bytes(51, columns, 1)  # the estimate bounds it


def test_an_unknown_interface_in_python_cans_configuration_is_an_error_not_virtual(tmp_path, monkeypatch):
    """CAN_INTERFACE=bogus once fell back to the virtual bus without a word."""
    monkeypatch.setenv("CAN_INTERFACE", "bogus")
    result = run_hil("run", "espina_table2_no_load", "--strategy", "clamp", "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert "unknown CAN interface 'bogus' in CAN_INTERFACE" in _one_line_error(result)
    assert not (tmp_path / "out" / "report.json").exists()


def test_a_scenario_nested_too_deep_for_the_toml_parser_is_one_line(tmp_path):
    """tomllib parses nested arrays recursively: 600 levels were a RecursionError's traceback."""
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 600 + "]" * 600 + "\n")
    result = run_hil("run", str(deep), "--strategy", "clamp", "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert f"{deep}: not valid TOML here: nested too deep" in _one_line_error(result)


def test_unknown_strategy_is_a_usage_error(tmp_path):
    result = run_hil("run", "espina_table2_no_load", "--strategy", "pid", "--out", str(tmp_path))
    assert result.returncode == 2 and "invalid choice: 'pid'" in result.stderr and "Traceback" not in result.stderr


def test_bad_scenario_value_names_file_and_key(tmp_path):
    result = run_hil("run", "espina_table2_no_load", "--set", "controller.ki_nm_per_rad=0", "--strategy", "clamp",
                     "--out", str(tmp_path / "out"))
    line = _one_line_error(result)
    path = load_scenario("espina_table2_no_load").path
    assert line == f"hil: error: {path}: [controller] ki_nm_per_rad: expected a number > 0, got 0"


def test_run_writes_the_outputs_and_prints_the_table(tmp_path):
    out = tmp_path / "out"
    result = run_hil("run", "espina_table2_no_load", "--set", "scenario.duration_s=0.07", "--strategy", "conditioned",
                     "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "t_r (ms)" in result.stdout and "(50.9)" in result.stdout
    assert sorted(p.name for p in out.iterdir()) == [
        "frames_conditioned.blf", "report.html", "report.json", "report.md", "trace.rrd", "trace_conditioned.csv"]
    assert json.loads((out / "report.json").read_text())["results"]["conditioned"]["complete"] is True


def test_an_interrupted_run_keeps_its_frame_log_and_a_report_marked_incomplete(tmp_path):
    out = tmp_path / "out"
    process = subprocess.Popen(  # 3 s, 30000 ticks: the signal lands mid-run
        [sys.executable, "-m", "harness.cli", "compare", "espina_table2_no_load", "--set", "scenario.duration_s=3.0",
         "--out", str(out)],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        for line in process.stderr:  # wait for the event, not for a time
            if line.startswith("espina_table2_no_load / none: running"):
                break
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
        process.wait()
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False
    assert report["results"]["none"]["error"] == "interrupted by the user"
    assert list(report["results"]) == ["none"]  # compare stops at the interrupted strategy
    frames = list(can.LogReader(str(out / "frames_none.blf")))
    assert frames[0].arbitration_id in (0x0F0, 0x010)  # the handshake's SpeedReference or BenchControl
    feedback = sum(f.arbitration_id == 0x100 for f in frames)
    ticks = len((out / "trace_none.csv").read_text().splitlines()) - 1
    assert ticks < 30001 and feedback in (ticks, ticks + 1)  # stopped early, every tick's frame logged


def test_run_of_a_figure_prints_its_table(tmp_path):
    out = tmp_path / "out"
    result = run_hil("compare", "ghoshal_fig2_pi_rollover", "--set", "scenario.duration_s=0.4", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("Fig. 2: PI with saturation") and "1st rollover (ms)" in result.stdout
    assert "no rerun recording" not in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert list(report["results"]) == ["pi_fixed", "pi_float"]          # the scenario's own strategies
    assert report["results"]["pi_fixed"]["first_rollover_s"] == pytest.approx(0.3416)


def test_tune_prints_the_papers_gains_and_the_1khz_retune():
    paper = run_hil("tune", "--wn", "392", "--friction", "0.05")
    assert paper.returncode == 0 and "Kp = 0.39343 N.m.s/rad" in paper.stdout and "Ki = 122.931 N.m/rad" in paper.stdout
    retuned = run_hil("tune", "--period", "1e-3", "--delay-periods", "1")
    assert "wn 276.2 rad/s" in retuned.stdout and "Kp = 0.220925" in retuned.stdout and "Ki = 25.2824" in retuned.stdout
    scenario = load_scenario("espina_table2_1khz")  # the scenario carries these gains, to four digits
    assert scenario.controller.gains.kp_nm_s_per_rad == pytest.approx(0.220925, abs=5e-5)
    assert scenario.controller.gains.ki_nm_per_rad == pytest.approx(25.2824, abs=5e-3)
    impossible = run_hil("tune", "--wn", "10", "--zeta", "0.1", "--friction", "0.05")
    assert impossible.returncode == 2 and "the plant alone is more damped" in _one_line_error(impossible)


def test_a_run_stopped_with_sigterm_keeps_its_data_like_ctrl_c(tmp_path):
    """SIGTERM takes Ctrl-C's path: the trace so far, the frame log and a report marked incomplete with the
    reason (tests/test_stops.py has every other kind of stop)."""
    out = tmp_path / "out"
    returncode, stderr = signal_mid_run([sys.executable, "-m", "harness.cli", "run", "espina_table2_no_load", "--set",
                                         "scenario.duration_s=3.0", "--strategy", "tracking", "--no-rrd", "--out",
                                         str(out)], signal.SIGTERM,
                                        "espina_table2_no_load / tracking: running")
    assert returncode == 130, stderr
    assert "Traceback" not in stderr
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False and report["stopped"] == "interrupted (signal SIGTERM)"
    assert report["results"]["tracking"]["error"] == "interrupted (signal SIGTERM)"
    ticks = len((out / "trace_tracking.csv").read_text().splitlines()) - 1
    feedback = sum(f.arbitration_id == 0x100 for f in can.LogReader(str(out / "frames_tracking.blf")))
    assert ticks < 30001 and feedback in (ticks, ticks + 1)  # the signal may come before the first tick
    assert not (out / ".trace_tracking").exists()


def test_viewer_urls_are_those_rerun_takes():
    """rerun 0.41's connect_grpc: scheme rerun://, rerun+http:// or rerun+https://, a host, the path /proxy."""
    from harness.view.options import viewer_url

    for good in ("rerun+http://127.0.0.1:9876/proxy", "rerun://localhost:9876/proxy", "rerun+https://host/proxy"):
        assert viewer_url(good) == good
    for bad in ("not-a-url", "http://127.0.0.1:9876/proxy", "rerun+http://127.0.0.1:9876", "rerun+http:///proxy"):
        with pytest.raises(ValueError, match="is not a viewer URL"):
            viewer_url(bad)


def test_a_run_whose_traces_would_not_fit_on_the_disk_is_refused(tmp_path):
    free = shutil.disk_usage(tmp_path).free
    with pytest.raises(InputError, match=r"--out .*: the run's traces need up to .* GB and 1.07 GB are kept free "
                                         r"\(harness/limits.py\), but the disk has .* GB free"):
        prepare(tmp_path / "out", needed_bytes=free)
    prepare(tmp_path / "out")  # the folder was made and is writable: the next check passes


def test_a_reader_that_stops_early_gets_no_traceback():
    """``hil scenarios | head``: the pipe's reader is gone before hil writes (closed here before the child has
    even imported the bench): hil ends quietly, status 1, no traceback."""
    process = subprocess.Popen([sys.executable, "-m", "harness.cli", "scenarios"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    process.stdout.close()
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=120) == 1 and stderr == "", stderr
