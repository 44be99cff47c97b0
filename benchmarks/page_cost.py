"""What report.html costs: writing the page of a Table II compare (6 strategies) and of one run, with its figures
and without, each in a fresh process (so matplotlib's import is counted, as a `hil compare` pays it) and again
in the same process (what a second compare in a test session pays).

    .venv/bin/python benchmarks/page_cost.py [--repeat 5] [--scenario espina_table2_no_load]

The runs themselves are made once, with ``page=False``; the page is then written from their folder
(``harness.report_page.write_page``, as ``run_scenario`` does at its end). Median [min, max] of ``--repeat``
fresh processes, the cases interleaved.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from harness.kinds import kind_of, load_scenario
from harness.report_page import write_page
folder, figures = Path(sys.argv[1]), sys.argv[2] == "1"
report = json.loads((folder / "report.json").read_text())
scenario = load_scenario(report["scenario"]["path"], report["scenario"]["overrides"])
kind = kind_of(scenario)
t1 = time.perf_counter()
write_page(kind, scenario, report, folder, figures=figures)
t2 = time.perf_counter()
write_page(kind, scenario, report, folder, figures=figures)
t3 = time.perf_counter()
print(json.dumps({"first_s": t2 - t1, "again_s": t3 - t2, "bytes": (folder / "report.html").stat().st_size}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--scenario", default="espina_table2_no_load")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from harness.bench import default_strategies, run_scenario
    from harness.kinds import load_scenario
    from harness.wire.bus import BusOptions

    scenario = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        folders = {"compare": Path(tmp) / "compare", "one run": Path(tmp) / "one"}
        run_scenario(scenario, default_strategies(scenario), folders["compare"], BusOptions(), "auto",
                     progress=lambda _: None, page=False)
        run_scenario(scenario, default_strategies(scenario)[-1:], folders["one run"], BusOptions(), "auto",
                     progress=lambda _: None, page=False)
        found: dict[tuple[str, bool], list[dict]] = {}
        for _ in range(args.repeat):
            for name, folder in folders.items():
                for figures in (True, False):
                    out = subprocess.run([sys.executable, "-c", PROBE, str(folder), "1" if figures else "0"],
                                         capture_output=True, text=True, cwd=ROOT, check=True,
                                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
                    found.setdefault((name, figures), []).append(json.loads(out.stdout))
    print(f"{args.scenario}: report.html, median [min, max] of {args.repeat} fresh processes")
    for (name, figures), samples in found.items():
        def stat(key: str) -> str:
            values = [s[key] for s in samples]
            return f"{statistics.median(values):.3f} [{min(values):.3f}, {max(values):.3f}] s"
        print(f"  {name:8s} {'figures' if figures else 'tables only':12s} first (matplotlib's import included) "
              f"{stat('first_s')}, again {stat('again_s')}; {samples[0]['bytes'] / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
