"""How accurate the plant's default integration is, on the scores that matter.

Every strategy of each bundled speed-loop scenario is run twice in lockstep
(in process, ``virtual`` bus): with the preset's integration (100 us RK4
sub-steps, refined tenfold where the voltage limit engages or releases) and
with a reference integration (uniform 10 us sub-steps). It prints, per
scenario, the largest difference of each score over the strategies; with
``--no-refinement`` a third run shows what the refinement buys.

    .venv/bin/python benchmarks/plant_accuracy.py
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

from harness.bench import run_scenario
from harness.wire.bus import BusOptions
from harness.controllers.speed import STRATEGIES
from harness import resources
from harness.kinds import load_scenario

SCENARIOS = ("espina_table2_no_load", "espina_table3_full_load", "espina_table2_1khz")
SCORES = ("rise_time_s", "peak_time_s", "settling_time_s", "overshoot", "iae")
REFERENCE = {"max_substep_s": 10e-6, "kink_refinement": 1}


def _results(name: str, integration: dict | None, out: Path) -> dict:
    text = resources.scenario_path(name).read_text()
    if integration is not None:
        table = "\n".join(f"{k} = {v!r}" for k, v in integration.items())
        text = re.sub(r'(?m)^preset = "espina_table1"$', f'preset = "espina_table1"\n[plant.integration]\n{table}',
                      text, count=1)
    path = out / f"{name}.toml"
    path.write_text(text)
    return run_scenario(load_scenario(path), list(STRATEGIES), out, BusOptions(), "auto",
                        progress=lambda _line: None)["results"]


def _worst(a: dict, b: dict) -> dict[str, float]:
    return {key: max(abs((a[s][key] or 0.0) - (b[s][key] or 0.0)) for s in a) for key in SCORES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-refinement", action="store_true", help="also run 100 us sub-steps without refinement")
    args = parser.parse_args()
    print("largest difference over the six strategies, default integration vs uniform 10 us RK4")
    print(f"{'scenario':34s} " + " ".join(f"{k:>16s}" for k in SCORES))
    with tempfile.TemporaryDirectory() as tmp:
        for name in SCENARIOS:
            runs = {}
            for label, integration in (("reference", REFERENCE), ("default", None),
                                       *((("unrefined", {"kink_refinement": 1}),) if args.no_refinement else ())):
                out = Path(tmp) / name / label
                out.mkdir(parents=True)
                runs[label] = _results(name, integration, out)
            for label in runs:
                if label == "reference":
                    continue
                worst = _worst(runs[label], runs["reference"])
                print(f"{name + ' ' + label:34s} " + " ".join(f"{worst[k]:16.3g}" for k in SCORES))
    print("units: s for times, rad/s for overshoot, rad for IAE")


if __name__ == "__main__":
    main()
