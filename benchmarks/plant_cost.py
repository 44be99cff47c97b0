"""The plant's own cost: wall time of one ``PmsmDrive.step`` per control period.

``PmsmDrive(load_preset("espina_table1")).step(torque, load, period)`` for a
1 ms and a 100 us period, at three operating points, each repetition from the
same prepared state (copied outside the timed region), timed with
``time.perf_counter_ns``; median over the repetitions.

    .venv/bin/python benchmarks/plant_cost.py --repeat 2000
"""

from __future__ import annotations

import argparse
import copy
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


def prepared_drive(speed_rad_s: float, torque_nm: float, load_nm: float):
    from plant.pmsm_drive import PmsmDrive
    from plant.presets import load_preset

    drive = PmsmDrive(load_preset("espina_table1"))
    drive.reset(speed_rad_s)
    drive.step(torque_nm, load_nm, SETTLE_S)
    return drive


def time_steps(drive, torque_nm: float, load_nm: float, period_s: float, repeat: int) -> tuple[list[int], float]:
    """Per-call wall times (ns) and the fraction of the period the converter was at its limit."""
    times, limited = [], 0.0
    for _ in range(repeat):
        d = copy.deepcopy(drive)
        start = time.perf_counter_ns()
        d.step(torque_nm, load_nm, period_s)
        times.append(time.perf_counter_ns() - start)
        limited += d.voltage_limited_s
    return times, limited / (repeat * period_s)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=2000, help="timed steps per operating point and period (2000)")
    args = parser.parse_args()

    from plant.presets import load_preset

    max_substep_s = load_preset("espina_table1").integration.max_substep_s
    print(f"PmsmDrive.step, preset espina_table1, RK4 max sub-step {max_substep_s * 1e6:g} us; "
          f"median [min] of {args.repeat} steps")
    print(f"{'operating point':54} {'period':>7} {'RK4 steps':>9} {'us/step':>16} {'us/sub-step':>11} "
          f"{'V-limited':>9}")
    medians_1ms = []
    for name, (speed, torque, load) in OPERATING_POINTS.items():
        drive = prepared_drive(speed, torque, load)
        for period_s in PERIODS_S:
            substeps = max(1, math.ceil(period_s / max_substep_s - 1e-9))
            time_steps(drive, torque, load, period_s, min(100, args.repeat))  # warm-up
            times, limited = time_steps(drive, torque, load, period_s, args.repeat)
            median_us = statistics.median(times) / 1e3
            if period_s == 1e-3:
                medians_1ms.append(median_us)
            print(f"{name:54} {period_s * 1e6:5g}us {substeps:9d} {median_us:8.1f} [{min(times) / 1e3:5.1f}] "
                  f"{median_us / substeps:11.2f} {limited:8.0%}")
    worst = max(medians_1ms)
    print(f"target: < {TARGET_1MS_US:g} us per 1 ms period; worst median here {worst:.1f} us: "
          f"{'met' if worst < TARGET_1MS_US else 'NOT met'}")


if __name__ == "__main__":
    main()
