"""The rerun recording, in the recorder process (:mod:`harness.view.live` starts it).

Everything that imports rerun lives here, so the loop's own process never
loads it; the recorder is told the scenario as plain data
(:class:`~harness.view.series.RecordingPlan`) and never imports the kinds.
It follows the shared traces it is told about and sends their final rows,
one ``rr.send_columns`` per series: every ``FLUSH_S`` to a viewer, and to
the file the whole run at its end (two streams of one recording; a send
costs ~0.7 ms whatever its length: a lockstep run's 50 ms of rows, ~60,
cost ~190 us a row, a batch of 8192 ~8 us; benchmarks/demo_time.py), or, a
run longer than the trace's ring, a quarter of the ring at a time.
A run's last rows go at its end, with what the run knows then (its kind's
marks, worked out by the bench: the torque limit, the score markers and
the settling band of a speed loop; a phase-current controller's output
limits) and its events (``/events``: its START, a plant fault, what a
``[[faults]]`` entry injected and what was detected of it, a criterion
failed, an interruption, a run incomplete). What is logged, and how the
blueprint lays it out, is the kind's (``LoopKind.views``, ``marks`` and
``zoom``: the compare's panel zoomed on the transient, guessed from the
scenario at the start and sent again from the scores at the compare's end);
the bus's timing is every kind's, in realtime.

A file gets few chunks (each send is one): one a series, whether a viewer
watched or not, besides its static style; a run longer than the ring is
compacted as the file closes (``rerun rrd optimize``).
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection, wait
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from harness.lifeline import forget_shared_memory, leave_process_group
from harness.record.trace import Trace
from harness.view.options import (FLUSH_S, GRPC_PORT, SERVE_WEB_GRPC_PORT, WEB_VIEWER_PORT, ViewerOptions,
                                  rerun_binary, warn)
from harness.view.series import STRATEGY_COLOURS, Mark, RecordingPlan, Series, Zoom

SCENARIO_TIMELINE = "scenario_time"
WALL_TIMELINE = "wall_time"
FLUSH_TIMEOUT_S = 5.0   # a viewer that never answers must not hold the run's end
GREY = (110, 110, 110)  # what is the scenario's, the same in every strategy's run (a reference, a limit)
BATCH_ROWS = 2 * Trace.SPILL_ROWS  # rows a send at most, to a viewer
EVENTS = "/events"
EVENTS_SHARE = 2  # the events view's height, relative to a compared signal's of share 1: a few lines
COMPACT_TIMEOUT_S = 30.0    # rerun rrd optimize of a long compare's file (~0.3 s for Table II's 6 MB)
COMPACT_BYTES_A_ROW = 64    # a chunk's bytes a row at most: a scalar, two timelines, a row id


@dataclass(frozen=True)
class FlushPolicy:
    """When the recorder sends a run's final rows: once ``batch_rows`` of them wait (None: at the run's end,
    in one send), or, to a viewer, once ``latency_s`` has passed since the last send (None: full batches
    only; the rest at the run's end)."""

    batch_rows: int | None
    latency_s: float | None

    @classmethod
    def of(cls, options: ViewerOptions) -> FlushPolicy:
        """The policy of the stream a viewer is on, if any; else the file's."""
        return cls.to_viewer() if options.live else cls.to_file()

    @classmethod
    def to_file(cls) -> FlushPolicy:
        """A file gets a run whole at its end: one chunk a series, and nothing sent while the loop runs."""
        return cls(None, None)

    @classmethod
    def to_viewer(cls) -> FlushPolicy:
        return cls(BATCH_ROWS, FLUSH_S)

    def for_trace(self, trace: Trace) -> FlushPolicy:
        """The policy for ``trace``: a ring that is reused gets batches of at most a quarter of it (the loop
        clears a row ``capacity - SPILL_ROWS`` ticks after it wrote it; rows cleared before they are sent are
        left out of the recording)."""
        if trace.capacity >= trace.ticks:
            return self
        return replace(self, batch_rows=min(self.batch_rows or trace.capacity, trace.capacity // 4))

    def due(self, waiting_rows: int, waited_s: float) -> bool:
        """Whether ``waiting_rows`` final rows go now, ``waited_s`` after the run's last send."""
        if waiting_rows <= 0:
            return False
        return ((self.batch_rows is not None and waiting_rows >= self.batch_rows)
                or (self.latency_s is not None and waited_s >= self.latency_s))


class _Outlet:
    """One recording stream and its sinks (the .rrd file, or the viewers), with when it is sent rows, and
    what it has been sent (the chunks and rows of each entity path's data)."""

    def __init__(self, recording_id: str, sinks: list, policy: FlushPolicy) -> None:
        self.stream = rr.RecordingStream("hil-bench", recording_id=recording_id)
        self.sinks = sinks
        self.policy = policy
        self.sends: Counter[str] = Counter()
        self.rows: Counter[str] = Counter()
        self.events: list[tuple[float, str, str]] = []  # kept for one send as it closes (a file's)

    @property
    def live(self) -> bool:
        return self.policy.latency_s is not None

    def send_columns(self, path: str, indexes: list, columns, rows: int) -> None:
        self.stream.send_columns(path, indexes=indexes, columns=columns)
        self.sends[path] += 1
        self.rows[path] += rows


class _Stream:
    """A run the recorder follows: its trace, how many rows are not final yet (``lag_rows``), and for each
    outlet when it is due rows and how many it has been sent."""

    def __init__(self, trace: Trace, lag_rows: int, outlets: Sequence[_Outlet]) -> None:
        self.trace = trace
        self.lag_rows = lag_rows
        self.policies = [outlet.policy.for_trace(trace) for outlet in outlets]
        self.sent = [0] * len(outlets)
        self.sent_at_s = [time.monotonic()] * len(outlets)


def _ns(seconds: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(seconds) * 1e9).astype("int64").astype("timedelta64[ns]")


def _legend(corner: str | None = None) -> rrb.PlotLegend:
    """A legend that shows on a screenshot, not only on hovering."""
    return rrb.PlotLegend(visible=True, **({"corner": corner} if corner else {}))


def _compare_panes(strategies: list[str], views: Mapping[str, Sequence[Series]], marks: Sequence[Mark],
                   zoom: Zoom | None, link) -> list[tuple[rrb.TimeSeriesView, int]]:
    """One pane per compared signal, every strategy overlaid, with what is drawn on it (the reference once,
    each strategy's marks, a limit once); the zoomed signal gets the zoom above a pane of the whole run."""
    first = strategies[0]
    signals = [s for group in views.values() for s in group]
    panes = []
    for compared in sorted((s for s in signals if s.in_compare), key=lambda s: -s.compare_share):
        name = f"{compared.label} ({compared.unit})" if compared.unit else compared.label
        lines = [f"/{strategy}/{compared.path}" for strategy in strategies]
        lines += [f"/{first}/{s.path}" for s in signals if s.drawn_on == compared.path]
        limits = [f"/{first}/{m.path}" for m in marks if m.drawn_on == compared.path and m.common]
        scores = [f"/{strategy}/{m.path}" for m in marks if m.drawn_on == compared.path and not m.common
                  for strategy in strategies]
        if zoom is None or zoom.path != compared.path:
            panes.append((rrb.TimeSeriesView(name=name, contents=lines + limits + scores, axis_x=link,
                                             plot_legend=_legend(), visible=compared.compare_shown),
                          compared.compare_share))
            continue
        window = rr.TimeRange(start=rr.TimeRangeBoundary.absolute(seconds=zoom.time_s[0]),
                              end=rr.TimeRangeBoundary.absolute(seconds=zoom.time_s[1]))
        panes.append((rrb.TimeSeriesView(
            name=f"{name}: the transient", contents=lines + limits + scores,
            axis_x=rrb.archetypes.TimeAxis(link=rrb.components.LinkAxis.Independent, view_range=window),
            axis_y=rrb.ScalarAxis(range=zoom.value, zoom_lock=False), plot_legend=_legend("LeftTop")),
            compared.compare_share))
        panes.append((rrb.TimeSeriesView(name=f"{name}: the whole run", contents=lines + limits, axis_x=link,
                                         plot_legend=_legend()), (compared.compare_share + 1) // 2))
    return panes


def blueprint(strategies: list[str], views: Mapping[str, Sequence[Series]], marks: Sequence[Mark] = (),
              zoom: Zoom | None = None) -> rrb.Blueprint:
    """One strategy: the views stacked, each with its marks. Several: one view per compared signal, every
    strategy overlaid, the kind's ``zoom`` (Espina et al., Fig. 13) above the whole run of its signal.
    Then the run's events (a text log).

    Time axes are linked (the zoom's excepted); every view has a legend.
    """
    link = rrb.archetypes.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    if len(strategies) == 1:
        (strategy,) = strategies
        panes = [(rrb.TimeSeriesView(name=name, contents=[f"/{strategy}/{s.path}" for s in series]
                                     + [f"/{strategy}/{m.path}" for m in marks if m.view == name],
                                     axis_x=link, plot_legend=_legend()), 3 if i == 0 else 1)
                 for i, (name, series) in enumerate(views.items())]
    else:
        panes = _compare_panes(strategies, views, marks, zoom, link)
    columns = rrb.TextLogColumns(text_log_columns=[  # not the entity path: every event is at /events
        rrb.encodings.TextLogColumn("EntityPath", visible=False), "LogLevel", "Body"])
    panes.append((rrb.TextLogView(name="events", origin=EVENTS, columns=columns), EVENTS_SHARE))
    return rrb.Blueprint(rrb.Vertical(*(pane for pane, _ in panes), row_shares=[share for _, share in panes]),
                         collapse_panels=True)


def _style(style: str, name: str, colour: tuple[int, int, int]):
    """The rerun series archetype of a mark's (or a series') style."""
    if style == "points":
        return rr.SeriesPoints(names=name, colors=colour, markers="diamond", marker_sizes=6.0)
    if style == "dots":
        return rr.SeriesPoints(names=name, colors=colour)
    return rr.SeriesLines(names=name, colors=colour, **({"widths": 0.5} if style == "thin" else {}))


class _Recording:
    """The rerun recording itself: its outlets, styling, rows, end-of-run marks, events, the blueprint.

    The file and the viewers are two streams of one recording (its id): a viewer gets the rows every
    ``FLUSH_S``, the file a batch at a time, so that a run watched live leaves a file of few chunks too.
    """

    def __init__(self, options: ViewerOptions, plan: RecordingPlan) -> None:
        self.period_ns = round(plan.control_period_s * 1e9)
        self.plan = plan
        self.series = plan.series
        self.marks = plan.marks
        self.rrd_path = options.rrd_path
        recording_id = str(uuid.uuid4())
        self.outlets: list[_Outlet] = []
        self.file: _Outlet | None = None
        self.viewers: list[subprocess.Popen] = []  # the rerun binaries started for a viewer
        if options.rrd_path:
            options.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            self.file = _Outlet(recording_id, [rr.FileSink(str(options.rrd_path))], FlushPolicy.to_file())
            self.outlets.append(self.file)
        urls = [options.connect_url] if options.connect_url else []
        if options.serve_web_bind:
            urls.append(self._start_viewer(["--serve-web", "--bind", options.serve_web_bind,
                                            "--web-viewer-port", str(WEB_VIEWER_PORT)], SERVE_WEB_GRPC_PORT,
                                           f"web viewer on http://{options.serve_web_bind}:{WEB_VIEWER_PORT}"))
        if options.spawn:
            urls.append(self._start_viewer(["--bind", "127.0.0.1"], GRPC_PORT, "rerun viewer"))
        if any(urls):
            self.outlets.append(_Outlet(recording_id, [rr.GrpcSink(url) for url in urls if url],
                                        FlushPolicy.to_viewer()))
        strategies = list(plan.strategies)
        for outlet in self.outlets:
            outlet.stream.send_recording_name(plan.scenario_name)
            outlet.stream.set_sinks(*outlet.sinks,
                                    default_blueprint=blueprint(strategies, plan.views, self.marks, plan.zoom))
            for i, strategy in enumerate(strategies):
                self._log_styles(outlet.stream, strategy, STRATEGY_COLOURS[i % len(STRATEGY_COLOURS)])

    def follow(self, trace: Trace, lag_rows: int) -> _Stream:
        return _Stream(trace, lag_rows, self.outlets)

    def send_due(self, strategy: str, stream: _Stream, now_s: float) -> None:
        """The final rows of ``stream`` to each outlet that is due them."""
        final = stream.trace.length - stream.lag_rows
        for i, outlet in enumerate(self.outlets):
            if stream.policies[i].due(final - stream.sent[i], now_s - stream.sent_at_s[i]):
                self.send_rows(strategy, stream.trace, stream.sent[i], final, outlet)
                stream.sent[i], stream.sent_at_s[i] = final, now_s

    def send_rest(self, strategy: str, stream: _Stream) -> None:
        """Every row of ``stream`` not sent yet, to each outlet (the run's end, or the recorder's)."""
        for i, outlet in enumerate(self.outlets):
            self.send_rows(strategy, stream.trace, stream.sent[i], stream.trace.length, outlet)
            stream.sent[i] = stream.trace.length

    def _start_viewer(self, arguments: list[str], port: int, what: str) -> str | None:
        """Start the ``rerun`` binary (a viewer window, or the web viewer) and return its gRPC URL, or None."""
        binary = rerun_binary()
        if shutil.which(binary) is None:
            warn(f"hil: warning: the {what} could not start (no program {binary}); the run goes on without it")
            return None
        # Through harness.lifeline: it ends with this process, which ends with the bench.
        server = subprocess.Popen([sys.executable, "-m", "harness.lifeline", str(os.getpid()), binary, *arguments,
                                   "--port", str(port)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, start_new_session=True)
        self.viewers.append(server)
        deadline = time.monotonic() + FLUSH_TIMEOUT_S
        while server.poll() is None and time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            except OSError:
                time.sleep(0.1)  # waiting for a server to listen
                continue
            warn(f"hil: {what} (pid {server.pid}; it closes with the bench)")
            return f"rerun+http://127.0.0.1:{port}/proxy"
        warn(f"hil: warning: the {what} could not start (exit code {server.poll()}: no display, or port {port} "
             "taken?); the run goes on without it")
        return None

    def _log_styles(self, recording: rr.RecordingStream, strategy: str, colour: tuple[int, int, int]) -> None:
        log = recording.log
        for series in self.series:
            style = "dots" if series.path.startswith("bus/") else "line"
            named = self._named(strategy, series.label, series.common, colour)
            log(f"/{strategy}/{series.path}", _style(style, *named), static=True)
        for mark in self.marks:
            log(f"/{strategy}/{mark.path}", _style(mark.style, *self._named(strategy, mark.label, mark.common, colour)),
                static=True)

    @staticmethod
    def _named(strategy: str, label: str, common: bool, colour: tuple[int, int, int]) -> tuple[str, tuple]:
        """A legend's name and colour: the scenario's own (``common``) in grey, without a strategy's name."""
        return (label, GREY) if common else (f"{strategy}: {label}", colour)

    def send_rows(self, strategy: str, trace: Trace, start: int, end: int, outlet: _Outlet | None = None) -> None:
        """Rows [start, end) of every trace series, one ``send_columns`` each (with wall time in realtime), to
        ``outlet`` (None: every one).

        Rows the loop has already reused (a recorder more than the ring behind, seconds) are left out.
        """
        if trace.capacity < trace.ticks:  # a ring that is reused: keep a chunk clear of the next clearing
            start = max(start, trace.length - trace.capacity + 2 * Trace.SPILL_ROWS)
        if end <= start:
            return
        times = (np.arange(start, end, dtype=np.int64) * self.period_ns).astype("timedelta64[ns]")
        lateness = trace.rows("tick_lateness_s", start, end)
        wall = times + _ns(lateness) if np.isfinite(lateness).all() else None

        def indexes_at(keep: np.ndarray | slice) -> list[rr.TimeColumn]:
            indexes = [rr.TimeColumn(SCENARIO_TIMELINE, duration=times[keep])]
            if wall is not None:
                indexes.append(rr.TimeColumn(WALL_TIMELINE, duration=wall[keep]))
            return indexes

        every_row = None  # the time columns of the series with a value at every row, made once for all of them
        for series in self.series:
            values = np.array(trace.rows(series.column, start, end))  # a copy: the loop may reuse the rows
            keep = np.isfinite(values)
            if keep.all():
                every_row = every_row or indexes_at(slice(None))
                indexes = every_row
            elif keep.any():
                indexes, values = indexes_at(keep), values[keep]
            else:
                continue
            columns = rr.Scalars.columns(scalars=values)
            for to in [outlet] if outlet is not None else self.outlets:
                to.send_columns(f"/{strategy}/{series.path}", indexes, columns, len(values))

    def send_marks(self, strategy: str, marks: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """A run's marks, once it has ended (its limits, its scores' instants): (times in s, values) by path."""
        for path, (t_s, values) in marks.items():
            self._send(f"/{strategy}/{path}", t_s, values)

    def _send(self, path: str, t_s: np.ndarray, values: np.ndarray) -> None:
        indexes = [rr.TimeColumn(SCENARIO_TIMELINE, duration=_ns(t_s))]
        for outlet in self.outlets:
            outlet.send_columns(path, indexes, rr.Scalars.columns(scalars=values), len(values))

    def log_events(self, events: Sequence[tuple[float, str, str]]) -> None:
        """Events (time in s, ``INFO``/``WARN``/``ERROR``, text) on ``/events``: at once to a viewer, kept for
        one send as it closes to a file."""
        for outlet in self.outlets:
            outlet.events += events
            if outlet.live and outlet.events:
                self._send_events(outlet)

    @staticmethod
    def _send_events(outlet: _Outlet) -> None:
        events = sorted(outlet.events, key=lambda event: event[0])
        outlet.events = []
        outlet.send_columns(EVENTS, [rr.TimeColumn(SCENARIO_TIMELINE, duration=_ns([t for t, _, _ in events]))],
                            rr.TextLog.columns(text=[text for _, _, text in events],
                                               level=[level for _, level, _ in events]), len(events))

    def send_blueprint(self, zoom: Zoom | None) -> None:
        """The blueprint again, with the zoom the compare's scores give (made active: a viewer switches to it)."""
        layout = blueprint(list(self.plan.strategies), self.plan.views, self.marks, zoom)
        for outlet in self.outlets:
            outlet.stream.send_blueprint(layout, make_active=True, make_default=True)

    def close(self, compact: bool = True) -> None:
        """Send the events kept, write the .rrd's footer, then compact the file if a series went to it in
        several chunks (a run longer than a batch, or than the trace's ring; not when ``compact`` is False: a
        recorder stopped closes at once)."""
        try:
            for outlet in self.outlets:
                try:
                    if outlet.events:
                        self._send_events(outlet)
                    outlet.stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
                finally:
                    outlet.stream.disconnect()  # writes the .rrd's footer
        finally:
            file = self.file
            if compact and file is not None and file.sends and max(file.sends.values()) > 1:
                compact_rrd(self.rrd_path, max(file.rows.values()))


def compact_rrd(path: Path, max_rows: int) -> None:
    """Rewrite the .rrd at ``path`` with each entity's data in one chunk (``rerun rrd optimize``, up to
    ``max_rows`` rows a chunk); one that cannot be compacted is kept as it is, with a warning."""
    partial = path.with_name(path.name + ".partial")
    command = [rerun_binary(), "rrd", "optimize", str(path), "-o", str(partial), "--max-rows", str(max_rows),
               "--max-size", f"{max(2 << 20, COMPACT_BYTES_A_ROW * max_rows)}B"]
    try:
        try:
            done = subprocess.run(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, timeout=COMPACT_TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as err:
            why = str(err)
        else:
            why = (done.stderr.strip().splitlines() or [f"exit code {done.returncode}"])[-1]
            if done.returncode == 0 and partial.is_file():
                os.replace(partial, path)
                return
        warn(f"hil: warning: {path} is left in many chunks (rerun rrd optimize: {why})")
    finally:  # a recorder stopped as it compacted (SIGTERM) keeps the file it had
        partial.unlink(missing_ok=True)


def _terminated(signum: int, frame: object) -> None:
    """SIGTERM (the bench stopping a recorder that did not finish in time, or systemd's stop of a whole
    cgroup): close the recording with what it has; a second one does not cut that short."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise SystemExit()


def record(commands: Connection, replies: Connection, options: ViewerOptions, plan: RecordingPlan) -> None:
    """The recorder process: follow the shared traces it is told about until "close" (or its parent dies);
    it says "ready", then "closed", or "viewing" if a viewer it started is open and the bench wants to keep it
    open: it then waits for the viewers to close (or for SIGTERM, or its parent's end), and they end with it.

    A run cut short (the bench interrupted, or gone) keeps the rows it had: they are sent before the
    recording is closed. The process runs in a process group of its own (:mod:`harness.lifeline`), ignores
    Ctrl-C and SIGHUP (the bench tells it when to close) and closes the recording on SIGTERM; a bench
    that was killed leaves it the traces' shared memory to unlink.
    """
    bench_group = leave_process_group({signal.SIGINT: signal.SIG_IGN, signal.SIGHUP: signal.SIG_IGN,
                                       signal.SIGTERM: _terminated})
    recording = _Recording(options, plan)
    parent = multiprocessing.parent_process()
    streams: dict[str, _Stream] = {}
    followed: list[str] = []  # the names of the traces' shared memory blocks
    keep_viewers = False  # the runs were not interrupted: the viewers stay open, the file is compacted
    try:
        _say(replies, ("ready",))
        while parent is None or parent.is_alive():
            try:
                command = commands.recv() if commands.poll(FLUSH_S) else None
            except EOFError:  # the bench is gone
                break
            if command is not None and command[0] == "close":
                keep_viewers = command[1]
                break
            if command is not None and command[0] == "stream":
                _, strategy, name, ticks, capacity, columns, lag_rows = command
                trace = Trace.attach(name, ticks, capacity, columns)
                streams[strategy] = recording.follow(trace, lag_rows)
                followed.append(name)
                recording.log_events([(0.0, "INFO", f"{strategy}: START")])
            if command is not None and command[0] == "blueprint":
                recording.send_blueprint(command[1])
            now_s = time.monotonic()
            for strategy, stream in streams.items():
                recording.send_due(strategy, stream, now_s)
            if command is not None and command[0] == "end":
                _, strategy, marks, events = command
                if strategy in streams:
                    stream = streams.pop(strategy)
                    recording.send_rest(strategy, stream)
                    recording.send_marks(strategy, marks)
                    stream.trace.release()
                recording.log_events(events)
    finally:
        try:
            for strategy, stream in streams.items():
                recording.send_rest(strategy, stream)
        finally:
            for stream in streams.values():
                stream.trace.release()
            try:
                recording.close(compact=keep_viewers)
            finally:
                if parent is not None and not parent.is_alive():  # killed: the bench cannot unlink them
                    forget_shared_memory(bench_group, blocks=tuple(followed))
    viewers = [viewer for viewer in recording.viewers if viewer.poll() is None] if keep_viewers else []
    _say(replies, ("viewing", [viewer.pid for viewer in viewers]) if viewers else ("closed",))
    running = [os.pidfd_open(viewer.pid) for viewer in viewers]  # readable once the viewer has ended
    while running and parent.is_alive():
        ended = wait([*running, parent.sentinel])
        running = [fd for fd in running if fd not in ended]


def _say(replies: Connection, reply: tuple) -> None:
    """Tell the bench; one that is gone hears nothing."""
    try:
        replies.send(reply)
    except OSError:
        pass
