"""``Bench(...).compare`` of a scenario in turn against on a process pool, side by side in one run.

Each measurement is a fresh ``python -c`` (alternately: in turn, then each pool size, repeated) timing
``Bench(out, workers=N).compare("espina_table2_no_load")`` in process: the full 0.3 s, its 6 strategies in
lockstep on python-can's virtual bus, with what ``hil compare`` writes by default (the frame logs, the
traces, trace.rrd, report.html). It prints each median wall time and its ratio to the runs in turn.

    .venv/bin/python benchmarks/compare_pool.py --repeat 3 --workers 2

What it gave on this project's 2-core machine: at load average 7-8 (shared with other work), Table II in
turn 8.50 s median (8.44-11.43), 2 workers 15.03 s (14.66-15.48), ratio 0.57; at load average 1.5, Table II
4.23 s against 5.18 s (ratio 0.82) and Fig. 14's reversal (``--scenario espina_fig14_speed_reversal``, 0.7 s)
5.57 s against 5.49 s (1.01). A compare in turn keeps two cores busy already (the loop, its frame-log writer
and recorder processes), and each pooled run starts a writer of its own: hence the default of 1
(docs/api.md, "A compare on a pool"); ``--workers N`` is for a machine with cores to spare.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

from _common import ROOT

MEASURE = """
import json, sys, tempfile, time
from pathlib import Path
from harness.api import Bench
if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        report = Bench(Path(out), workers=int(sys.argv[1])).compare(sys.argv[2], folder=Path(out) / "c")
        wall_s = time.perf_counter() - started
    print(json.dumps({"wall_s": wall_s, "complete": report.complete}))
"""


def measure(workers: int, scenario: str) -> float:
    """The wall time of one compare on ``workers`` processes (1: in turn), in a fresh interpreter."""
    done = subprocess.run([sys.executable, "-c", MEASURE, str(workers), scenario], cwd=ROOT, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    if done.returncode != 0:
        raise SystemExit(f"benchmark: the compare on {workers} workers failed:\n{done.stderr}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not result["complete"]:
        raise SystemExit(f"benchmark: the compare on {workers} workers did not complete")
    return result["wall_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--scenario", default="espina_table2_no_load", help="a bundled scenario (Table II's)")
    parser.add_argument("--workers", type=int, action="append", default=[],
                        help="a pool size to measure (repeatable; default 2)")
    args = parser.parse_args()
    sizes = [1, *(args.workers or [2])]
    walls: dict[int, list[float]] = {size: [] for size in sizes}
    for i in range(args.repeat):
        for size in sizes:
            walls[size].append(measure(size, args.scenario))
            print(f"  round {i + 1}: workers {size}: {walls[size][-1]:.2f} s", file=sys.stderr, flush=True)
    serial_s = statistics.median(walls[1])
    for size in sizes:
        median_s = statistics.median(walls[size])
        print(f"workers {size}: median {median_s:.2f} s of {len(walls[size])} "
              f"(min {min(walls[size]):.2f}, max {max(walls[size]):.2f}); in turn / this = {serial_s / median_s:.2f}")


if __name__ == "__main__":
    main()
