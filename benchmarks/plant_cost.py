"""The plant's own cost: wall time of one ``PmsmDrive.step`` per control period.

``PmsmDrive(load_preset("espina_table1")).step(torque, load, period)`` for a
1 ms and a 100 us period, at three operating points. Each timed step starts
from the operating point's prepared state (restored outside the timed region),
timed with ``time.perf_counter_ns``; the points and periods are interleaved so
they share the machine's noise; median over the repetitions.

    .venv/bin/python benchmarks/plant_cost.py --repeat 2000
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

PERIODS_S = (1e-3, 1e-4)
TARGET_1MS_US = 50.0  # the issue: < 50 us of plant per 1 ms control period

#: name: (initial speed rad/s, torque reference N.m, load N.m); each is settled for SETTLE_S first.
OPERATING_POINTS = {
    "standstill": (0.0, 0.0, 0.0),
    "accelerating at the torque limit (50 rad/s, 1.6 N.m)": (50.0, 1.6, 0.0),
    "300 rad/s, 1.6 N.m: voltage limit active": (300.0, 1.6, 0.0),
}
SETTLE_S = 5e-3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=2000, help="timed steps per operating point and period (2000)")
    args = parser.parse_args()

    from plant.pmsm_drive import PmsmDrive
    from plant.presets import load_preset

    params = load_preset("espina_table1")
    drive = PmsmDrive(params)
    prepared = {}
    for name, (speed, torque, load) in OPERATING_POINTS.items():
        drive.reset(speed)
        drive.step(torque, load, SETTLE_S)
        prepared[name] = dict(vars(drive))  # the state to restart every timed step from
    cases = [(name, period_s) for name in OPERATING_POINTS for period_s in PERIODS_S]
    times: dict[tuple[str, float], list[int]] = {case: [] for case in cases}
    limited_s = dict.fromkeys(cases, 0.0)
    for rep in range(args.repeat + 100):  # the first 100 rounds warm up
        for name, period_s in cases:
            _, torque, load = OPERATING_POINTS[name]
            vars(drive).update(prepared[name])
            start = time.perf_counter_ns()
            drive.step(torque, load, period_s)
            elapsed = time.perf_counter_ns() - start
            if rep >= 100:
                times[name, period_s].append(elapsed)
                limited_s[name, period_s] += drive.voltage_limited_s

    integration = params.integration
    refinement = getattr(integration, "kink_refinement", None)
    print(f"PmsmDrive.step, preset espina_table1, RK4 sub-steps of at most {integration.max_substep_s * 1e6:g} us"
          + (f" (one in which the voltage limit engages or releases is redone in {refinement})" if refinement else "")
          + f"; median [min] of {args.repeat} steps")
    print(f"{'operating point':54} {'period':>7} {'RK4 sub-steps':>13} {'us per step':>16} {'V-limited':>9}")
    for (name, period_s), samples in times.items():
        substeps = max(1, math.ceil(period_s / integration.max_substep_s - 1e-9))
        limited = limited_s[name, period_s] / (args.repeat * period_s)
        print(f"{name:54} {period_s * 1e6:5g}us {substeps:13d} {statistics.median(samples) / 1e3:8.1f} "
              f"[{min(samples) / 1e3:5.1f}] {limited:8.0%}")
    worst = max(statistics.median(times[name, 1e-3]) / 1e3 for name in OPERATING_POINTS)
    print(f"target: < {TARGET_1MS_US:g} us per 1 ms period; worst median here {worst:.1f} us: "
          f"{'met' if worst < TARGET_1MS_US else 'NOT met'}")


if __name__ == "__main__":
    main()
