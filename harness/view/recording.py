"""The rerun recording, in the recorder process (:mod:`harness.view.live` starts it).

Everything that imports rerun lives here, so the loop's own process never
loads it. The recorder follows the shared traces it is told about, sends each
final row with one ``rr.send_columns`` per series every ``FLUSH_S``, and logs
what a run knows at its end (its kind's marks: the torque limit, the score
markers and the settling band of a speed loop; a phase-current controller's
output limits). What is logged, and how the blueprint lays it out, is the
kind's (``LoopKind.views`` and ``marks``); the bus's timing is every kind's.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
import socket
import subprocess
import time
from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from harness.kinds import kind_of
from harness.loop.kind import LoopKind
from harness.record.trace import Trace
from harness.view.options import (FLUSH_S, GRPC_PORT, SERVE_WEB_GRPC_PORT, WEB_VIEWER_PORT, ViewerOptions,
                                  rerun_binary, warn)
from harness.view.series import Mark, Series

SCENARIO_TIMELINE = "scenario_time"
WALL_TIMELINE = "wall_time"
FLUSH_TIMEOUT_S = 5.0   # a viewer that never answers must not hold the run's end
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127))  # one colour per strategy, the same in every view

#: What the clock and the bus did, for every kind (the trace's timing columns).
BUS_VIEW = "bus (s)"
BUS_SERIES = (
    Series("bus/latency", "loop_latency_s", "loop latency", "s"),
    Series("bus/tick_lateness", "tick_lateness_s", "tick lateness", "s"),
)


def views_of(kind: LoopKind, scenario) -> dict[str, tuple[Series, ...]]:
    """The kind's views of the scenario, then the bus's."""
    return {**{name: tuple(group) for name, group in kind.views(scenario).items()}, BUS_VIEW: BUS_SERIES}


def _ns(seconds: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(seconds) * 1e9).astype("int64").astype("timedelta64[ns]")


def blueprint(strategies: list[str], views: Mapping[str, Sequence[Series]], marks: Sequence[Mark] = ()) -> rrb.Blueprint:
    """One strategy: the views stacked, each with its marks. Several: one view per compared signal,
    every strategy overlaid.

    Time axes are linked; only the first view carries a legend (the series are
    named after their strategy, which hovering shows everywhere).
    """
    link = rrb.archetypes.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    hidden = rrb.archetypes.PlotLegend(visible=False)
    if len(strategies) == 1:
        (strategy,) = strategies
        groups = [(name, [f"/{strategy}/{s.path}" for s in series]
                   + [f"/{strategy}/{m.path}" for m in marks if m.view == name])
                  for name, series in views.items()]
        shares = [3] + [1] * (len(groups) - 1)
    else:
        compared = [s for group in views.values() for s in group if s.in_compare]
        ordered = sorted(compared, key=lambda s: -s.compare_share)
        groups = [(f"{s.label} ({s.unit})" if s.unit else s.label,
                   [f"/{strategy}/{s.path}" for strategy in strategies]) for s in ordered]
        shares = [s.compare_share for s in ordered]
    panes = [rrb.TimeSeriesView(name=name, contents=contents, axis_x=link, plot_legend=None if i == 0 else hidden)
             for i, (name, contents) in enumerate(groups)]
    return rrb.Blueprint(rrb.Vertical(*panes, row_shares=shares), collapse_panels=True)


def _style(style: str, name: str, colour: tuple[int, int, int]):
    """The rerun series archetype of a mark's (or a series') style."""
    if style == "points":
        return rr.SeriesPoints(names=name, colors=colour, markers="diamond", marker_sizes=6.0)
    if style == "dots":
        return rr.SeriesPoints(names=name, colors=colour)
    return rr.SeriesLines(names=name, colors=colour, **({"widths": 0.5} if style == "thin" else {}))


class _Recording:
    """The rerun recording itself: sinks, styling, rows, end-of-run marks."""

    def __init__(self, options: ViewerOptions, scenario, strategies: list[str]) -> None:
        self.scenario = scenario
        self.kind = kind_of(scenario)
        self.period_ns = round(scenario.control_period_s * 1e9)
        self.recording = rr.RecordingStream("hil-bench")
        self.recording.send_recording_name(scenario.name)
        views = views_of(self.kind, scenario)
        self.series = tuple(s for group in views.values() for s in group)
        self.marks = tuple(self.kind.marks(scenario))
        self._blueprint = blueprint(strategies, views, self.marks)
        sinks: list = []
        if options.rrd_path:
            options.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(options.rrd_path)))
        urls = [options.connect_url] if options.connect_url else []
        if options.serve_web_bind:
            urls.append(self._start_viewer(["--serve-web", "--bind", options.serve_web_bind,
                                            "--web-viewer-port", str(WEB_VIEWER_PORT)], SERVE_WEB_GRPC_PORT,
                                           f"web viewer on http://{options.serve_web_bind}:{WEB_VIEWER_PORT}"))
        if options.spawn:
            urls.append(self._start_viewer(["--bind", "127.0.0.1"], GRPC_PORT, "rerun viewer"))
        sinks += [rr.GrpcSink(url) for url in urls if url]
        self.recording.set_sinks(*sinks, default_blueprint=self._blueprint)
        for i, strategy in enumerate(strategies):
            self._log_styles(strategy, PALETTE[i % len(PALETTE)])

    def _start_viewer(self, arguments: list[str], port: int, what: str) -> str | None:
        """Start the ``rerun`` binary (a viewer window, or the web viewer) and return its gRPC URL, or None."""
        try:
            server = subprocess.Popen([rerun_binary(), *arguments, "--port", str(port)], stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError as err:
            warn(f"hil: warning: the {what} could not start ({err}); the run goes on without it")
            return None
        deadline = time.monotonic() + FLUSH_TIMEOUT_S
        while server.poll() is None and time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            except OSError:
                time.sleep(0.1)  # waiting for a server to listen
                continue
            warn(f"hil: {what} (pid {server.pid}; it keeps running after the run)")
            return f"rerun+http://127.0.0.1:{port}/proxy"
        warn(f"hil: warning: the {what} could not start (exit code {server.poll()}: no display, or port {port} "
             "taken?); the run goes on without it")
        return None

    def _log_styles(self, strategy: str, colour: tuple[int, int, int]) -> None:
        log = self.recording.log
        for series in self.series:
            style = "dots" if series.path.startswith("bus/") else "line"
            log(f"/{strategy}/{series.path}", _style(style, f"{strategy}: {series.label}", colour), static=True)
        for mark in self.marks:
            log(f"/{strategy}/{mark.path}", _style(mark.style, f"{strategy}: {mark.label}", colour), static=True)

    def send_rows(self, strategy: str, trace: Trace, start: int, end: int) -> None:
        """Rows [start, end) of every trace series, one ``send_columns`` each (with wall time in realtime).

        Rows the loop has already reused (a recorder more than the ring behind, seconds) are left out.
        """
        if trace.capacity < trace.ticks:  # a ring that is reused: keep a chunk clear of the next clearing
            start = max(start, trace.length - trace.capacity + 2 * Trace.SPILL_ROWS)
        if end <= start:
            return
        times = (np.arange(start, end, dtype=np.int64) * self.period_ns).astype("timedelta64[ns]")
        lateness = trace.rows("tick_lateness_s", start, end)
        wall = times + _ns(lateness) if np.isfinite(lateness).all() else None
        for series in self.series:
            values = np.array(trace.rows(series.column, start, end))  # a copy: the loop may reuse the rows
            keep = np.isfinite(values)
            if keep.any():
                indexes = [rr.TimeColumn(SCENARIO_TIMELINE, duration=times[keep])]
                if wall is not None:
                    indexes.append(rr.TimeColumn(WALL_TIMELINE, duration=wall[keep]))
                self.recording.send_columns(f"/{strategy}/{series.path}", indexes=indexes,
                                            columns=rr.Scalars.columns(scalars=values[keep]))

    def log_run_end(self, strategy: str, trace: Trace, metrics: dict) -> None:
        """The kind's marks, once a run has ended (its limits, its scores' instants)."""
        length = trace.length
        if length == 0:
            return
        t_end_s = (length - 1) * self.scenario.control_period_s
        for path, (t_s, values) in self.kind.mark_values(self.scenario, metrics, t_end_s).items():
            self._send(f"/{strategy}/{path}", t_s, values)

    def _send(self, path: str, t_s: np.ndarray, values: np.ndarray) -> None:
        self.recording.send_columns(path, indexes=[rr.TimeColumn(SCENARIO_TIMELINE, duration=_ns(t_s))],
                                    columns=rr.Scalars.columns(scalars=values))

    def close(self) -> None:
        try:
            self.recording.flush(timeout_sec=FLUSH_TIMEOUT_S)
        finally:
            self.recording.disconnect()  # writes the .rrd's footer


def record(commands: multiprocessing.Queue, ready, options: ViewerOptions, scenario,
           strategies: list[str]) -> None:
    """The recorder process: follow the shared traces it is told about until "close" (or its parent dies)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        recording = _Recording(options, scenario, strategies)
    finally:
        ready.set()
    parent = multiprocessing.parent_process()
    streams: dict[str, list] = {}  # strategy: [trace, lag_rows, rows sent]
    try:
        while parent is None or parent.is_alive():
            try:
                command = commands.get(timeout=FLUSH_S)
            except queue.Empty:
                command = None
            if command is not None and command[0] == "close":
                break
            if command is not None and command[0] == "stream":
                _, strategy, name, ticks, capacity, columns, lag_rows = command
                streams[strategy] = [Trace.attach(name, ticks, capacity, columns), lag_rows, 0]
            for strategy, state in streams.items():
                trace, lag_rows, sent = state
                end = trace.length - lag_rows
                if end > sent:
                    recording.send_rows(strategy, trace, sent, end)
                    state[2] = end
            if command is not None and command[0] == "end":
                _, strategy, metrics = command
                if strategy in streams:
                    trace, _, sent = streams.pop(strategy)
                    recording.send_rows(strategy, trace, sent, trace.length)
                    recording.log_run_end(strategy, trace, metrics)
                    trace.release()
    finally:
        for trace, _, _ in streams.values():
            trace.release()
        recording.close()
