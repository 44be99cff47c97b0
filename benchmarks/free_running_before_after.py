"""Free-running ECU runs of this checkout against an earlier commit's, side by side in one invocation.

Each measurement runs, in a private network namespace (nothing leaves the machine), one of

* ``native``: the bench's reference ``conditioned`` controller in its own process on the bench's protocol
  through ``examples/ecu/bench_protocol/mapping.toml``;
* ``odrive``, ``vesc``: the stand-in ECU of ``examples/ecu/<name>_style/`` (its own process, its own timer)
  against ``hil plant ... --ecu <mapping>``;

all on ``scenarios/espina_table2_1khz.toml`` (1 kHz, 0.3 s) over udp_multicast, in one tree then the other
(a, b, a, b, ...), and reads the report: the periods without a command, the overruns and the overshoot.
Both trees use this checkout's virtualenv; the earlier one must have the ECU mapping (``--ecu``).

    .venv/bin/python benchmarks/free_running_before_after.py --commit HEAD~1 --repeat 5
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import NETNS_RUN, ROOT, export_commit, spread

#: sh -c SCRIPT TREE PYTHON OUT CASE: the stand-in (if any) in the background, then hil; the stand-in stopped by pid
SCRIPT = r'''
tree="$0" python="$1" out="$2" case="$3"
cd "$tree"
export PYTHONPATH="$tree"
scenario=scenarios/espina_table2_1khz.toml
if [ "$case" = native ]; then
    exec "$python" -m harness.cli run "$scenario" --strategy conditioned -i udp_multicast --no-rrd --out "$out" \
        --ecu examples/ecu/bench_protocol/mapping.toml
fi
"$python" "examples/ecu/${case}_style/stand_in.py" -i udp_multicast -c 239.74.163.2 --feedback-timeout-s 10 \
    > "$out.ecu.log" 2>&1 &
pid=$!
"$python" -m harness.cli plant "$scenario" -i udp_multicast --no-rrd --out "$out" \
    --ecu "examples/ecu/${case}_style/mapping.toml"
rc=$?
kill "$pid"; wait "$pid"
exit "$rc"
'''


def measure(tree: Path, case: str, out: Path) -> dict:
    result = subprocess.run([str(NETNS_RUN), "sh", "-c", SCRIPT, str(tree), sys.executable, str(out), case],
                            capture_output=True, text=True, timeout=600, start_new_session=True)
    report_path = out / "report.json"
    if not report_path.is_file():
        raise SystemExit(f"benchmark: {case} in {tree} left no report (exit {result.returncode}):\n{result.stderr}")
    result_of_run = next(iter(json.loads(report_path.read_text())["results"].values()))
    timing = result_of_run["timing"]
    return {"missing": timing.get("missing_commands", float("nan")), "overruns": timing.get("overruns", 0),
            "overshoot": result_of_run.get("overshoot"), "complete": result_of_run["complete"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commit", required=True, help="the earlier commit")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cases", default="native,odrive,vesc")
    args = parser.parse_args()
    cases = args.cases.split(",")
    with tempfile.TemporaryDirectory() as scratch:
        before = Path(scratch) / "before"
        before.mkdir()
        export_commit(args.commit, before)
        trees = {"before": before, "after": ROOT}
        runs: dict[tuple[str, str], list[dict]] = {}
        for i in range(args.repeat):
            for case in cases:
                for name, tree in trees.items():
                    out = Path(scratch) / f"{name}_{case}_{i}"
                    runs.setdefault((name, case), []).append(measure(tree, case, out))
        print(f"load average {os.getloadavg()[0]:.2f}; {args.repeat} runs each, alternating; "
              f"{args.commit} (before) against this checkout (after)")
        print(f"{'case':8} {'tree':7} {'missing: median [min, max]':28} {'overruns':16} {'overshoot rad/s':24}")
        for case in cases:
            for name in trees:
                got = runs[(name, case)]
                missing = spread([g["missing"] for g in got])
                overruns = spread([g["overruns"] for g in got])
                overshoot = spread([g["overshoot"] for g in got if g["overshoot"] is not None] or [float("nan")])
                print(f"{case:8} {name:7} {missing[0]:5.0f} [{missing[1]:.0f}, {missing[2]:.0f}]{'':15} "
                      f"{overruns[0]:4.0f} [{overruns[1]:.0f}, {overruns[2]:.0f}]{'':5} "
                      f"{overshoot[0]:.3f} [{overshoot[1]:.3f}, {overshoot[2]:.3f}]"
                      + ("" if all(g["complete"] for g in got) else "  (some incomplete)"))
            b = sum(g["missing"] for g in runs[("before", case)])
            a = sum(g["missing"] for g in runs[("after", case)])
            print(f"{case:8} missing commands after / before = {a} / {b} = {a / b if b else float('nan'):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
