"""Where the demo's time goes, and what the rerun recording costs of it, side by side in one run.

* rows: the rerun recorder's CPU per trace row by rows per send (one
  ``send_columns`` per series, a 48,001-row speed-loop trace to an .rrd
  file, in this process, and the file's compaction as it closes, in a
  child): ~60 rows, what a lockstep run's 50 ms came to before the
  recorder sent a file its rows in batches, against ``BATCH_ROWS`` (what a
  viewer gets at most a send) and the whole run (what a file gets);
* start-up: a fresh interpreter's ``import harness.cli`` (what every
  process the bench spawns imports again as its ``__main__``) against
  ``import harness.bench`` (what the bench's own process needs), and the
  recorder process (spawned, ready, closed with nothing recorded) and the
  frame-log writer's, CPU and wall;
* ``--demo``: ``scripts/demo`` itself (its order, two scenarios at a time),
  this checkout's and, with ``--before REV``, an earlier commit's
  (``git archive REV``, run with this checkout's virtualenv), alternating;
  each run's wall time, the load average, and the CPU of each kind of
  process (the bench, its recorder, its frame-log writer), read from
  ``/proc`` every 0.1 s while they run (Linux).

    .venv/bin/python benchmarks/demo_time.py
    .venv/bin/python benchmarks/demo_time.py --demo --before HEAD --repeat 2
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from _common import CLOCK_TICKS_PER_S, ROOT, proc_stat

# The bench's modules are imported where they are used: the processes the start-up part spawns import this
# script again as their __main__, as they import harness.cli under hil.
PYTHON = ROOT / ".venv" / "bin" / "python"
TICKS = 48_001
POLL_S = 0.1


def cpu_s(who: int = resource.RUSAGE_SELF) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def rows_part() -> None:
    import numpy as np

    from harness.kinds import kind_of, load_scenario
    from harness.record.trace import Trace
    from harness.view.options import ViewerOptions
    from harness.view.recording import BATCH_ROWS, _Recording
    from harness.view.series import RecordingPlan, views_of

    scenario = load_scenario("espina_table2_no_load")
    kind = kind_of(scenario)
    trace = Trace(TICKS, kind.columns)
    rng = np.random.default_rng(1)
    for name, column in trace.columns.items():
        column[:] = np.nan if name == "tick_lateness_s" else np.cumsum(rng.normal(size=TICKS))
    trace.length = TICKS
    plan = RecordingPlan(scenario.name, scenario.control_period_s, ("conditioned",), views_of(kind, scenario),
                         tuple(kind.marks(scenario)))
    print(f"rows: the recorder's CPU for {TICKS:,} rows of the speed loop ({len(plan.series)} series) to an .rrd")
    cost = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rows_a_send in (60, 1000, BATCH_ROWS, TICKS):
            started = cpu_s() + cpu_s(resource.RUSAGE_CHILDREN)  # a file compacted as it closes: rerun's
            recording = _Recording(ViewerOptions(rrd_path=Path(tmp) / f"{rows_a_send}.rrd"), plan)
            for start in range(0, TICKS, rows_a_send):
                recording.send_rows("conditioned", trace, start, min(start + rows_a_send, TICKS))
            sent = cpu_s() + cpu_s(resource.RUSAGE_CHILDREN)
            recording.close()
            cost[rows_a_send] = (cpu_s() + cpu_s(resource.RUSAGE_CHILDREN) - started) / TICKS
            closing = (cpu_s() + cpu_s(resource.RUSAGE_CHILDREN) - sent) / TICKS
            size_mb = (Path(tmp) / f"{rows_a_send}.rrd").stat().st_size / 1e6
            print(f"  {rows_a_send:6d} rows a send: {cost[rows_a_send] * 1e6:6.1f} us a row, of which "
                  f"{closing * 1e6:5.1f} closing the file; {size_mb:5.1f} MB")
    print(f"  60 rows a send / {BATCH_ROWS}: {cost[60] / cost[BATCH_ROWS]:.0f} x the CPU; "
          f"{BATCH_ROWS} / the whole run: {cost[BATCH_ROWS] / cost[TICKS]:.1f} x")


def fresh_import_s(module: str) -> tuple[float, float]:
    """(wall, CPU) of ``python -c 'import MODULE'`` in a fresh interpreter."""
    before = cpu_s(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run([str(PYTHON), "-c", f"import {module}"], check=True, cwd=ROOT)
    return time.perf_counter() - started, cpu_s(resource.RUSAGE_CHILDREN) - before


def start_up_part(repeat: int) -> None:
    from harness.kinds import kind_of, load_scenario
    from harness.record.frame_log import FrameLogWriter
    from harness.view.live import RerunLog
    from harness.view.options import ViewerOptions

    print(f"start-up (median of {repeat})")
    for module in ("harness.cli", "harness.bench"):
        runs = sorted(fresh_import_s(module) for _ in range(repeat))
        print(f"  python -c 'import {module}': {runs[repeat // 2][0]:.2f} s wall, "
              f"{sorted(cpu for _, cpu in runs)[repeat // 2]:.2f} s CPU")
    scenario = load_scenario("espina_table2_no_load")
    strategies = list(kind_of(scenario).strategies)
    figures = defaultdict(list)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            before, started = cpu_s(resource.RUSAGE_CHILDREN), time.perf_counter()
            FrameLogWriter().close()
            figures["writer"].append((time.perf_counter() - started, cpu_s(resource.RUSAGE_CHILDREN) - before))
            before, started = cpu_s(resource.RUSAGE_CHILDREN), time.perf_counter()
            RerunLog(ViewerOptions(rrd_path=Path(tmp) / f"{i}.rrd"), scenario, strategies).close()
            figures["recorder"].append((time.perf_counter() - started, cpu_s(resource.RUSAGE_CHILDREN) - before))
    for what, runs in figures.items():
        walls, cpus = sorted(w for w, _ in runs), sorted(c for _, c in runs)
        print(f"  the {what} process, started and closed: {walls[repeat // 2]:.2f} s wall, "
              f"{cpus[repeat // 2]:.2f} s CPU")


@dataclass
class Seen:
    """A process of the demo, as /proc last showed it."""

    kind: str
    scenario: str
    cpu_s: float = 0.0


@dataclass
class DemoRun:
    tree: str
    wall_s: float
    load: tuple[float, float]  # 1-min load average at the start and at the end
    machine: dict[str, float]  # the machine's CPU seconds over the run, all processes: busy, steal
    processes: dict[int, Seen] = field(default_factory=dict)
    failed: bool = False


def machine_cpu_s() -> dict[str, float]:
    """The machine's CPU seconds since boot (/proc/stat): busy (user, nice, system, irq, softirq) and steal."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    return {"busy": sum(fields[i] for i in (0, 1, 2, 5, 6)) / CLOCK_TICKS_PER_S,
            "steal": fields[7] / CLOCK_TICKS_PER_S}


def _kind(pid: int) -> str | None:
    """bench, recorder, writer or tracker; None if it is not the demo's."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    line = b" ".join(argv)
    if b"resource_tracker" in line:
        return "tracker"
    if b"spawn_main" in line:
        try:
            mapped = Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            return None
        return "recorder" if "rerun_bindings" in mapped else "writer"
    if b"compare" in argv:
        return "bench"
    return None


def _follow(demo: subprocess.Popen, seen: dict[int, Seen], stop: threading.Event) -> None:
    """Poll /proc for the demo's processes until ``stop``: the benches (children of the demo's shell), then
    their children; a recorder counts as a writer until it has loaded rerun."""
    while not stop.is_set():
        table = {int(name): proc_stat(int(name)) for name in os.listdir("/proc") if name.isdigit()}
        table = {pid: stat for pid, stat in table.items() if stat is not None}
        benches = {pid for pid, (parent, _) in table.items() if parent == demo.pid}
        children = {pid for pid, (parent, _) in table.items() if parent in benches}
        for pid in sorted(benches) + sorted(children):
            parent, cpu = table[pid]
            known = seen.get(pid)
            if known is None or known.kind == "writer":
                kind = _kind(pid)
                if kind is None or (pid in children and parent not in seen):
                    continue
                scenario = seen[parent].scenario if pid in children else _scenario_of(pid)
                known = seen[pid] = Seen(kind, scenario, cpu)
            known.cpu_s = cpu
        stop.wait(POLL_S)


def _scenario_of(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return "?"
    return argv[argv.index("compare") + 1] if "compare" in argv else "?"


def run_demo(tree: Path, out: Path) -> DemoRun:
    env = dict(os.environ)
    if tree != ROOT:
        env["PYTHONPATH"] = str(tree)  # ahead of the editable install's mapping onto this checkout
    load_before = os.getloadavg()[0]
    machine_before = machine_cpu_s()
    started = time.perf_counter()
    demo = subprocess.Popen([str(tree / "scripts" / "demo"), str(out)], env=env, cwd=tempfile.gettempdir(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen: dict[int, Seen] = {}
    stop = threading.Event()
    follower = threading.Thread(target=_follow, args=(demo, seen, stop))
    follower.start()
    _, errors = demo.communicate()
    stop.set()
    follower.join()
    machine = {key: value - machine_before[key] for key, value in machine_cpu_s().items()}
    run = DemoRun(str(tree), time.perf_counter() - started, (load_before, os.getloadavg()[0]), machine, seen,
                  demo.returncode != 0)
    if run.failed:
        sys.stderr.write(errors)
    return run


def check_installed() -> None:
    """This checkout's scripts/bootstrap must have nothing to do (the demo runs it first): the virtualenv is
    installed from this pyproject.toml and setup.py."""
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + (ROOT / "setup.py").read_bytes()).hexdigest()
    stamp = ROOT / ".venv" / ".hil-bench-installed"
    if not stamp.is_file() or stamp.read_text().strip() != want:
        raise SystemExit("demo_time: the virtualenv is not installed from this pyproject.toml and setup.py; "
                         "run scripts/bootstrap first (the demo would, and its time would be the install's)")


def export_commit(rev: str, into: Path) -> None:
    """``git archive REV`` into ``into``, to run with this checkout's virtualenv: its scripts/bootstrap is
    made a no-op (it would install the virtualenv from the export)."""
    into.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    (into / "scripts" / "bootstrap").write_text("#!/usr/bin/env bash\nexit 0\n")
    (into / ".venv").symlink_to(ROOT / ".venv")
    # Bytecode for the exported tree, as this checkout has: a run with PYTHONDONTWRITEBYTECODE set would
    # otherwise compile every module of it in every process.
    subprocess.run([str(PYTHON), "-m", "compileall", "-q", str(into / "harness"), str(into / "plant")], check=True)


def print_demo(run: DemoRun, label: str, per_scenario: bool) -> None:
    total = defaultdict(float)
    by_scenario: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for process in run.processes.values():
        total[process.kind] += process.cpu_s
        by_scenario[process.scenario][process.kind] += process.cpu_s
    cpu = ", ".join(f"{kind} {total[kind]:.1f}" for kind in ("bench", "recorder", "writer", "tracker"))
    others_s = run.machine["busy"] - sum(total.values())
    print(f"  {label:6s} {run.wall_s:6.1f} s{' FAILED' if run.failed else ''}  (load {run.load[0]:.2f} -> "
          f"{run.load[1]:.2f}); CPU s: {cpu}; total {sum(total.values()):.1f}; other processes "
          f"{max(others_s, 0.0):.1f}, steal {run.machine['steal']:.1f}")
    if per_scenario:
        for scenario, kinds in by_scenario.items():
            print(f"           {scenario:36s} " + ", ".join(f"{k} {kinds[k]:5.1f}" for k in ("bench", "recorder",
                                                                                               "writer")))


def demo_part(before: str | None, repeat: int) -> None:
    check_installed()
    with tempfile.TemporaryDirectory() as tmp:
        trees = [("after", ROOT)]
        if before:
            export_commit(before, Path(tmp) / "before")
            trees.insert(0, ("before", Path(tmp) / "before"))
        print(f"demo: scripts/demo, {repeat} run(s) of each tree, alternating "
              f"({', '.join(f'{label} = {tree}' for label, tree in trees)})")
        walls = defaultdict(list)
        for i in range(repeat):
            for label, tree in trees if i % 2 == 0 else trees[::-1]:
                run = run_demo(tree, Path(tmp) / f"out-{label}-{i}")
                walls[label].append(run.wall_s)
                print_demo(run, label, per_scenario=i == repeat - 1)
        if before:
            ratios = [a / b for a, b in zip(walls["after"], walls["before"])]
            print(f"  after / before, run by run: {', '.join(f'{r:.2f}' for r in ratios)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3, help="start-up figures: the median of this many (3); "
                                                               "--demo: runs of each tree")
    parser.add_argument("--demo", action="store_true", help="also time scripts/demo (minutes)")
    parser.add_argument("--before", metavar="REV", help="with --demo: also an earlier commit's demo")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    rows_part()
    start_up_part(args.repeat)
    if args.demo:
        demo_part(args.before, args.repeat)


if __name__ == "__main__":
    main()
