"""A sweep's rate: points per wall second in process, on a local process pool of 1 .. CPUs + 1 workers, and
on a Dask cluster, side by side in one invocation; and whether every path gave the same scores bit for bit.

``hil sweep`` runs many independent lockstep runs (``harness.bench.run_task``, one :class:`RunTask` each, on
a virtual bus of its own, ``keep_files=False``: scores only) through an executor of
:mod:`harness.executors`. This measures what the executor buys on this machine, for a sweep of
``--points`` (12) values of ``plant.motor.inertia_kg_m2`` (Table I's J = 0.8e-3 kg m^2 spread over
``--inertia``) on ``--scenario`` (``espina_table2_no_load``), strategy ``--strategy`` (``conditioned``),
shortened to ``scenario.duration_s = --duration`` (0.1 s):

1. points per second against the number of workers, each as the ratio to the serial reference (the same
   points one after the other in this process with ``run_task``, after one warm-up point: 1.0) measured in
   the same repetition. A :class:`ProcessPool` of ``w`` workers (``--workers``; default 1 .. CPUs this
   process may use + 1), start-up included (from making the pool, its spawned workers importing the
   bench, to the last outcome: what one ``hil sweep`` sees) and excluded (the same sweep again on the
   same, warm pool).
2. the Dask path's cost per point against the pool's: a ``dask.distributed`` ``LocalCluster`` started here
   (as many worker processes as CPUs, one thread each, every server on 127.0.0.1, no dashboard), reached
   through ``harness.executors.DaskCluster(address)``, warm (one untimed sweep first), against the warm
   pool of as many workers: wall time a point on each (the sweep's wall time / points) and the difference
   in ms. Then the same with ``--tiny`` (400) tasks of a no-op (the builtin ``abs`` of an int, pickled by
   reference on both paths), which isolates each executor's own cost a task. The cluster's listening
   sockets (``ss -ltnp``, this process and its children) are printed, and any not on loopback ends the
   benchmark.
3. every path's metrics against the serial run's, point by point, compared bit for bit (each float's
   ``repr``, which round-trips its bits; a NaN equals a NaN): one line says they are the same, and any
   difference ends the benchmark.

``--repeat`` (3) repetitions, each path once a repetition in turn (serial, the pools, Dask) so that all
see the same machine noise; each ratio is taken within a repetition and printed as median [min, max].
The cluster and every pool are closed at the end, on Ctrl-C and on SIGTERM too; a last line says
whether any child process is left.

    .venv/bin/python benchmarks/sweep_rate.py --repeat 3
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from _common import spread

SCENARIO = "espina_table2_no_load"
STRATEGY = "conditioned"
INERTIA = "plant.motor.inertia_kg_m2"
LOOPBACK = ("127.0.0.1:", "[::1]:")  # how ss prints a loopback address


def sweep_tasks(args, out_dir: Path) -> dict:
    """The sweep's points, by key: ``--points`` inertias evenly over ``--inertia``."""
    from harness.bench import RunTask

    low, high = args.inertia
    step = (high - low) / max(args.points - 1, 1)
    tasks = {}
    for index in range(args.points):
        inertia = low + index * step
        key = f"J={inertia:.4g}"
        tasks[key] = RunTask(args.scenario, (("scenario.duration_s", args.duration), (INERTIA, inertia)),
                             args.strategy, out_dir / f"point{index}", keep_files=False)
    return tasks


def scores(run) -> str:
    """A run's metrics as text that differs whenever one float's bits do (``repr`` round-trips a float)."""
    if not run.complete or run.error or run.fault:
        raise SystemExit(f"benchmark: a point did not complete: {run.error or run.fault}")
    return json.dumps(run.metrics, sort_keys=True)


def timed_serial(fn: Callable[[Any], Any], tasks: Mapping[str, Any]) -> tuple[float, dict]:
    start = time.perf_counter()
    results = {key: fn(task) for key, task in tasks.items()}
    return time.perf_counter() - start, results


def timed_executor(executor, fn: Callable[[Any], Any], tasks: Mapping[str, Any],
                   start: float | None = None) -> tuple[float, dict]:
    """Wall time of ``executor.run`` to its last outcome (from ``start`` if given) and the results by key."""
    start = time.perf_counter() if start is None else start
    results = {}
    for outcome in executor.run(fn, tasks):
        if not outcome.ok:
            raise SystemExit(f"benchmark: {executor.describe()}: task {outcome.key} failed: {outcome.error}")
        results[outcome.key] = outcome.result
    return time.perf_counter() - start, results


def descendants(pid: int) -> set[int]:
    """``pid``'s child processes and theirs (/proc)."""
    found: set[int] = set()
    todo = [pid]
    while todo:
        parent = todo.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                children = {int(child) for child in (task / "children").read_text().split()}
            except OSError:
                continue
            todo.extend(children - found)
            found |= children
    return found


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return "gone"


def listening_sockets(pids: set[int]) -> list[str]:
    """The TCP sockets the processes ``pids`` listen on (``ss -ltnp``), as ``address:port (pid)``."""
    lines = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout.splitlines()
    found = []
    for line in lines:
        owners = {int(pid) for pid in re.findall(r"pid=(\d+)", line)} & pids
        if owners:
            found.append(f"{line.split()[3]} (pid {', '.join(str(pid) for pid in sorted(owners))})")
    return found


def serve_cluster(workers: int, connection) -> None:
    """In a process of its own (so that the scheduler's and nannies' event loop takes no GIL from the serial
    runs): a LocalCluster on loopback only, its address sent on ``connection``, closed when the benchmark
    says so or is gone (the pipe's end). It and its workers leave Ctrl-C to the benchmark, which stops it.

    ``dashboard_address=None`` would still start the scheduler's HTTP server (its health and metrics
    routes) on port 8787, and ``":0"`` binds every interface: an address on loopback, port 0."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the worker processes
    from distributed import LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", worker_dashboard_address=None, scheduler_port=0) as cluster:
        connection.send(cluster.scheduler_address)
        with contextlib.suppress(EOFError):
            connection.recv()


@contextlib.contextmanager
def local_cluster(workers: int) -> Iterator[str]:
    """A LocalCluster of ``workers`` processes (:func:`serve_cluster`), its address for the block; the
    listening sockets of this process and its children printed, and any off loopback ends the benchmark."""
    ours, theirs = multiprocessing.Pipe()
    server = multiprocessing.get_context("spawn").Process(target=serve_cluster, args=(workers, theirs),
                                                          name="bench-dask-cluster")
    server.start()
    theirs.close()
    try:
        try:
            address = ours.recv()
        except EOFError:
            server.join()
            raise SystemExit(f"benchmark: the Dask cluster did not start (exit status {server.exitcode})") from None
        listening = listening_sockets({os.getpid()} | descendants(os.getpid()))
        if not listening:
            raise SystemExit("benchmark: ss -ltnp shows no socket of the cluster's: cannot check where it listens")
        print(f"  Dask LocalCluster at {address}, {workers} worker processes; listening (ss -ltnp, this process "
              f"and its children): {'; '.join(listening)}", flush=True)
        outside = [entry for entry in listening if not entry.startswith(LOOPBACK)]
        if outside:
            raise SystemExit(f"benchmark: the cluster listens off loopback: {'; '.join(outside)}")
        yield address
    finally:
        ours.close()  # the server's recv ends: it closes the cluster
        server.join()


def check_same(reference: dict[str, str], results: dict, path: str, mismatches: list[str]) -> None:
    for key, text in reference.items():
        if scores(results[key]) != text:
            mismatches.append(f"{path}, {key}")


def ratio_line(label: str, values: list[float], unit: str = "x") -> str:
    med, low, high = spread(values)
    return f"  {label:44s} {med:8.3f}{unit} [{low:.3f}, {high:.3f}]"


def main() -> None:
    from harness.bench import run_task
    from harness.executors import DaskCluster, ProcessPool, usable_cpus
    from harness.lifeline import stops_raised

    cpus = usable_cpus()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="repetitions of every path (3)")
    parser.add_argument("--points", type=int, default=12, help="the sweep's points (12)")
    parser.add_argument("--duration", type=float, default=0.1, help="scenario.duration_s of each point (0.1)")
    parser.add_argument("--inertia", type=float, nargs=2, default=(0.6e-3, 1.2e-3), metavar=("LOW", "HIGH"),
                        help=f"{INERTIA} from LOW to HIGH (0.6e-3 1.2e-3)")
    parser.add_argument("--scenario", default=SCENARIO, help=f"scenario ({SCENARIO})")
    parser.add_argument("--strategy", default=STRATEGY, help=f"strategy ({STRATEGY})")
    parser.add_argument("--workers", type=int, nargs="+", default=list(range(1, cpus + 2)),
                        help=f"pool sizes (1 .. CPUs + 1: {' '.join(str(w) for w in range(1, cpus + 2))})")
    parser.add_argument("--tiny", type=int, default=400, help="no-op tasks for the executors' own cost (400)")
    parser.add_argument("--no-dask", action="store_true", help="the pools only")
    args = parser.parse_args()
    if args.points < 1 or args.repeat < 1 or args.tiny < 1 or min(args.workers) < 1:
        parser.error("--points, --repeat, --tiny and --workers: at least 1")

    serial_s: list[float] = []
    pool_cold_s: dict[int, list[float]] = {w: [] for w in args.workers}
    pool_warm_s: dict[int, list[float]] = {w: [] for w in args.workers}
    tiny_pool_s: list[float] = []
    dask_s: list[float] = []
    tiny_dask_s: list[float] = []
    mismatches: list[str] = []
    tiny_tasks = {str(index): index for index in range(args.tiny)}
    paths = 0
    dask = None
    with stops_raised(), tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp, contextlib.ExitStack() as stack:
        tasks = sweep_tasks(args, Path(tmp))
        run_task(next(iter(tasks.values())))  # this process's first run: imports and caches, untimed
        if not args.no_dask:
            dask = stack.enter_context(DaskCluster(stack.enter_context(local_cluster(cpus))))
            timed_executor(dask, run_task, tasks)  # warm: the workers import the bench
        for rep in range(args.repeat):
            wall_s, results = timed_serial(run_task, tasks)
            serial_s.append(wall_s)
            reference = {key: scores(run) for key, run in results.items()}
            print(f"  repetition {rep + 1}/{args.repeat}: serial {wall_s:.2f} s", end="", flush=True)
            for workers in args.workers:
                start = time.perf_counter()
                with ProcessPool(workers) as pool:
                    cold_s, cold = timed_executor(pool, run_task, tasks, start)
                    warm_s, warm = timed_executor(pool, run_task, tasks)
                    if dask is not None and workers == dask.workers:
                        tiny_pool_s.append(timed_executor(pool, abs, tiny_tasks)[0])
                pool_cold_s[workers].append(cold_s)
                pool_warm_s[workers].append(warm_s)
                check_same(reference, cold, f"pool {workers} (cold)", mismatches)
                check_same(reference, warm, f"pool {workers} (warm)", mismatches)
                paths += 2
                print(f", pool {workers} {cold_s:.2f}/{warm_s:.2f} s", end="", flush=True)
            if dask is not None:
                wall_s, results = timed_executor(dask, run_task, tasks)
                dask_s.append(wall_s)
                check_same(reference, results, "dask", mismatches)
                paths += 1
                tiny_dask_s.append(timed_executor(dask, abs, tiny_tasks)[0])
                print(f", dask {wall_s:.2f} s", end="", flush=True)
            print(flush=True)

    points = args.points
    print(f"\nsweep of {points} points ({INERTIA} {args.inertia[0]:g} .. {args.inertia[1]:g}), {args.scenario}, "
          f"strategy {args.strategy}, scenario.duration_s {args.duration:g}, keep_files=False; {cpus} usable CPUs; "
          f"{args.repeat} repetitions, median [min, max] of the ratios within a repetition")
    print(f"  serial in process: {points / statistics.median(serial_s):.2f} points/s (the reference, 1.0)")
    print("points per second / serial's:")
    for workers in args.workers:
        for label, walls in (("start-up excluded", pool_warm_s), ("start-up included", pool_cold_s)):
            print(ratio_line(f"pool, {workers} worker{'s' if workers > 1 else ''}, {label}",
                             [s / w for s, w in zip(serial_s, walls[workers])]))
    if dask is not None:
        pool = pool_warm_s.get(dask.workers)
        print(f"Dask LocalCluster against the pool, {dask.workers} workers each, both warm:")
        print(ratio_line("points/s, dask / serial", [s / d for s, d in zip(serial_s, dask_s)]))
        if pool is not None:
            print(ratio_line("wall time a point, dask / pool", [d / p for d, p in zip(dask_s, pool)]))
            print(ratio_line("dask - pool a point", [1e3 * (d - p) / points for d, p in zip(dask_s, pool)], " ms"))
            print(ratio_line(f"no-op task ({args.tiny}), dask / pool",
                             [d / p for d, p in zip(tiny_dask_s, tiny_pool_s)]))
            print(ratio_line("no-op task, dask - pool", [1e3 * (d - p) / args.tiny
                                                         for d, p in zip(tiny_dask_s, tiny_pool_s)], " ms"))
            print(f"  (a no-op task alone, median: pool {1e3 * statistics.median(tiny_pool_s) / args.tiny:.3f} ms, "
                  f"dask {1e3 * statistics.median(tiny_dask_s) / args.tiny:.3f} ms)")
    if mismatches:
        raise SystemExit(f"benchmark: scores differ from the serial run's: {'; '.join(mismatches)}")
    print(f"scores: the same bit for bit on every path ({paths} sweeps against the serial one of their "
          f"repetition, {points} points each)")
    left = [f"{pid} ({command_line(pid)})" for pid in sorted(descendants(os.getpid()))
            if "multiprocessing.resource_tracker" not in command_line(pid)]  # it ends with this process
    print(f"child processes left (but multiprocessing's resource tracker): {'; '.join(left) if left else 'none'}")


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt as stop:
        print(f"\nbenchmark: stopped ({stop or 'Ctrl-C'}); the cluster and the pools are closed", file=sys.stderr)
        raise SystemExit(130) from None
