"""The loop's side of a rerun recording: a recorder process, told what to follow.

Logging is kept off the control path, and out of the loop's process: the
trace the loop fills anyway lives in shared memory, and a recorder *process*
(:mod:`harness.view.recording`, spawned, with a GIL of its own; this module
never imports rerun) sends the rows that are final (every ``FLUSH_S`` to a
viewer, in batches to a file alone). A streamer thread in the loop's process
was tried first: its ~2 ms of GIL per flush made a 1 kHz realtime loop miss
500-1300 deadlines in 5 s (benchmarks/streaming_cost.py).

The recorder is told the scenario as plain data (:class:`RecordingPlan`),
and a run's end-of-run marks, its events and the compare's zoom are worked
out here, once the run (or the compare) is over: the recorder imports rerun,
numpy and the trace, not the kinds.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Mapping
from multiprocessing.connection import wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

from harness.affinity import plan_cpus
from harness.lifeline import stop_signals_held
from harness.record.trace import Trace
from harness.view.options import ViewerOptions, warn
from harness.view.series import RecordingPlan, Zoom, views_of

if TYPE_CHECKING:
    from harness.report import StrategyRun

#: an event of the recording's ``/events`` log: (time in s on the scenario's timeline, level, text)
Event = tuple[float, str, str]


def _record(*args) -> None:
    """The recorder process's entry point: rerun is imported there, never here."""
    from harness.view.recording import record

    record(*args)


class RerunLog:
    """The loop's side of the recording: a recorder process, told what to follow.

    ``new_trace`` makes a run's trace in shared memory, ``follow`` hands it to
    the recorder, ``log_run_end`` gives it the marks of the run's scores and
    its events, ``log_compare_end`` the zoom of the compare's scores;
    ``close`` waits for it to write everything, then frees the shared memory.
    ``mode``: the runs' (the bus's wall-clock timing is logged in realtime only).
    """

    START_TIMEOUT_S = 30.0
    CLOSE_TIMEOUT_S = 60.0        # to write out what is left of a long compare
    INTERRUPTED_TIMEOUT_S = 5.0   # after Ctrl-C: the user wants out
    EXIT_TIMEOUT_S = 5.0          # from its last word to its exit

    def __init__(self, options: ViewerOptions, scenario, strategies: list[str], warn=warn,
                 mode: str = "lockstep") -> None:
        from harness.kinds import kind_of  # here, not at the top: the recorder process imports this module

        self._scenario = scenario
        self._kind = kind_of(scenario)
        self.warn = warn
        plan = RecordingPlan(scenario_name=scenario.name, control_period_s=scenario.control_period_s,
                             strategies=tuple(strategies), views=views_of(self._kind, scenario, mode),
                             marks=tuple(self._kind.marks(scenario)), zoom=self._zoom(None))
        context = multiprocessing.get_context("spawn")
        # Pipes, not a Queue and an Event: no semaphore to leak, no lock a stop could leave held, no thread.
        commands, self._commands = context.Pipe(duplex=False)
        self._replies, replies = context.Pipe(duplex=False)  # "ready", then "closed" or "viewing"
        self._process = context.Process(target=_record, args=(commands, replies, options, plan),
                                        name="hil-rerun", daemon=True)
        self._traces: list[Trace] = []
        self._followed: dict[str, Trace] = {}
        self._viewers: list[int] = []  # the pids of the viewers it started, once it has closed the recording
        # The recorder leaves the bench's process group as it starts (harness.lifeline): a signal to the
        # group reaches the bench alone, which closes the recording first.
        started = False
        try:
            try:
                with stop_signals_held():
                    self._process.start()
            finally:
                commands.close()
                replies.close()
            cpus = plan_cpus()
            if cpus:  # never on the CPU a realtime plant's loop will have to itself
                os.sched_setaffinity(self._process.pid, cpus.controller)
            # Its start-up (importing rerun, opening sinks: ~1-2 s of CPU) must not overlap a run.
            if self._reply(self.START_TIMEOUT_S) is None and self._process.is_alive():
                warn("hil: warning: the rerun recorder is slow to start; the runs go on")
            started = True
        finally:  # a stop during the start (Ctrl-C, SIGTERM) ends the recorder too
            if not started:
                self.close(interrupted=True)

    def new_trace(self, ticks: int, columns: tuple[str, ...], spill_dir: Path | None = None) -> Trace:
        """A trace in shared memory that the recorder can follow; freed by :meth:`close`, whatever happens."""
        trace = Trace(ticks, columns, shared=True, spill_dir=spill_dir)
        self._traces.append(trace)
        return trace

    def follow(self, strategy: str, trace: Trace, lag_rows: int) -> None:
        """Follow ``trace`` (from :meth:`new_trace`) live; rows older than ``lag_rows`` are final.

        In lockstep a row is final one tick later (the period's command comes
        before the next feedback is sent, its telemetry is filed before the
        next row is recorded); in realtime a late command can still fill its
        row, so the lag covers the 8-bit counter's reach.
        """
        self._followed[strategy] = trace
        self._tell(("stream", strategy, trace.shm.name, trace.ticks, trace.capacity, trace.data_columns, lag_rows))

    def log_run_end(self, strategy: str, run: StrategyRun, stopped: str | None = None) -> None:
        """The run of ``strategy`` is over: the recorder sends its last rows, then the kind's marks of its
        metrics (its limits, its scores' instants), then its events (the kind's lines of its scored events,
        ``LoopKind.event_log``, and :func:`run_events`; ``stopped``: why a stop ended it); a kind whose marks
        fail is a warning, the recording goes on."""
        trace = self._followed.pop(strategy, None)
        t_end_s = max((trace.length - 1) if trace is not None else 0, 0) * self._scenario.control_period_s
        marks: dict = {}
        scored: list = []
        if trace is not None and trace.length:
            try:
                marks = self._kind.mark_values(self._scenario, run.metrics, t_end_s)
                scored = self._kind.event_log(self._scenario, strategy, run.metrics)
            except Exception as err:  # a kind's bug must not cost the run its report
                self.warn(f"hil: warning: the rerun marks of {strategy} are left out ({type(err).__name__}: {err})")
        self._tell(("end", strategy, marks, scored + run_events(run, t_end_s, stopped)))

    def log_compare_end(self, results: Mapping[str, Mapping[str, Any]]) -> None:
        """The compare is over: the blueprint again, zoomed as the kind says from every strategy's metrics."""
        self._tell(("blueprint", self._zoom(results)))

    def _zoom(self, results: Mapping[str, Mapping[str, Any]] | None) -> Zoom | None:
        """The kind's zoom (:meth:`harness.loop.kind.LoopKind.zoom`); one that fails is a warning and no zoom."""
        try:
            return self._kind.zoom(self._scenario, results)
        except Exception as err:  # a kind's bug must not cost the run its recording
            self.warn(f"hil: warning: the rerun zoom is left out ({type(err).__name__}: {err})")
            return None

    def _tell(self, command: tuple) -> None:
        """Send the recorder a command; one that has died hears nothing (:meth:`close` says it failed)."""
        try:
            self._commands.send(command)
        except OSError:
            pass

    def _reply(self, timeout_s: float) -> tuple | None:
        """The recorder's next word, or None if it has none within ``timeout_s`` (or has ended)."""
        try:
            if wait([self._replies, self._process.sentinel], timeout_s) and self._replies.poll():
                return self._replies.recv()
        except (EOFError, OSError):
            pass
        return None

    def close(self, interrupted: bool = False) -> None:
        """Have the recorder send what is left and close the recording (the .rrd's footer), then free the
        traces' shared memory; a recorder that does not finish in time is stopped. The viewers it started
        stay open unless the runs were ``interrupted`` (:meth:`wait_for_viewers`)."""
        try:
            if self._process.is_alive():
                self._tell(("close", not interrupted))
                reply = self._reply(self.INTERRUPTED_TIMEOUT_S if interrupted else self.CLOSE_TIMEOUT_S)
                if reply is not None and reply[0] == "viewing":
                    self._viewers = reply[1]
                    return
                self._process.join(self.EXIT_TIMEOUT_S)
            self._stop()
        finally:
            self._commands.close()
            for trace in self._traces:
                trace.release(unlink=True)

    def wait_for_viewers(self) -> None:
        """With a viewer open (``--view``, ``--serve-web``): wait until the user closes it, or stops the bench
        (Ctrl-C, a signal), which closes it: the viewers never outlive the bench (:mod:`harness.lifeline`)."""
        if not self._viewers:
            return
        pids = ", ".join(str(pid) for pid in self._viewers)
        self.warn(f"hil: the rerun viewer (pid {pids}) shows the recording: close it, or press Ctrl-C, to end")
        try:
            self._process.join()
        except KeyboardInterrupt:
            pass
        finally:
            self._stop()

    def _stop(self) -> None:
        """The recorder's end: stopped if it is still running (its viewers end with it)."""
        if self._process.is_alive():
            if not self._viewers:
                self.warn("hil: warning: the rerun recorder did not finish; stopping it (the .rrd may be cut short)")
            self._process.terminate()
            self._process.join()
        elif self._process.exitcode:
            self.warn(f"hil: warning: the rerun recorder failed (exit code {self._process.exitcode}); "
                      "see its message above")
        self._replies.close()


def run_events(run: StrategyRun, t_end_s: float, stopped: str | None = None) -> list[Event]:
    """What happened in ``run``, for the recording's ``/events`` log: a plant fault (its message at its
    time), each ``[[faults]]`` entry's injections and what was detected of them (as its FaultRecord summary
    says), a criterion failed, an interruption (``stopped``), a run incomplete; at ``t_end_s`` what is known
    only at the run's end."""
    name = run.strategy
    events: list[Event] = []
    if run.fault:
        at_s = run.fault_t_s if run.fault_t_s is not None else t_end_s
        events.append((at_s, "ERROR", f"{name}: PLANT FAULT: {run.fault}"))
    for fault in run.faults:
        frames = f" on {', '.join(fault['frames'])}" if fault.get("frames") else ""
        what = f"fault #{fault['index'] + 1} {fault['kind']}{frames}"
        if not fault["injected"]:
            events.append((fault["start_s"], "INFO", f"{name}: {what}: nothing injected"))
            continue
        events.append((fault["first_t_s"], "WARN", f"{name}: {what}: {fault['injected']} injected from "
                       f"{fault['first_t_s'] * 1e3:.1f} ms to {fault['last_t_s'] * 1e3:.1f} ms"))
        events += [(found["first_t_s"], "WARN", f"{name}: {what}: {found['by']} detected {found['what']} "
                    f"x{found['count']}") for found in fault["detected"]]
    events += [(t_end_s, "ERROR", f"{name}: CRITERION FAILED: {outcome['why']}")
               for outcome in run.criteria if not outcome["passed"]]
    if stopped is not None:
        events.append((t_end_s, "ERROR", f"{name}: INTERRUPTED: {stopped}"))
    elif not run.complete:
        events.append((t_end_s, "ERROR", f"{name}: INCOMPLETE: {run.error or 'the run ended early'}"))
    return events
