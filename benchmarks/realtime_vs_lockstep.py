"""Realtime against lockstep: the same scenario, every strategy, scores and traces side by side.

Lockstep in process (``virtual``, deterministic) and realtime across processes
(``udp_multicast`` in a private network namespace, the controller in its own
process), ``--repeat`` realtime runs against the one lockstep run. Per strategy
and run: the kind's headline scores in both modes, the periods whose applied
command was lockstep's, whether the traces are identical, the largest
difference of the plant's state, the realtime run's late and missing commands,
tick lateness, overruns and the tick of a fault (the scenario's watchdog trips
on a pause of the machine longer than its ``watchdog_periods``); then how many
runs met the agreement criterion of the issue that brought realtime in, for the
speed loop (overshoot within 0.5 rad/s, rise time within two control periods),
and how many gave lockstep's trace to the last bit.

How close realtime comes to lockstep depends on how many answers arrive within
their period, which is the machine's business: this prints it and never fails
on it. What realtime guarantees whatever the load (every period applies what
the protocol says of the answers that had come) is tests/test_realtime.py's
and tests/test_phase_realtime.py's.

    .venv/bin/python benchmarks/realtime_vs_lockstep.py --scenario espina_table2_1khz --repeat 3
    .venv/bin/python benchmarks/realtime_vs_lockstep.py --watchdog-periods 1000   # agreement, not the watchdog
    .venv/bin/python benchmarks/realtime_vs_lockstep.py --scenario ghoshal_fig13_realtime_1khz
"""

from __future__ import annotations

import argparse
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from _common import hil_in_netns

from harness.bench import run_scenario
from harness.kinds import kind_of, load_scenario
from harness.record.trace import read_trace_csv
from harness.wire.bus import BusOptions


@dataclass(frozen=True)
class KindFigures:
    """What is compared for a kind: its headline scores (result key, column title, scale to print) and
    the trace's applied command and plant state (one column each, compared tick by tick)."""

    scores: tuple[tuple[str, str, float], ...]
    applied_column: str
    state_column: str
    state_unit: str


FIGURES = {
    "speed_loop": KindFigures((("rise_time_s", "t_r ms", 1e3), ("overshoot", "M_p rad/s", 1.0),
                               ("settling_time_s", "t_s ms", 1e3)), "torque_applied_nm", "speed_rad_s", "rad/s"),
    "phase_current": KindFigures((("amplitude_error_pct", "amp err %", 1.0), ("phase_error_deg", "phase deg", 1.0)),
                                 "va_applied_v", "ia_a", "A"),
}
OVERSHOOT_BAND_RAD_S = 0.5   # the agreement criterion of the issue that brought realtime in (speed loop)
RISE_BAND_PERIODS = 2


def _value(result: dict, key: str, scale: float) -> str:
    value = result.get(key)
    return "-" if value is None or value != value else f"{value * scale:.2f}"


def _fault_tick(result: dict, period_s: float) -> str:
    """The tick at which the run latched a fault (the watchdog, on a busy machine), or "-"."""
    return "-" if result["fault"] is None else str(round(result["fault_t_s"] / period_s))


def agreement_met(lock: dict, rt: dict, period_s: float) -> bool | None:
    """The agreement criterion (speed loop only; None for another kind)."""
    if "overshoot" not in lock:
        return None
    if lock["rise_time_s"] is None or rt["rise_time_s"] is None:
        return False
    return (abs(rt["overshoot"] - lock["overshoot"]) <= OVERSHOOT_BAND_RAD_S
            and abs(rt["rise_time_s"] - lock["rise_time_s"]) <= RISE_BAND_PERIODS * period_s)


def with_watchdog(scenario_path: Path, watchdog_periods: int, folder: Path) -> Path:
    """A copy of the scenario file in ``folder`` whose ``[scenario] watchdog_periods`` is the one given."""
    text = scenario_path.read_text()
    line = f"watchdog_periods = {watchdog_periods}"
    text, count = re.subn(r"(?m)^watchdog_periods\s*=.*$", line, text, count=1)
    if not count:
        text = re.sub(r"(?m)^\[scenario\]\s*$", f"[scenario]\n{line}", text, count=1)
    path = folder / scenario_path.name
    path.write_text(text)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="espina_table2_1khz")
    parser.add_argument("--repeat", type=int, default=1, help="realtime runs against the one lockstep run (1)")
    parser.add_argument("--watchdog-periods", type=int, metavar="N",
                        help="run a copy of the scenario with this watchdog (default: the scenario's own)")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    kind = kind_of(scenario)
    figures = FIGURES[kind.name]
    strategies = kind.default_strategies(scenario)
    period_s = scenario.control_period_s
    with tempfile.TemporaryDirectory() as tmp:
        if args.watchdog_periods is not None:
            scenario = load_scenario(with_watchdog(scenario.path, args.watchdog_periods, Path(tmp)))
        lockstep_dir = Path(tmp) / "lockstep"
        lockstep = run_scenario(scenario, strategies, lockstep_dir, BusOptions(), "auto",
                                progress=lambda _: None)["results"]
        lockstep_traces = {name: read_trace_csv(lockstep_dir / f"trace_{name}.csv") for name in strategies}
        runs = []
        for n in range(args.repeat):
            realtime_dir = Path(tmp) / f"realtime{n}"
            results = hil_in_netns(["compare", str(scenario.path), "--mode", "realtime", "-i", "udp_multicast"],
                                   realtime_dir, timeout_s=600)["results"]
            runs.append({name: (results[name], read_trace_csv(realtime_dir / f"trace_{name}.csv"))
                         for name in strategies})
    print(f"{scenario.name}: lockstep (virtual, in process) vs realtime (udp_multicast, controller process); "
          f"period {period_s * 1e3:g} ms, watchdog {scenario.watchdog_periods} periods, {args.repeat} realtime run(s)")
    score_titles = "".join(f" {title + ' lock':>14s} {title + ' rt':>12s}" for _, title, _ in figures.scores)
    print(f"{'strategy':16s} {'run':>3s}{score_titles} {'applied alike':>13s} {'identical':>9s} "
          f"{'max d' + figures.state_unit:>10s} {'late':>5s} {'miss':>5s} {'p99 late ms':>11s} {'overruns':>8s} "
          f"{'fault at':>8s}")
    for name in strategies:
        print_strategy(name, lockstep[name], lockstep_traces[name], [run[name] for run in runs], figures, period_s)


def print_strategy(name: str, lock: dict, lock_trace: dict, runs: list[tuple[dict, dict]], figures: KindFigures,
                   period_s: float) -> None:
    """One row per realtime run of strategy ``name`` (its result and trace) against lockstep's, then a summary."""
    met = identical_runs = 0
    for n, (rt, rt_trace) in enumerate(runs):
        applied, lock_applied = rt_trace[figures.applied_column][:-1], lock_trace[figures.applied_column][:-1]
        alike = int(np.count_nonzero(applied == lock_applied))
        state_diff = float(np.max(np.abs(rt_trace[figures.state_column] - lock_trace[figures.state_column])))
        identical = all(np.array_equal(rt_trace[c], lock_trace[c], equal_nan=True)
                        for c in (figures.applied_column, figures.state_column))
        identical_runs += identical
        met += bool(agreement_met(lock, rt, period_s))
        timing = rt["timing"]
        scores = "".join(f" {_value(lock, key, scale):>14s} {_value(rt, key, scale):>12s}"
                         for key, _, scale in figures.scores)
        print(f"{name:16s} {n + 1:3d}{scores} {alike:>6d} of {len(applied):<4d} {'yes' if identical else 'no':>9s} "
              f"{state_diff:10.4f} {timing['late_commands']:5d} {timing['missing_commands']:5d} "
              f"{timing['tick_lateness_s']['p99'] * 1e3:11.3f} {timing['overruns']:8d} {_fault_tick(rt, period_s):>8s}")
    criterion = ("" if agreement_met(lock, runs[0][0], period_s) is None else
                 f"overshoot within {OVERSHOOT_BAND_RAD_S} rad/s and rise within {RISE_BAND_PERIODS} periods "
                 f"in {met} of {len(runs)}; ")
    print(f"{name:16s} {criterion}lockstep's trace to the last bit in {identical_runs} of {len(runs)}")

if __name__ == "__main__":
    main()
