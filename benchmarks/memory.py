"""Peak memory of a lockstep run against its length: this checkout, and an earlier commit side by side.

Each measurement is one ``python -m harness.cli run`` of ``espina_table2_no_load`` (10 kHz; another
10 kHz scenario with ``--scenario``) with its ``duration_s`` replaced, strategy ``conditioned`` (or
``--strategy``), ``--no-rrd``, in process on ``virtual``, as a child
process whose peak resident set (``ru_maxrss`` from ``os.wait4``) is read when it exits. The trees
alternate at each duration. The bench's own process is measured (a frame-log writer process, if the tree
has one, has its own bounded ring and is not counted).

    .venv/bin/python benchmarks/memory.py --durations 5 20 60 --before 1c2677f
    .venv/bin/python benchmarks/memory.py --durations 600          # the 600 s run: ~25 min of one core
    .venv/bin/python benchmarks/memory.py --scoring-only --durations 60 120 600 --before HEAD
    .venv/bin/python benchmarks/memory.py --scoring-only --durations 600 --scenario ghoshal_fig13_current_tracking \
        --strategy pr_fixed

``--scoring-only`` measures what comes after the loop alone, in minutes even for 600 s: a child process
makes the run's ``Trace`` (its ring), writes a synthetic spill of that many periods (a step response, 0/1
flags, random timing columns) as the loop would have left it, then scores it as the bench does
(``kind.score`` and the timing summary's percentiles); it prints the child's peak RSS and its RSS once the
trace exists, before the scoring.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT

SCENARIO = "espina_table2_no_load"


def scenario_of(duration_s: float, folder: Path, name: str = SCENARIO) -> Path:
    text = (ROOT / "scenarios" / f"{name}.toml").read_text()
    path = folder / f"{name}_{duration_s:g}s.toml"
    path.write_text(re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration_s}", text, count=1))
    return path


def peak_rss_mb(tree: Path, scenario: Path, out: Path, strategy: str = "conditioned") -> tuple[float, float]:
    """(peak RSS in MB, wall s) of one run of ``strategy`` in ``tree``."""
    started = time.perf_counter()
    process = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(scenario), "--strategy",
                                strategy, "--no-rrd", "-i", "virtual", "--out", str(out)], cwd=tree,
                               env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    stderr = process.stderr.read().decode(errors="replace")
    process.stderr.close()
    if process.returncode != 0:
        raise SystemExit(f"benchmark: the run in {tree} exited with {process.returncode}:\n{stderr}")
    return usage.ru_maxrss / 1024, time.perf_counter() - started


#: The child of --scoring-only: argv = scenario, spill folder, strategy; prints "rss_before_mb peak_mb".
SCORING_CHILD = """
import resource, sys
from pathlib import Path
import numpy as np
from harness import resources
from harness.kinds import kind_of, load_scenario
from harness.wire.codec import Codec
from harness.record.trace import TIMING_COLUMNS, Trace
from harness.record.timing import _percentiles

scenario = load_scenario(sys.argv[1])
kind = kind_of(scenario)
ticks = scenario.periods + 1
trace = Trace(ticks, kind.columns, spill_dir=Path(sys.argv[2]))
trace.spill_dir.mkdir(parents=True, exist_ok=True)
rng = np.random.default_rng(1)
files = {name: (trace.spill_dir / f"{name}.f64").open("wb") for name in trace.names}
for start in range(0, ticks, 1 << 16):
    t_s = np.arange(start, min(start + (1 << 16), ticks)) * scenario.control_period_s
    for name, file in files.items():
        if name == "t_s":
            values = t_s
        elif name.startswith("speed"):
            values = np.where(t_s < 0.05, 0.0, 100.0 * (1 - np.exp(-(t_s - 0.05) / 0.01)))
        elif name in TIMING_COLUMNS:
            values = rng.exponential(5e-5, t_s.size)
        else:
            values = (rng.random(t_s.size) < 0.1).astype(float)
        values.tofile(file)
for file in files.values():
    file.close()
trace.length = ticks
codec = Codec(resources.dbc_path())
before_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
columns = trace.valid()
kind.score(scenario, sys.argv[3], columns, codec)
_percentiles(columns["tick_lateness_s"])
_percentiles(columns["loop_latency_s"])
print(before_mb, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def scoring_rss_mb(tree: Path, scenario: Path, spill: Path, strategy: str) -> tuple[float, float, float]:
    """(RSS with the trace made, peak RSS, wall s) of scoring a synthetic spill in ``tree``."""
    started = time.perf_counter()
    result = subprocess.run([sys.executable, "-c", SCORING_CHILD, str(scenario), str(spill), strategy], cwd=tree,
                            env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"benchmark: the scoring in {tree} exited with {result.returncode}:\n{result.stderr}")
    before_mb, peak_mb = (float(field) for field in result.stdout.split())
    return before_mb, peak_mb, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--durations", type=float, nargs="+", default=[5.0, 20.0, 60.0], help="run lengths in s")
    parser.add_argument("--before", help="an earlier commit to measure beside this checkout")
    parser.add_argument("--scenario", default=SCENARIO, help="a bundled scenario (10 kHz)")
    parser.add_argument("--strategy", default="conditioned", help="one of the scenario's strategies")
    parser.add_argument("--scoring-only", action="store_true",
                        help="measure the scoring of a synthetic spilled trace, not a run")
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
        what = ("scoring a synthetic spilled trace (RSS once the trace exists -> peak)" if args.scoring_only
                else "one lockstep run")
        print(f"peak RSS of {what} of {args.scenario}, {args.strategy}, --no-rrd; "
              f"load average {os.getloadavg()[0]:.2f}")
        print(f"{'duration':>10} {'periods':>9}  " + "  ".join(f"{name:>28}" for name in trees))
        for duration_s in args.durations:
            scenario = scenario_of(duration_s, folder, args.scenario)
            cells = []
            for name, tree in trees.items():
                out = folder / f"out-{len(cells)}-{duration_s:g}"
                if args.scoring_only:
                    before_mb, rss_mb, wall_s = scoring_rss_mb(tree, scenario, out, args.strategy)
                    shutil.rmtree(out)
                    cells.append(f"{before_mb:5.0f} -> {rss_mb:5.0f} MB ({wall_s:4.0f} s wall)")
                else:
                    rss_mb, wall_s = peak_rss_mb(tree, scenario, out, args.strategy)
                    cells.append(f"{rss_mb:8.0f} MB ({wall_s:6.0f} s wall)")
            print(f"{duration_s:9g}s {round(duration_s / 1e-4):9d}  " + "  ".join(f"{c:>28}" for c in cells),
                  flush=True)


if __name__ == "__main__":
    main()
