"""Lockstep speed: control periods (feedback -> command round trips) per wall second.

For each scenario, with the ``conditioned`` strategy (a phase-current
scenario: its first strategy):

* in process: ``harness.bench.run_scenario`` over python-can's ``virtual`` bus,
  the reference controller inline (in the bench's own thread, pumped after each frame);
* across processes: ``scripts/netns-run .venv/bin/hil run ... -i udp_multicast``,
  the controller in its own process, in a private network namespace.

Both read ``timing.periods`` and ``timing.wall_s`` of the report, which cover the
loop only (start-up excluded). Measurements are interleaved (a, b, a, b, ...)
so that both see the same machine noise.

    .venv/bin/python benchmarks/lockstep_speed.py --repeat 3
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import hil_in_netns, spread, verdict

SCENARIOS = ("espina_table2_no_load", "espina_table2_1khz")
STRATEGY = "conditioned"
TARGETS = {"in process": 20_000, "across processes": 10_000}  # periods per wall second (the issue)


def strategy_of(scenario_name: str) -> str:
    from harness.bench import default_strategies
    from harness.kinds import kind_of, load_scenario

    scenario = load_scenario(scenario_name)
    return STRATEGY if STRATEGY in kind_of(scenario).strategies else default_strategies(scenario)[0]


def in_process(scenario_name: str, out_dir: Path) -> dict:
    from harness.bench import run_scenario
    from harness.wire.bus import BusOptions
    from harness.kinds import load_scenario

    return run_scenario(load_scenario(scenario_name), [strategy_of(scenario_name)], out_dir, BusOptions(), "auto",
                        progress=lambda line: None)


def across_processes(scenario_name: str, out_dir: Path) -> dict:
    return hil_in_netns(["run", scenario_name, "--strategy", strategy_of(scenario_name), "-i", "udp_multicast"],
                        out_dir, timeout_s=600)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="measurements of each kind (3)")
    parser.add_argument("--out", type=Path, help="keep the runs' output here (default: a temporary directory)")
    parser.add_argument("--scenario", action="append", help=f"scenario(s) to run (default: {', '.join(SCENARIOS)})")
    args = parser.parse_args()
    scenarios = args.scenario or list(SCENARIOS)
    kinds = {"in process": in_process, "across processes": across_processes}

    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        base = args.out or Path(tmp)
        samples: dict[tuple[str, str], list[tuple[int, float, float]]] = {(s, k): [] for s in scenarios for k in kinds}
        for rep in range(args.repeat):
            for scenario in scenarios:
                for kind, measure in kinds.items():
                    out_dir = base / f"{scenario}-{kind.replace(' ', '_')}-{rep}"
                    report = measure(scenario, out_dir)
                    result = report["results"][strategy_of(scenario)]
                    timing = result["timing"]
                    if not report["complete"] or result["fault"]:
                        raise SystemExit(f"benchmark: {scenario} {kind} did not complete: "
                                         f"{result['error'] or result['fault']}")
                    samples[scenario, kind].append(
                        (timing["periods"], timing["wall_s"], report["scenario"]["control_period_s"]))
                    print(f"  run {rep + 1}/{args.repeat} {scenario} {kind}: {timing['periods']} periods in "
                          f"{timing['wall_s']:.3f} s", flush=True)

    print(f"\nlockstep, strategy {STRATEGY} (phase current: the scenario's first), {args.repeat} runs each: "
          "median [min, max]")
    print(f"{'scenario':32} {'path':16} {'periods/s':>24} {'sim s / wall s':>20}  target (periods/s)")
    for (scenario, kind), runs in samples.items():
        rates = [periods / wall_s for periods, wall_s, _ in runs]
        sim = [periods * period_s / wall_s for periods, wall_s, period_s in runs]
        med, lo, hi = spread(rates)
        smed, slo, shi = spread(sim)
        target = TARGETS[kind]
        print(f"{scenario:32} {kind:16} {med:7.0f} [{lo:6.0f}, {hi:6.0f}] {smed:5.2f} [{slo:5.2f}, {shi:5.2f}]"
              f"  >= {target:,}: {verdict(med >= target)}")


if __name__ == "__main__":
    main()
