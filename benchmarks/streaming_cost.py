"""What live streaming to rerun costs the loop, with and without, side by side.

* lockstep speed in process (``virtual``): periods per wall second of Table II
  (10 kHz, conditioned) with no recording and with the .rrd recording streamed
  by the streamer thread;
* realtime at 1 kHz across processes (``udp_multicast`` in a private network
  namespace): tick lateness p50/p99/max and overruns, ``--no-rrd`` against
  the default recording (``DIR/trace.rrd``), for ``--duration`` seconds.

Runs alternate (off, on, off, on, ...) so they share the machine's noise.

    .venv/bin/python benchmarks/streaming_cost.py --repeat 3 --duration 5
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from _common import ROOT, hil_in_netns

from harness.bench import run_scenario
from harness.wire.bus import BusOptions
from harness.kinds import load_scenario
from harness.view.options import ViewerOptions


def _lockstep(out: Path, streaming: bool) -> float:
    scenario = load_scenario("espina_table2_no_load")
    viewer = ViewerOptions(rrd_path=out / "trace.rrd") if streaming else ViewerOptions()
    timing = run_scenario(scenario, ["conditioned"], out, BusOptions(), "auto", progress=lambda _: None,
                          viewer=viewer)["results"]["conditioned"]["timing"]
    return timing["periods"] / timing["wall_s"]


def _realtime(out: Path, scenario_file: Path, streaming: bool) -> dict:
    args = ["run", str(scenario_file), "--strategy", "conditioned", "--mode", "realtime", "-i", "udp_multicast"]
    if not streaming:
        args.append("--no-rrd")
    timing = hil_in_netns(args, out, timeout_s=600)["results"]["conditioned"]["timing"]
    return {"p50": timing["tick_lateness_s"]["p50"], "p99": timing["tick_lateness_s"]["p99"],
            "max": timing["tick_lateness_s"]["max"], "overruns": timing["overruns"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--duration", type=float, default=5.0, help="realtime run length in s (5)")
    args = parser.parse_args()
    speeds = {False: [], True: []}
    realtime = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        scenario_file = Path(tmp) / "rt.toml"
        text = (ROOT / "scenarios" / "espina_table2_1khz.toml").read_text()
        if "duration_s = 0.3\n" not in text:
            raise SystemExit("streaming_cost: scenarios/espina_table2_1khz.toml no longer has 'duration_s = 0.3'")
        scenario_file.write_text(text.replace("duration_s = 0.3\n", f"duration_s = {args.duration}\n"))
        for i in range(args.repeat):
            for streaming in (False, True):
                out = Path(tmp) / f"{i}-{streaming}"
                speeds[streaming].append(_lockstep(out / "lockstep", streaming))
                realtime[streaming].append(_realtime(out / "realtime", scenario_file, streaming))
    print(f"lockstep, espina_table2_no_load, conditioned, in process; median [min, max] of {args.repeat}")
    for streaming in (False, True):
        v = speeds[streaming]
        print(f"  {'streaming to trace.rrd' if streaming else 'no recording':24s} "
              f"{statistics.median(v):8.0f} [{min(v):.0f}, {max(v):.0f}] periods/s")
    ratio = statistics.median(speeds[True]) / statistics.median(speeds[False])
    print(f"  with / without: {ratio:.2f}")
    print(f"realtime 1 kHz, {args.duration:g} s, udp_multicast, controller process; each run")
    for streaming in (False, True):
        for run in realtime[streaming]:
            print(f"  {'streaming to trace.rrd' if streaming else 'no recording':24s} tick lateness p50 "
                  f"{run['p50'] * 1e6:6.0f} p99 {run['p99'] * 1e6:6.0f} max {run['max'] * 1e6:7.0f} us, "
                  f"overruns {run['overruns']}")


if __name__ == "__main__":
    main()
