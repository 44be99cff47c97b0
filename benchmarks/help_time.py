"""``hil --help``'s wall time against Python's own start-up and an earlier commit's, side by side in one run.

Each measurement is a fresh process, alternately (Python, this checkout, the earlier tree, ...): ``python
-c pass``, then ``python -m harness.cli --help`` in each tree (the earlier one exported from git with
``git archive REV``; both use this checkout's virtualenv). Prints the median [min, max] of each and what
``hil --help`` adds to Python's start-up (issue 14: within 0.2 s).

    .venv/bin/python benchmarks/help_time.py --commit 64d07fa --repeat 15
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, export_commit, spread


def wall_s(command: list[str], tree: Path) -> float:
    started = time.perf_counter()
    done = subprocess.run(command, cwd=tree, capture_output=True, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"benchmark: {' '.join(command)} in {tree} failed:\n{done.stderr.decode()}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commit", required=True, help="the earlier commit to compare with")
    parser.add_argument("--repeat", type=int, default=15, help="measurements of each (15)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as temporary:
        before = Path(temporary) / "before"
        before.mkdir()
        export_commit(args.commit, before)
        cases = {"python -c pass": ([sys.executable, "-c", "pass"], ROOT),
                 "hil --help (this checkout)": ([sys.executable, "-m", "harness.cli", "--help"], ROOT),
                 f"hil --help ({args.commit})": ([sys.executable, "-m", "harness.cli", "--help"], before)}
        times: dict[str, list[float]] = {name: [] for name in cases}
        for _ in range(args.repeat):
            for name, (command, tree) in cases.items():
                times[name].append(wall_s(command, tree))
    python = times["python -c pass"]
    print(f"{args.repeat} runs of each, alternating: median [min, max] s; over Python's start-up, pair by pair")
    for name, values in times.items():
        median, low, high = spread(values)
        over = spread([value - start for value, start in zip(values, python)])
        print(f"  {name:<28} {median:.3f} [{low:.3f}, {high:.3f}]"
              + ("" if name == "python -c pass" else f"; +{over[0]:.3f} [{over[1]:.3f}, {over[2]:.3f}]"))


if __name__ == "__main__":
    main()
