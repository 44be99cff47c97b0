"""The full-FOC mode's cost: lockstep ticks per wall second of ``kind = "foc"`` against the speed-loop kind's,
side by side in one invocation.

Both in process (``harness.bench.run_scenario`` over python-can's ``virtual`` bus, the reference controller
inline), the ``conditioned`` strategy, the same 100 rad/s step (Table II): the speed-loop kind's
``espina_table2_no_load`` at 10 kHz, and the full-FOC ``espina_fig6_voltage_windup`` at 120 V in (the step
of Table II, the voltage never at its limit) at its 20 kHz current-loop rate. Each reads ``timing.periods`` and
``timing.wall_s`` of its report (the loop only, start-up excluded); measurements are interleaved (a, b, a, b,
...) so that both see the same machine noise. It prints each kind's ticks per wall second, the ratio of the
two, and the ratio of wall time per simulated second (the full-FOC mode runs twice the ticks).

    .venv/bin/python benchmarks/foc_cost.py --repeat 3
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import spread

STRATEGY = "conditioned"
CASES = {
    "speed_loop (10 kHz)": ("espina_table2_no_load", None),
    "foc (20 kHz)": ("espina_fig6_voltage_windup", {"plant.converter.input_line_voltage_rms_v": 120.0}),
}


def measure(scenario_name: str, overrides, out_dir: Path) -> tuple[int, float, float]:
    from harness.bench import run_scenario
    from harness.kinds import load_scenario
    from harness.wire.bus import BusOptions

    report = run_scenario(load_scenario(scenario_name, overrides), [STRATEGY], out_dir, BusOptions(), "auto",
                          progress=lambda line: None)
    result = report["results"][STRATEGY]
    if not report["complete"] or result["fault"]:
        raise SystemExit(f"benchmark: {scenario_name} did not complete: {result['error'] or result['fault']}")
    timing = result["timing"]
    return timing["periods"], timing["wall_s"], report["scenario"]["control_period_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="measurements of each kind (3)")
    parser.add_argument("--out", type=Path, help="keep the runs' output here (default: a temporary directory)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-foc-") as tmp:
        base = args.out or Path(tmp)
        samples: dict[str, list[tuple[int, float, float]]] = {name: [] for name in CASES}
        for rep in range(args.repeat):
            for name, (scenario, overrides) in CASES.items():
                periods, wall_s, period_s = measure(scenario, overrides, base / f"{name.split()[0]}-{rep}")
                samples[name].append((periods, wall_s, period_s))
                print(f"  run {rep + 1}/{args.repeat} {name}: {periods} ticks in {wall_s:.3f} s", flush=True)

    print(f"\nlockstep in process, strategy {STRATEGY}, {args.repeat} runs each (median, min-max):")
    rates, per_simulated = {}, {}
    for name, runs in samples.items():
        rate = spread([periods / wall_s for periods, wall_s, _ in runs])
        cost = spread([wall_s / (periods * period_s) for periods, wall_s, period_s in runs])
        rates[name], per_simulated[name] = rate[0], cost[0]
        print(f"  {name:22s} {rate[0]:8.0f} ticks/s ({rate[1]:.0f}-{rate[2]:.0f}); "
              f"{cost[0]:.2f} s of wall time a simulated second")
    speed, foc = (rates[name] for name in CASES)
    speed_cost, foc_cost = (per_simulated[name] for name in CASES)
    print(f"  ratio foc / speed_loop: {foc / speed:.2f}x the ticks per second; "
          f"{foc_cost / speed_cost:.2f}x the wall time a simulated second")


if __name__ == "__main__":
    main()
