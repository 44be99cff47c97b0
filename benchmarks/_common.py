"""Helpers shared by the benchmark scripts (no side effects on import)."""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NETNS_RUN = ROOT / "scripts" / "netns-run"
HIL = ROOT / ".venv" / "bin" / "hil"
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


#: hil's exit codes after which report.json holds a run worth reporting: ok, incomplete, plant fault.
REPORTED_EXITS = (0, 3, 4)


def export_commit(rev: str, into: Path) -> None:
    """``git archive REV`` of this checkout into ``into``, reading its own DBC and scenarios.

    The virtualenv's editable install maps the data packages ``harness.dbc`` and ``harness.scenarios``
    onto this checkout's ``dbc/`` and ``scenarios/``; an exported tree has neither under ``harness/``,
    so without the two links it would run its own code on this checkout's DBC (a protocol change
    between the two commits then breaks the older one).
    """
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    for data in ("dbc", "scenarios"):
        (into / "harness" / data).symlink_to(Path("..") / data)


def hil_in_netns(args: list[str], out_dir: Path, timeout_s: float) -> dict:
    """``scripts/netns-run .venv/bin/hil ARGS --out OUT_DIR``; returns its report.json.

    The private network namespace keeps udp_multicast on loopback: nothing leaves the machine.
    An incomplete or faulted run still returns its report (its ``complete``, ``error`` and
    ``fault`` say what happened); any other failure ends the benchmark with hil's output.
    """
    command = [str(NETNS_RUN), str(HIL), *args, "--out", str(out_dir)]
    # Its own process group, so that a timeout stops hil and the controller process it started.
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    try:
        output, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGTERM)
        output, _ = process.communicate(timeout=10)
        sys.stderr.write(output)
        raise SystemExit(f"benchmark: {' '.join(command)} still running after {timeout_s:g} s; stopped") from None
    report_path = out_dir / "report.json"
    if process.returncode not in REPORTED_EXITS or not report_path.is_file():
        sys.stderr.write(output)
        raise SystemExit(f"benchmark: {' '.join(command)} exited with {process.returncode}")
    return json.loads(report_path.read_text())


def spread(values: list[float]) -> tuple[float, float, float]:
    """(median, min, max)."""
    return statistics.median(values), min(values), max(values)


def verdict(met: bool) -> str:
    return "met" if met else "NOT met"


def proc_stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds) of a process (/proc), or None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S
