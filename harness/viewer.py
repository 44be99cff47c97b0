"""Live traces in rerun: where a run's recording goes, and the process that makes it.

Every strategy's run is logged under ``/<strategy>/...``, with entity paths
that read like the block diagram (``/conditioned/plant/speed``,
``/conditioned/controller/integrator``, ``/conditioned/bus/latency``; a
phase-current run's ``/pr_fixed/controller/output/a``,
``/pr_fixed/plant/current/b``). Time is
the ``scenario_time`` timeline in int64 nanoseconds (tick k at k times the
control period, exactly); realtime rows add a ``wall_time`` timeline (tick
time plus the tick's measured lateness).

Logging is kept off the control path, and out of the loop's process: the
trace the loop fills anyway lives in shared memory, and a recorder *process*
(``harness.rerun_recording``, spawned, with a GIL of its own; this module
never imports rerun) sends the rows that are final every ``FLUSH_S``. A
streamer thread in the loop's process was tried first: its ~2 ms of GIL per
flush made a 1 kHz realtime loop miss 500-1300 deadlines in 5 s
(benchmarks/streaming_cost.py).

Sinks: an .rrd file (``--rrd``, ``DIR/trace.rrd`` by default), a spawned
viewer (``--view``), an already running viewer (``--connect URL``), and a web
viewer served by the ``rerun`` binary (``--serve-web [ADDRESS]``); the bench's
servers bind 127.0.0.1 unless told otherwise. A viewer that cannot start or
answer is one warning; the run and its .rrd go on.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from harness.affinity import plan_cpus
from harness.recorder import Trace
from harness.scenario import Scenario

FLUSH_S = 0.05
GRPC_PORT = 9876            # a viewer spawned with --view
SERVE_WEB_GRPC_PORT = 9877  # the --serve-web server's gRPC side
WEB_VIEWER_PORT = 9090


def warn(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def rerun_binary() -> str:
    """The viewer binary itself (not the ``rerun`` console script, whose pid is not the server's);
    ``$HIL_RERUN_BINARY`` if set (a viewer of another version, or none at all)."""
    if os.environ.get("HIL_RERUN_BINARY"):
        return os.environ["HIL_RERUN_BINARY"]
    try:
        import rerun_cli
    except ImportError:
        return shutil.which("rerun") or "rerun"
    return str(Path(rerun_cli.__file__).parent / "rerun")


@dataclass(frozen=True)
class ViewerOptions:
    rrd_path: Path | None = None
    spawn: bool = False
    connect_url: str | None = None
    serve_web_bind: str | None = None

    @property
    def enabled(self) -> bool:
        return bool(self.rrd_path or self.spawn or self.connect_url or self.serve_web_bind)


class RerunLog:
    """The loop's side of the recording: a recorder process, told what to follow.

    ``new_trace`` makes a run's trace in shared memory, ``follow`` hands it to
    the recorder, ``log_run_end`` gives it the run's scores; ``close`` waits
    for it to write everything, then frees the shared memory.
    """

    START_TIMEOUT_S = 30.0
    CLOSE_TIMEOUT_S = 60.0        # to write out what is left of a long compare
    INTERRUPTED_TIMEOUT_S = 5.0   # after Ctrl-C: the user wants out

    def __init__(self, options: ViewerOptions, scenario: Scenario, strategies: list[str], warn=warn) -> None:
        from harness import rerun_recording

        context = multiprocessing.get_context("spawn")
        self._commands = context.Queue()
        ready = context.Event()
        self._process = context.Process(target=rerun_recording.record,
                                        args=(self._commands, ready, options, scenario, strategies),
                                        name="hil-rerun", daemon=True)
        # A terminal's Ctrl-C reaches the whole process group: the recorder ignores it and finishes
        # what the bench tells it to (the setting is inherited across the spawn).
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self._process.start()
        finally:
            signal.signal(signal.SIGINT, previous)
        cpus = plan_cpus()
        if cpus:  # never on the CPU a realtime plant's loop will have to itself
            os.sched_setaffinity(self._process.pid, cpus.controller)
        self._traces: list[Trace] = []
        self.warn = warn
        # Its start-up (importing rerun, opening sinks: ~1-2 s of CPU) must not overlap a run.
        if not ready.wait(self.START_TIMEOUT_S):
            warn("hil: warning: the rerun recorder is slow to start; the runs go on")

    def new_trace(self, ticks: int, columns: tuple[str, ...]) -> Trace:
        """A trace in shared memory that the recorder can follow; freed by :meth:`close`, whatever happens."""
        trace = Trace(ticks, shared=True, columns=columns)
        self._traces.append(trace)
        return trace

    def follow(self, strategy: str, trace: Trace, lag_rows: int) -> None:
        """Follow ``trace`` (from :meth:`new_trace`) live; rows older than ``lag_rows`` are final.

        In lockstep a row is final one tick later (the period's telemetry and
        command come before the next feedback); in realtime a late command
        can still fill its row, so the lag covers the 8-bit counter's reach.
        """
        self._commands.put(("stream", strategy, trace.shm.name, trace.ticks, trace.data_columns, lag_rows))

    def log_run_end(self, strategy: str, metrics: dict) -> None:
        self._commands.put(("end", strategy, metrics))

    def close(self, interrupted: bool = False) -> None:
        try:
            self._commands.put(("close",))
            self._process.join(self.INTERRUPTED_TIMEOUT_S if interrupted else self.CLOSE_TIMEOUT_S)
            if self._process.is_alive():
                self.warn("hil: warning: the rerun recorder did not finish; stopping it (the .rrd may be cut short)")
                self._process.terminate()
                self._process.join()
            elif self._process.exitcode:
                self.warn(f"hil: warning: the rerun recorder failed (exit code {self._process.exitcode}); "
                          "see its message above")
        finally:
            self._commands.cancel_join_thread()  # what it did not read must not hold our exit
            self._commands.close()
            for trace in self._traces:
                trace.release(unlink=True)
