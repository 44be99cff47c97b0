"""The plant's cost now against an earlier commit's, side by side in one run.

The earlier ``plant/`` package is taken from git (``git show REV:plant/...``)
into a temporary folder and imported beside the current one; the two are
stepped alternately (so they share the machine's noise): a 1 ms control
period at the torque limit, from 50 rad/s into the voltage limit.

    .venv/bin/python benchmarks/plant_before_after.py --commit 8adf56f
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PERIOD_S = 1e-3
STEPS = 200


def _export(commit: str, folder: Path) -> None:
    files = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", commit, "plant"],
                           capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        target = folder / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{name}"],
                                          capture_output=True, check=True).stdout)


def _drive(root: Path):
    for name in [m for m in sys.modules if m == "plant" or m.startswith("plant.")]:
        del sys.modules[name]
    sys.path.insert(0, str(root))
    try:
        presets = importlib.import_module("plant.presets")
        return importlib.import_module("plant.pmsm_drive").PmsmDrive(presets.load_preset("espina_table1"))
    finally:
        sys.path.pop(0)


def _cost_us(drive) -> float:
    drive.reset(50.0)
    started = time.perf_counter()
    for _ in range(STEPS):
        drive.step(1.6, 0.0, PERIOD_S)
    return (time.perf_counter() - started) / STEPS * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--commit", required=True, help="the earlier commit to compare with")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        _export(args.commit, Path(tmp))
        drives = {args.commit: _drive(Path(tmp)), "now": _drive(ROOT)}
        costs = {name: [] for name in drives}
        for _ in range(args.repeat):
            for name, drive in drives.items():
                costs[name].append(_cost_us(drive))
    before, now = (statistics.median(costs[name]) for name in drives)
    print(f"plant per 1 ms period, {STEPS} periods at the torque limit from 50 rad/s, median of {args.repeat} "
          f"interleaved runs: {args.commit} {before:.1f} us, now {now:.1f} us: {before / now:.1f}x")


if __name__ == "__main__":
    main()
