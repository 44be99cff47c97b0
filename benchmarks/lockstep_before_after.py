"""Lockstep speed of this checkout against an earlier commit's, side by side in one run.

The earlier tree is exported from git (``git archive REV``) into a temporary
folder; each measurement is a fresh ``python -c`` in one tree or the other,
alternately (a, b, a, b, ...), running one scenario in process over
python-can's ``virtual`` bus with the controller inline, and reading the
report's ``timing.periods`` and ``timing.wall_s`` (the loop only). Both trees
use this checkout's virtualenv.

    .venv/bin/python benchmarks/lockstep_before_after.py --commit 1025aed --repeat 5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import ROOT, export_commit, spread

MEASURE = """
import json, sys, tempfile
from pathlib import Path
from harness.bench import run_scenario
try:
    from harness.kinds import load_scenario
    from harness.wire.bus import BusOptions
except ImportError:  # a tree from before the kinds' layout (1c2677f and earlier)
    from harness.bus import BusOptions
    from harness.scenario import load_scenario
with tempfile.TemporaryDirectory() as out:
    report = run_scenario(load_scenario(sys.argv[1]), [sys.argv[2]], Path(out), BusOptions(), "auto",
                          progress=lambda line: None)
timing = report["results"][sys.argv[2]]["timing"]
print(json.dumps({"periods": timing["periods"], "wall_s": timing["wall_s"], "complete": report["complete"]}))
"""


def measure(tree: Path, scenario: str, strategy: str) -> float:
    """Periods per wall second of one run in ``tree``."""
    done = subprocess.run([sys.executable, "-c", MEASURE, scenario, strategy], cwd=tree, capture_output=True,
                          text=True, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})
    if done.returncode != 0:
        raise SystemExit(f"benchmark: the run in {tree} failed:\n{done.stderr}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not result["complete"]:
        raise SystemExit(f"benchmark: the run in {tree} did not complete")
    return result["periods"] / result["wall_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commit", required=True, help="the earlier commit to compare with")
    parser.add_argument("--scenario", default="espina_table2_no_load", help="a scenario both trees have")
    parser.add_argument("--strategy", default="conditioned")
    parser.add_argument("--repeat", type=int, default=5, help="measurements of each tree (5)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-before-") as tmp:
        before = Path(tmp)
        export_commit(args.commit, before)
        trees = {f"{args.commit} (before)": before, "this checkout": ROOT}
        rates: dict[str, list[float]] = {name: [] for name in trees}
        for rep in range(args.repeat):
            for name, tree in trees.items():
                rates[name].append(measure(tree, args.scenario, args.strategy))
                print(f"  run {rep + 1}/{args.repeat} {name}: {rates[name][-1]:.0f} periods/s", flush=True)
    print(f"\nlockstep in process, {args.scenario} / {args.strategy}, {args.repeat} runs each, "
          "alternating: median [min, max] periods/s")
    for name, values in rates.items():
        med, lo, hi = spread(values)
        print(f"{name:24} {med:7.0f} [{lo:6.0f}, {hi:6.0f}]")
    ratios = [now / then for then, now in zip(*rates.values())]
    med, lo, hi = spread(ratios)
    print(f"this checkout / before, pair by pair: {med:.3f} [{lo:.3f}, {hi:.3f}]")


if __name__ == "__main__":
    main()
