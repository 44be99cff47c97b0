"""Peak memory of a lockstep run against its length: this checkout, and an earlier commit side by side.

Each measurement is one ``python -m harness.cli run`` of ``espina_table2_no_load`` (10 kHz) with its
``duration_s`` replaced, strategy ``conditioned``, ``--no-rrd``, in process on ``virtual``, as a child
process whose peak resident set (``ru_maxrss`` from ``os.wait4``) is read when it exits. The trees
alternate at each duration. The bench's own process is measured (a frame-log writer process, if the tree
has one, has its own bounded ring and is not counted).

    .venv/bin/python benchmarks/memory.py --durations 5 20 60 --before 1c2677f
    .venv/bin/python benchmarks/memory.py --durations 600          # the 600 s run: ~25 min of one core
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT

SCENARIO = "espina_table2_no_load"


def scenario_of(duration_s: float, folder: Path) -> Path:
    text = (ROOT / "scenarios" / f"{SCENARIO}.toml").read_text()
    path = folder / f"{SCENARIO}_{duration_s:g}s.toml"
    path.write_text(re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration_s}", text, count=1))
    return path


def peak_rss_mb(tree: Path, scenario: Path, out: Path) -> tuple[float, float]:
    """(peak RSS in MB, wall s) of one run in ``tree``."""
    started = time.perf_counter()
    process = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(scenario), "--strategy",
                                "conditioned", "--no-rrd", "-i", "virtual", "--out", str(out)], cwd=tree,
                               env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    stderr = process.stderr.read().decode(errors="replace")
    process.stderr.close()
    if process.returncode != 0:
        raise SystemExit(f"benchmark: the run in {tree} exited with {process.returncode}:\n{stderr}")
    return usage.ru_maxrss / 1024, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[5.0, 20.0, 60.0], help="run lengths in s")
    parser.add_argument("--before", help="an earlier commit to measure beside this checkout")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
        folder = Path(tmp)
        trees = {"this checkout": ROOT}
        if args.before:
            before = folder / "before"
            before.mkdir()
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before], capture_output=True,
                                     check=True)
            subprocess.run(["tar", "-x", "-C", str(before)], input=archive.stdout, check=True)
            trees = {f"{args.before} (before)": before, **trees}
        print(f"peak RSS of one lockstep run of {SCENARIO} (10 kHz), conditioned, --no-rrd; "
              f"load average {os.getloadavg()[0]:.2f}")
        print(f"{'duration':>10} {'periods':>9}  " + "  ".join(f"{name:>28}" for name in trees))
        for duration_s in args.durations:
            scenario = scenario_of(duration_s, folder)
            cells = []
            for name, tree in trees.items():
                rss_mb, wall_s = peak_rss_mb(tree, scenario, folder / f"out-{len(cells)}-{duration_s:g}")
                cells.append(f"{rss_mb:8.0f} MB ({wall_s:6.0f} s wall)")
            print(f"{duration_s:9g}s {round(duration_s / 1e-4):9d}  " + "  ".join(f"{c:>28}" for c in cells),
                  flush=True)


if __name__ == "__main__":
    main()
