"""Realtime at 1 kHz for 10 s over udp_multicast, the controller in its own process.

Writes a copy of ``scenarios/espina_table2_1khz.toml`` with ``duration_s = 10.0``
into the output directory, runs

    scripts/netns-run .venv/bin/hil run FILE --strategy conditioned --mode realtime -i udp_multicast --out DIR

(in a private network namespace: nothing leaves the machine) and prints the
report's ``timing``.

    .venv/bin/python benchmarks/realtime_1khz.py
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

from _common import ROOT, hil_in_netns, verdict

SOURCE = ROOT / "scenarios" / "espina_table2_1khz.toml"
STRATEGY = "conditioned"
TARGET_P99_LATENESS_S = 200e-6  # the issue: p99 tick lateness < 200 us, no overrun in 10 s


def scenario_file(directory: Path, duration_s: float) -> Path:
    text, count = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s!r}", SOURCE.read_text())
    if count != 1:
        raise SystemExit(f"benchmark: expected one duration_s line in {SOURCE}, found {count}")
    path = directory / "espina_table2_1khz_realtime.toml"
    path.write_text(text)
    return path


def us(stats: dict) -> str:
    return ", ".join(f"{k} {'-' if v is None else f'{v * 1e6:.0f}'}" for k, v in stats.items()) + " us"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated = wall seconds (10)")
    parser.add_argument("--out", type=Path, help="keep the run's output here (default: a temporary directory)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
        out_dir = args.out or Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        scenario = scenario_file(out_dir, args.duration)
        report = hil_in_netns(["run", str(scenario), "--strategy", STRATEGY, "--mode", "realtime",
                               "-i", "udp_multicast"], out_dir / "run", timeout_s=args.duration + 120)
    result = report["results"][STRATEGY]
    t = result["timing"]
    p99 = t["tick_lateness_s"]["p99"]
    print(f"realtime 1 kHz, {args.duration:g} s, {STRATEGY}, udp_multicast, controller in its own process; "
          f"complete: {report['complete']}")
    print(f"  periods {t['periods']} in {t['wall_s']:.3f} s wall")
    print(f"  tick lateness: {us(t['tick_lateness_s'])}   target p99 < 200 us: "
          f"{verdict(p99 is not None and p99 < TARGET_P99_LATENESS_S)}")
    print(f"  overruns: {t['overruns']}   target 0 in 10 s: {verdict(t['overruns'] == 0)}")
    print(f"  loop latency (feedback -> command): {us(t['loop_latency_s'])}")
    print(f"  commands: late {t['late_commands']}, missing {t['missing_commands']}, "
          f"duplicate {t['duplicate_commands']}, out of order {t['out_of_order_commands']}")
    print(f"  bus: {t['frames_per_s']:.0f} frames/s, {t['bits_per_s'] / 1e3:.0f} kbit/s = {t['bus_load_pct']:.1f} % "
          f"of {t['bitrate_bit_s'] / 1e3:g} kbit/s{' (assumed)' if t['bitrate_assumed'] else ''}")
    if result["error"] or result["fault"]:
        print(f"  RUN NOT CLEAN: error: {result['error']}; plant fault: {result['fault']}")


if __name__ == "__main__":
    main()
