"""Helpers shared by the benchmark scripts (no side effects on import)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NETNS_RUN = ROOT / "scripts" / "netns-run"
HIL = ROOT / ".venv" / "bin" / "hil"


def hil_in_netns(args: list[str], out_dir: Path, timeout_s: float) -> dict:
    """``scripts/netns-run .venv/bin/hil ARGS --out OUT_DIR``; returns its report.json.

    The private network namespace keeps udp_multicast on loopback: nothing leaves the machine.
    """
    command = [str(NETNS_RUN), str(HIL), *args, "--out", str(out_dir)]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    report_path = out_dir / "report.json"
    if done.returncode != 0 or not report_path.is_file():
        sys.stderr.write(done.stdout + done.stderr)
        raise SystemExit(f"benchmark: {' '.join(command)} exited with {done.returncode}")
    return json.loads(report_path.read_text())


def spread(values: list[float]) -> tuple[float, float, float]:
    """(median, min, max)."""
    return statistics.median(values), min(values), max(values)


def verdict(met: bool) -> str:
    return "met" if met else "NOT met"
