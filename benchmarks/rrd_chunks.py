"""How many chunks a run's .rrd holds, before and after, side by side in one run (issue 14, item 2).

Each case is run with an earlier commit (``git archive REV``, bf36724 by
default: before the recorder compacted its file) and with this checkout, the
same virtualenv, the virtual bus; ``rerun rrd stats`` of each .rrd gives its
chunks, its entity paths and the most chunks of one entity path (a series'
static style is one chunk of its own):

* lockstep: ``hil compare espina_table2_no_load`` to a file alone;
* realtime: ``hil compare espina_table2_1khz --mode realtime``;
* ring: ``hil run espina_table2_no_load --strategy conditioned`` for 7 s
  (70,001 ticks: longer than the trace's ring of 65,536 rows, sent a batch at
  a time);
* live: the lockstep compare streamed to a viewer's gRPC server as well
  (``rerun --serve-grpc --bind 127.0.0.1``, started and stopped here by pid),
  which the recorder flushes every ``FLUSH_S``.

Each case's wall time is hil's whole run (the compaction included), and the
recorder process's CPU (user + system, read from ``/proc`` every
``POLL_S`` while it lives: the last poll's tail is missed) over the rows it
recorded (ticks times strategies): its start-up (importing rerun, ~1.5 s)
included, which a short compare's rows hardly add to (``demo_time.py``'s
rows part measures the sends alone).

    .venv/bin/python benchmarks/rrd_chunks.py
    .venv/bin/python benchmarks/rrd_chunks.py --before HEAD~3 --cases lockstep live
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from _common import ROOT, export_commit, proc_stat

PYTHON = ROOT / ".venv" / "bin" / "python"
RERUN = ROOT / ".venv" / "bin" / "rerun"
BASE = "bf36724"
GRPC_PORT = 9879  # not the bench's 9876/9877/9090 nor the screenshot script's 9878
CASES = {
    "lockstep": ["compare", "espina_table2_no_load"],
    "realtime": ["compare", "espina_table2_1khz", "--mode", "realtime"],
    "ring": ["run", "espina_table2_no_load", "--strategy", "conditioned", "--set", "scenario.duration_s=7.0"],
    "live": ["compare", "espina_table2_no_load"],
}
RUN_TIMEOUT_S = 600.0
POLL_S = 0.02


@dataclass(frozen=True)
class Stats:
    chunks: int
    entity_paths: int
    most_chunks_a_path: int
    wall_s: float
    recorder_cpu_s: float
    rows: int


def _is_recorder(pid: int) -> bool:
    try:
        return "rerun_bindings" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def follow_recorder(hil: subprocess.Popen, cpu: dict[int, float], stop: threading.Event) -> None:
    """Poll /proc until ``stop`` for hil's children that load rerun (its recorder): their CPU seconds by pid."""
    while not stop.is_set():
        for name in os.listdir("/proc"):
            if name.isdigit() and (stat := proc_stat(int(name))) is not None and stat[0] == hil.pid:
                if int(name) in cpu or _is_recorder(int(name)):
                    cpu[int(name)] = stat[1]
        stop.wait(POLL_S)


def rrd_stats(path: Path, wall_s: float, recorder_cpu_s: float, rows: int) -> Stats:
    """``rerun rrd stats`` of ``path``: its overview and its chunks per entity path."""
    text = subprocess.run([str(RERUN), "rrd", "stats", str(path)], capture_output=True, text=True, check=True).stdout
    def number(name: str) -> int:  # rerun groups the digits with a thin space: 1 343
        return int(re.sub(r"\D", "", re.search(rf"^{name} = (.+)$", text, re.M).group(1)))

    chunks, paths = number("num_chunks"), number("num_entity_paths")
    per_path = [int(n) for n in re.findall(r"^/\S*: (\d+)$", text, re.M)]
    return Stats(chunks, paths, max(per_path), wall_s, recorder_cpu_s, rows)


class GrpcServer:
    """``rerun --serve-grpc`` on 127.0.0.1, stopped by pid."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.process = subprocess.Popen([str(RERUN), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and self.process.poll() is None:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                return
            except OSError:
                time.sleep(0.1)  # waiting for the server to listen
        self.stop()
        raise SystemExit(f"rrd_chunks: rerun --serve-grpc did not listen on 127.0.0.1:{port}")

    @property
    def url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    def stop(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)  # its own session: the console script and its binary
            self.process.wait(timeout=10)


def run_case(tree: Path, case: str, out: Path, server: GrpcServer | None) -> Stats:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)  # ahead of the editable install's mapping onto this checkout
    command = [str(PYTHON), "-m", "harness.cli", "-q", *CASES[case], "--out", str(out)]
    if server is not None:
        command += ["--connect", server.url]
    started = time.perf_counter()
    hil = subprocess.Popen(command, env=env, cwd=tempfile.gettempdir(), stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    cpu: dict[int, float] = {}
    stop = threading.Event()
    follower = threading.Thread(target=follow_recorder, args=(hil, cpu, stop))
    follower.start()
    try:
        _, errors = hil.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        stop.set()
        follower.join()
        if hil.poll() is None:
            hil.kill()
    wall_s = time.perf_counter() - started
    if hil.returncode not in (0, 3, 4, 5):  # ok, incomplete, plant fault, a realtime budget not held
        sys.stderr.write(errors)
        raise SystemExit(f"rrd_chunks: {' '.join(command)} exited with {hil.returncode}")
    report = json.loads((out / "report.json").read_text())
    rows = sum(result["timing"]["periods"] + 1 for result in report["results"].values())
    return rrd_stats(out / "trace.rrd", wall_s, sum(cpu.values()), rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--before", default=BASE, metavar="REV", help=f"the commit to compare with ({BASE})")
    parser.add_argument("--cases", nargs="+", choices=tuple(CASES), default=list(CASES))
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load average {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        before.mkdir()
        export_commit(args.before, before)
        trees = (("before", before), ("after", ROOT))
        print(f"chunks of each .rrd (before = {args.before}, after = this checkout), rerun rrd stats")
        print(f"{'case':10s} {'':6s} {'chunks':>7s} {'paths':>6s} {'max/path':>9s} {'hil wall s':>11s} "
              f"{'rows':>7s} {'recorder CPU s':>15s} {'us a row':>9s}", flush=True)
        for case in args.cases:
            server = GrpcServer(GRPC_PORT) if case == "live" else None
            try:
                for label, tree in trees:
                    s = run_case(tree, case, Path(tmp) / f"{case}-{label}", server)
                    print(f"{case if label == 'before' else '':10s} {label:6s} {s.chunks:7d} {s.entity_paths:6d} "
                          f"{s.most_chunks_a_path:9d} {s.wall_s:11.1f} {s.rows:7d} {s.recorder_cpu_s:15.2f} "
                          f"{s.recorder_cpu_s / s.rows * 1e6:9.1f}", flush=True)
            finally:
                if server is not None:
                    server.stop()


if __name__ == "__main__":
    main()
