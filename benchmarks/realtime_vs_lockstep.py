"""Realtime against lockstep: the same scenario, every strategy, scores side by side.

Lockstep in process (``virtual``, deterministic) and realtime across processes
(``udp_multicast`` in a private network namespace, the controller in its own
process), then one row per strategy: rise time, overshoot and settling time
in both modes, their differences, and the realtime run's late commands and
tick lateness. The issue's agreement criterion, checked in
tests/test_realtime.py for ``conditioned``: overshoot within 0.5 rad/s and
rise time within two control periods.

    .venv/bin/python benchmarks/realtime_vs_lockstep.py --scenario espina_table2_1khz
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import hil_in_netns

from harness.bench import run_scenario
from harness.wire.bus import BusOptions
from harness.controllers.speed import STRATEGIES
from harness.kinds import load_scenario


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="espina_table2_1khz")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        lockstep = run_scenario(scenario, list(STRATEGIES), Path(tmp) / "lockstep", BusOptions(), "auto",
                                progress=lambda _: None)["results"]
        realtime = hil_in_netns(["compare", str(scenario.path), "--mode", "realtime", "-i", "udp_multicast"],
                                Path(tmp) / "realtime", timeout_s=600)["results"]
    period_ms = scenario.control_period_s * 1e3
    print(f"{scenario.name}: lockstep (virtual, in process) vs realtime (udp_multicast, controller process); "
          f"period {period_ms:g} ms")
    print(f"{'strategy':14s} {'t_r lock':>9s} {'t_r rt':>8s} {'M_p lock':>9s} {'M_p rt':>8s} {'dM_p':>6s} "
          f"{'t_s lock':>9s} {'t_s rt':>8s} {'late':>5s} {'p99 late ms':>12s}")
    for name, lock in lockstep.items():
        rt = realtime[name]
        d_mp = abs(rt["overshoot"] - lock["overshoot"])
        print(f"{name:14s} {_ms(lock['rise_time_s']):>9s} {_ms(rt['rise_time_s']):>8s} {lock['overshoot']:9.2f} "
              f"{rt['overshoot']:8.2f} {d_mp:6.2f} {_ms(lock['settling_time_s']):>9s} {_ms(rt['settling_time_s']):>8s} "
              f"{rt['timing']['late_commands']:5d} {rt['timing']['tick_lateness_s']['p99'] * 1e3:12.3f}")


if __name__ == "__main__":
    main()
