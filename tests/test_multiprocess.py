"""The controller in its own process over python-can's udp_multicast, inside a
private network namespace (scripts/netns-run): loopback only, nothing leaves
this machine. The same scenario must score exactly as over the virtual bus."""

from __future__ import annotations

import json
import signal
import sys

import pytest

from conftest import (NETNS_RUN, processes_naming, run_against_hil_controller, run_hil, run_process, set_args,
                      signal_mid_run, virtual_report)

pytestmark = pytest.mark.multiprocess

METRIC_KEYS = ("rise_time_s", "peak_time_s", "overshoot", "overshoot_pct", "settling_time_s",
               "steady_state_error", "iae", "peak_value", "final_value", "peak_torque_nm",
               "torque_limited_time_s", "saturated_time_s", "peak_integrator_nm")


def _metrics(report: dict, strategy: str) -> dict:
    return {key: report["results"][strategy][key] for key in METRIC_KEYS}


@pytest.mark.parametrize("strategy", ["conditioned", "none"])
def test_bench_managed_controller_process_scores_like_the_virtual_bus(namespace, tmp_path, strategy):
    settings = {"scenario.duration_s": 0.08}
    virtual = virtual_report("espina_table2_no_load", strategy, tmp_path / "virtual", settings)
    out = tmp_path / "udp"
    result = run_hil("run", "espina_table2_no_load", *set_args(settings), "--strategy", strategy, "-i", "udp_multicast",
                     "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["bus"]["interface"] == "udp_multicast" and report["controller"] == "process"
    assert _metrics(report, strategy) == _metrics(virtual, strategy)
    assert (out / f"trace_{strategy}.csv").read_bytes() == (tmp_path / "virtual" / f"trace_{strategy}.csv").read_bytes()


def test_hil_controller_as_an_external_process(namespace, tmp_path):
    """``hil controller`` started by hand, the bench told ``--controller external``; stopped by pid."""
    settings = {"scenario.duration_s": 0.05}
    virtual = virtual_report("espina_table2_no_load", "tracking", tmp_path / "virtual", settings)
    out = tmp_path / "external"
    result, report = run_against_hil_controller(
        out, "espina_table2_no_load", [*set_args(settings), "--strategy", "tracking"],
        ["run", "espina_table2_no_load", *set_args(settings), "--strategy", "tracking", "--controller", "external",
         "--out", str(out)])
    assert result.returncode == 0, result.stderr
    assert report["controller"] == "external"
    assert _metrics(report, "tracking") == _metrics(virtual, "tracking")


def test_an_incomplete_run_exits_non_zero_and_says_so(namespace, tmp_path):
    """Nobody answers: the run ends in one line, exit 3, a report marked incomplete and its frame log."""
    out = tmp_path / "out"
    result = run_hil("run", "espina_table2_no_load", "--set", "scenario.duration_s=0.01", "--set",
                     "scenario.startup_timeout_s=0.3", "--controller", "external", "-i", "udp_multicast", "--out",
                     str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 3, result.stderr
    assert "external: INCOMPLETE: no controller acknowledged BenchControl START within 0.3 s" in result.stderr
    assert "Traceback" not in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False and list(report["results"]) == ["external"]
    assert (out / "frames_external.blf").exists()


def test_phase_current_controller_process_scores_like_the_virtual_bus(namespace, tmp_path):
    """Fig. 13's loop with ``hil controller`` (the 16-bit PR) in its own process: the same trace, byte for byte."""
    settings = {"scenario.duration_s": 0.05}
    strategy = "pr_method2_fixed"
    virtual_report("ghoshal_fig13_current_tracking", strategy, tmp_path / "virtual", settings)
    out = tmp_path / "udp"
    result = run_hil("run", "ghoshal_fig13_current_tracking", *set_args(settings), "--strategy", strategy,
                     "-i", "udp_multicast", "--out", str(out), wrapper=[str(NETNS_RUN)])
    assert result.returncode == 0, result.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["controller"] == "process" and report["kind"] == "phase_current"
    assert (out / f"trace_{strategy}.csv").read_bytes() == (tmp_path / "virtual" / f"trace_{strategy}.csv").read_bytes()


def test_sigterm_stops_the_controller_process_too(namespace, tmp_path):
    """The bench stopped with SIGTERM mid-run stops the controller process it started (by pid) and keeps
    its data: no child outlives the bench."""
    out = tmp_path / "out"
    returncode, stderr = signal_mid_run([str(NETNS_RUN), sys.executable, "-m", "harness.cli", "run",
                                         "espina_table2_no_load", "--set", "scenario.duration_s=3.0",
                                         "--strategy", "conditioned", "-i", "udp_multicast", "--no-rrd",
                                         "--out", str(out)], signal.SIGTERM,
                                        "espina_table2_no_load / conditioned: running")
    assert returncode == 130, stderr
    # the controller was started with --account-file OUT/controller_conditioned.account.json
    assert processes_naming(str(out / "controller_conditioned.account.json")) == []
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False and report["results"]["conditioned"]["error"] == "interrupted (signal SIGTERM)"
    assert (out / "trace_conditioned.csv").is_file() and (out / "frames_conditioned.blf").is_file()


def test_udp_multicast_opens_in_the_mode_the_report_names(namespace):
    """python-can's udp_multicast defaults to CAN FD; the bench opens it classic unless --fd says so."""
    probe = ("import sys\n"
             "from harness.wire.bus import BusOptions, open_bus\n"
             "for fd in (False, True):\n"
             "    options = BusOptions(interface='udp_multicast', fd=fd).resolved()\n"
             "    bus = open_bus(options)\n"
             "    print(options.describe()['fd'], bus.protocol.name)\n"
             "    bus.shutdown()\n")
    result = run_process([str(NETNS_RUN), sys.executable, "-c", probe], 60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:2] == ["False CAN_20", "True CAN_FD"]
