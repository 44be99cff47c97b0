"""Shared fixtures: paths from this file (never the working directory), a runner of the ``hil`` command, and
scenario overrides as its ``--set`` arguments."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
NETNS_RUN = ROOT / "scripts" / "netns-run"


@pytest.fixture(autouse=True)
def stop_handlers():
    """``harness.cli.main`` run in this process installs its stop handlers and, as it ends, ignores the stop
    signals (SIGINT, SIGTERM, SIGHUP): every test gets pytest's back, or the processes the next tests start
    would inherit a SIGTERM they ignore (and a bench stopped by pid would never stop)."""
    from harness.lifeline import STOP_SIGNALS

    saved = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


def set_args(overrides: Mapping[str, Any]) -> list[str]:
    """``overrides`` (``load_scenario``'s dotted keys) as ``hil``'s ``--set KEY=VALUE`` arguments."""
    from harness.schema import toml_value

    return [arg for key, value in overrides.items() for arg in ("--set", f"{key}={toml_value(value)}")]


def virtual_report(scenario: str | Path, strategy: str, out: Path, overrides: Mapping[str, Any] | None = None) -> dict:
    """``strategy`` on ``scenario`` (a bundled name or a path; ``overrides`` set over it) in this process over
    python-can's virtual bus: the reference every other bus is compared with; its report after the same float
    round trip as report.json."""
    from harness.bench import run_scenario
    from harness.wire.bus import BusOptions
    from harness.kinds import load_scenario

    report = run_scenario(load_scenario(scenario, overrides), [strategy], out, BusOptions(), "auto",
                          progress=lambda _: None)
    return json.loads(json.dumps(report))


def run_process(command: list[str], timeout_s: float = 300) -> subprocess.CompletedProcess:
    """Run ``command`` in a process group of its own; on timeout the whole group is killed.

    (The bench's controller processes are grandchildren: killing the child alone would leave them.)
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                               cwd=ROOT, start_new_session=True)
    try:
        stdout, stderr = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise
    return subprocess.CompletedProcess(command, process.returncode, stdout, stderr)


def run_hil(*args: str, timeout_s: float = 300, wrapper: list[str] | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m harness.cli ARGS`` (inside ``wrapper``, e.g. scripts/netns-run) and return its result."""
    return run_process([*(wrapper or []), sys.executable, "-m", "harness.cli", *args], timeout_s)


#: sh -c SCRIPT ROOT PYTHON SCENARIO OUT "CONTROLLER OPTIONS" HIL-ARGS...
EXTERNAL_CONTROLLER_SCRIPT = (
    'root="$0" python="$1" scenario="$2" out="$3" options="$4"; shift 4; '
    'PYTHONPATH="$root" "$python" -m harness.cli controller --scenario "$scenario" -i udp_multicast $options '
    '> "$out/controller.log" 2>&1 & pid=$!; '
    'PYTHONPATH="$root" "$python" -m harness.cli "$@" -i udp_multicast; rc=$?; kill "$pid"; wait "$pid"; exit "$rc"'
)


def run_against_hil_controller(out: Path, scenario: str, controller_args: list[str], hil_args: list[str]):
    """In one network namespace: ``hil controller --scenario SCENARIO ARGS`` in the background (ARGS split at
    spaces: ``--set`` arguments among them too, :func:`set_args`), then ``hil HIL_ARGS``; the controller is
    stopped by pid. Returns the result and the report."""
    out.mkdir()
    result = run_process([str(NETNS_RUN), "sh", "-c", EXTERNAL_CONTROLLER_SCRIPT, str(ROOT), sys.executable,
                          scenario, str(out), " ".join(controller_args), *hil_args])
    return result, json.loads((out / "report.json").read_text())


@pytest.fixture(scope="session")
def namespace():
    """A private network namespace with loopback multicast can be made (else the test fails, never skips)."""
    reason = netns_available()
    if reason is not None:
        pytest.fail(f"cannot make a private network namespace for udp_multicast: {reason}")


def netns_available() -> str | None:
    """None if a private network namespace with loopback multicast can be made, else why not."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    probe = subprocess.run([str(NETNS_RUN), "true"], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        return f"scripts/netns-run failed: {probe.stderr.strip()}"
    return None


def last_heard_before(timing_csv: Path, tick: int) -> int:
    """The tick during which the last answer before ``tick`` arrived, from a realtime run's timing file:
    the newest tick whose feedback had gone out by then (tick k went out at k Ts plus its lateness)."""
    import numpy as np

    timing = np.genfromtxt(timing_csv, delimiter=",", names=True)
    sent_s = timing["t_s"] + timing["tick_lateness_s"]
    answered = np.flatnonzero(~np.isnan(timing["loop_latency_s"]))
    arrival_tick = np.searchsorted(sent_s, sent_s[answered] + timing["loop_latency_s"][answered], side="right") - 1
    return int(arrival_tick[arrival_tick < tick].max())


def signal_mid_run(command: list[str], signum: int, marker: str, timeout_s: float = 120) -> tuple[int, str]:
    """Start ``command`` (a ``hil`` run), wait for the stderr line starting with ``marker`` (an event, not a
    time), send it ``signum``; its exit status and its stderr."""
    process = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT,
                               env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    seen = []
    try:
        for line in process.stderr:
            seen.append(line)
            if line.startswith(marker):
                break
        process.send_signal(signum)
        _, stderr = process.communicate(timeout=timeout_s)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    return process.returncode, "".join(seen) + stderr


def processes_naming(text: str) -> list[int]:
    """The pids of this machine's processes whose command line contains ``text``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if text in (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    found.append(int(entry.name))
            except OSError:  # gone meanwhile
                pass
    return found


def first_fault_status(blf: Path) -> tuple[str, int] | None:
    """The first ``PlantStatus`` in FAULT in a frame log (decoded by cantools, not the bench's codec): its
    fault and counter; None if there is none."""
    import can
    import cantools

    status = cantools.database.load_file(str(ROOT / "dbc" / "hil_bench.dbc")).get_message_by_name("PlantStatus")
    with can.LogReader(str(blf)) as reader:
        for msg in reader:
            if msg.arbitration_id == status.frame_id:
                signals = status.decode(msg.data)
                if signals["PlantMode"] == "FAULT":
                    return str(signals["PlantFault"]), signals["Counter"]
    return None
