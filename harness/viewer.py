"""Live traces in rerun: what a run logs, where it goes, and how it is laid out.

Every strategy's run is logged under ``/<strategy>/...``, with entity paths
that read like the block diagram (``/conditioned/plant/speed``,
``/conditioned/controller/integrator``, ``/conditioned/bus/latency``). Time is
the ``scenario_time`` timeline in int64 nanoseconds (tick k at k times the
control period, exactly); realtime runs add a ``wall_time`` timeline (when each
tick really ran, since the first deadline).

Logging is kept off the control path, and out of the loop's process: the
trace the loop fills anyway lives in shared memory, and a recorder *process*
(spawned, so with a GIL of its own) sends the rows that are final with one
``rr.send_columns`` per series every ``FLUSH_S`` (a few tens of ms), and the
rest when the run ends. A streamer thread in the loop's process was tried
first: its ~2 ms of GIL per flush made a 1 kHz realtime loop miss 500-1300
deadlines in 5 s (benchmarks/streaming_cost.py). Realtime rows also carry
a ``wall_time`` (tick time plus the tick's measured lateness).

Sinks: an .rrd file (``--rrd``, ``DIR/trace.rrd`` by default), a spawned
viewer (``--view``), an already running viewer (``--connect URL``), and a web
viewer served by the ``rerun`` binary on loopback (``--serve-web [ADDRESS]``).
A viewer that cannot start (no display, no binary) is one warning; the run and
its .rrd go on.
"""

from __future__ import annotations

import math
import multiprocessing
import queue
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from harness.recorder import Trace
from harness.scenario import Scenario

SCENARIO_TIMELINE = "scenario_time"
WALL_TIMELINE = "wall_time"
FLUSH_S = 0.05
WEB_VIEWER_PORT = 9090
GRPC_PORT = 9876


@dataclass(frozen=True)
class Series:
    """One logged signal: its entity path under the strategy, the trace column, its label and unit."""

    path: str
    column: str
    label: str
    unit: str


#: What is logged from the trace, grouped as the default blueprint stacks them.
VIEWS: dict[str, tuple[Series, ...]] = {
    "speed (rad/s)": (
        Series("reference/speed", "speed_ref_rad_s", "reference", "rad/s"),
        Series("plant/speed", "speed_rad_s", "speed", "rad/s"),
    ),
    "torque (N.m)": (
        Series("controller/torque_command", "torque_command_nm", "command", "N.m"),
        Series("plant/torque_applied", "torque_applied_nm", "applied", "N.m"),
        Series("plant/torque", "torque_nm", "electrical", "N.m"),
        Series("plant/load_torque", "load_torque_nm", "load", "N.m"),
    ),
    "currents (A)": (
        Series("plant/iq_ref", "iq_ref_a", "iq reference", "A"),
        Series("plant/iq", "iq_a", "iq", "A"),
        Series("plant/id", "id_a", "id", "A"),
    ),
    "voltages (V)": (
        Series("plant/vd", "vd_v", "vd", "V"),
        Series("plant/vq", "vq_v", "vq", "V"),
        Series("plant/voltage_limit", "voltage_limit_v", "limit", "V"),
    ),
    "speed PI (N.m)": (
        Series("controller/integrator", "integrator_nm", "integrator", "N.m"),
        Series("controller/unsaturated_output", "unsaturated_output_nm", "unsaturated output", "N.m"),
    ),
    "saturated": (Series("controller/saturated", "saturated", "saturated", ""),),
}
TRACE_SERIES: tuple[Series, ...] = tuple(s for group in VIEWS.values() for s in group)
#: Logged once a run ends: its limits, its bus timing and its scores.
TORQUE_LIMIT = "plant/torque_limit"
TIMING_SERIES = (("bus/latency", "loop latency (s)"), ("bus/tick_lateness", "tick lateness (s)"))
SCORE_MARKERS = ("scores/rise", "scores/peak", "scores/settling")
SETTLING_BAND = ("scores/settling_band/upper", "scores/settling_band/lower")


@dataclass(frozen=True)
class ViewerOptions:
    rrd_path: Path | None = None
    spawn: bool = False
    connect_url: str | None = None
    serve_web_bind: str | None = None

    @property
    def enabled(self) -> bool:
        return bool(self.rrd_path or self.spawn or self.connect_url or self.serve_web_bind)


def rerun_binary() -> str:
    """The viewer binary itself (not the ``rerun`` console script, whose pid is not the server's)."""
    try:
        import rerun_cli
    except ImportError:
        return shutil.which("rerun") or "rerun"
    return str(Path(rerun_cli.__file__).parent / "rerun")


def _ns(seconds: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(seconds) * 1e9).astype("int64").astype("timedelta64[ns]")


#: Row shares of the compare blueprint's views (the rest get 1): the step response first and largest.
COMPARE_SHARES = {"plant/speed": 5, "controller/torque_command": 2, "controller/integrator": 2}


def blueprint(strategies: list[str]) -> rrb.Blueprint:
    """One strategy: the VIEWS stacked. Several: one view per signal, every strategy overlaid.

    Time axes are linked; only the first view carries a legend (the series are
    named after their strategy, which hovering shows everywhere).
    """
    link = rrb.archetypes.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    hidden = rrb.archetypes.PlotLegend(visible=False)
    if len(strategies) == 1:
        (strategy,) = strategies
        extra = {"speed (rad/s)": [f"/{strategy}/{p}" for p in (*SCORE_MARKERS, *SETTLING_BAND)],
                 "torque (N.m)": [f"/{strategy}/{TORQUE_LIMIT}"]}
        groups = [(name, [f"/{strategy}/{s.path}" for s in series] + extra.get(name, []))
                  for name, series in VIEWS.items()]
        groups.append(("bus (s)", [f"/{strategy}/{p}" for p, _ in TIMING_SERIES]))
        shares = [3] + [1] * (len(groups) - 1)
    else:
        ordered = sorted(TRACE_SERIES, key=lambda s: -COMPARE_SHARES.get(s.path, 1))
        groups = [(f"{s.label} ({s.unit})" if s.unit else s.label,
                   [f"/{strategy}/{s.path}" for strategy in strategies]) for s in ordered]
        shares = [COMPARE_SHARES.get(s.path, 1) for s in ordered]
    views = [rrb.TimeSeriesView(name=name, contents=contents, axis_x=link, plot_legend=None if i == 0 else hidden)
             for i, (name, contents) in enumerate(groups)]
    return rrb.Blueprint(rrb.Vertical(*views, row_shares=shares), collapse_panels=True)


class _Recording:
    """The rerun recording itself, in the recorder process: sinks, styling, rows, end-of-run items."""

    def __init__(self, options: ViewerOptions, scenario: Scenario, strategies: list[str]) -> None:
        self.scenario = scenario
        self.period_ns = round(scenario.control_period_s * 1e9)
        self.recording = rr.RecordingStream("hil-bench")
        self.recording.send_recording_name(scenario.name)
        self._blueprint = blueprint(strategies)
        sinks: list = []
        if options.rrd_path:
            options.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(options.rrd_path)))
        url = options.connect_url
        if options.serve_web_bind:
            url = self._serve_web(options.serve_web_bind) or url
        if options.spawn:
            try:
                rr.spawn(connect=False, port=GRPC_PORT, recording=self.recording)
                url = url or f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
            except (OSError, RuntimeError) as err:
                _warn(f"hil: warning: the rerun viewer could not start ({err}); the run goes on without it")
        if url:
            sinks.append(rr.GrpcSink(url))
        self.recording.set_sinks(*sinks, default_blueprint=self._blueprint)
        self.recording.send_blueprint(self._blueprint)
        for strategy in strategies:
            self._log_styles(strategy)

    def _serve_web(self, bind: str) -> str | None:
        """Start the ``rerun`` binary's web viewer on ``bind`` (loopback by default); its gRPC URL."""
        command = [rerun_binary(), "--serve-web", "--bind", bind, "--port", str(GRPC_PORT),
                   "--web-viewer-port", str(WEB_VIEWER_PORT)]
        try:
            server = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError as err:
            _warn(f"hil: warning: cannot start the rerun web viewer ({err}); the run goes on without it")
            return None
        _warn(f"hil: web viewer on http://{bind}:{WEB_VIEWER_PORT}; it keeps serving after the run: "
              f"kill {server.pid}")
        return f"rerun+http://{bind}:{GRPC_PORT}/proxy"

    def _log_styles(self, strategy: str) -> None:
        log = self.recording.log
        for series in TRACE_SERIES:
            log(f"/{strategy}/{series.path}", rr.SeriesLines(names=f"{strategy}: {series.label}"), static=True)
        log(f"/{strategy}/{TORQUE_LIMIT}", rr.SeriesLines(names=f"{strategy}: torque limit"), static=True)
        for path, label in TIMING_SERIES:
            log(f"/{strategy}/{path}", rr.SeriesPoints(names=f"{strategy}: {label}", marker_sizes=1.0), static=True)
        for path in SCORE_MARKERS:
            log(f"/{strategy}/{path}", rr.SeriesPoints(names=f"{strategy}: {path.split('/')[-1]}",
                                                       markers="diamond", marker_sizes=6.0), static=True)
        for path in SETTLING_BAND:
            log(f"/{strategy}/{path}", rr.SeriesLines(names=f"{strategy}: settling band", widths=0.5), static=True)

    def send_rows(self, strategy: str, trace: Trace, start: int, end: int) -> None:
        """Rows [start, end) of every trace series, one ``send_columns`` each (with wall time in realtime)."""
        if end <= start:
            return
        times = (np.arange(start, end, dtype=np.int64) * self.period_ns).astype("timedelta64[ns]")
        lateness = trace.columns["tick_lateness_s"][start:end]
        wall = times + _ns(lateness) if np.isfinite(lateness).all() else None
        for series in TRACE_SERIES:
            values = trace.columns[series.column][start:end]
            keep = np.isfinite(values)
            if keep.any():
                indexes = [rr.TimeColumn(SCENARIO_TIMELINE, duration=times[keep])]
                if wall is not None:
                    indexes.append(rr.TimeColumn(WALL_TIMELINE, duration=wall[keep]))
                self.recording.send_columns(f"/{strategy}/{series.path}", indexes=indexes,
                                            columns=rr.Scalars.columns(scalars=values[keep]))

    def log_run_end(self, strategy: str, trace: Trace, metrics: dict, lateness_s: np.ndarray | None,
                    latency_s: np.ndarray | None) -> None:
        """What is known once a run ends: the torque limit, the bus timing, the scores."""
        length = trace.length
        if length == 0:
            return
        sc = self.scenario
        t_s = np.arange(length) * sc.control_period_s
        self._send(f"/{strategy}/{TORQUE_LIMIT}", t_s[[0, -1]], np.full(2, sc.controller.torque_limit_nm))
        wall = None if lateness_s is None else t_s + np.nan_to_num(lateness_s[:length])
        for (path, _), values in zip(TIMING_SERIES, (latency_s, lateness_s)):
            if values is not None:
                self._send(f"/{strategy}/{path}", t_s, values[:length], wall)
        final = metrics.get("final_value", math.nan)
        markers = {"scores/rise": ("rise_time_s", sc.step_start_rad_s + sc.scoring.rise_time_limits[1]
                                   * (final - sc.step_start_rad_s)),
                   "scores/peak": ("peak_time_s", metrics.get("peak_value", math.nan)),
                   "scores/settling": ("settling_time_s", final)}
        for path, (key, value) in markers.items():
            instant = metrics.get(key, math.nan)
            if math.isfinite(instant) and math.isfinite(value):
                self._send(f"/{strategy}/{path}", np.array([sc.step_time_s + instant]), np.array([value]))
        if math.isfinite(final):
            basis = abs(final if sc.scoring.settling_band_basis == "final_value" else final - sc.step_start_rad_s)
            band = sc.scoring.settling_band * basis
            window = np.array([sc.step_time_s, t_s[-1]])
            self._send(f"/{strategy}/{SETTLING_BAND[0]}", window, np.full(2, final + band))
            self._send(f"/{strategy}/{SETTLING_BAND[1]}", window, np.full(2, final - band))

    def _send(self, path: str, t_s: np.ndarray, values: np.ndarray, wall_s: np.ndarray | None = None) -> None:
        keep = np.isfinite(values)
        if not keep.any():
            return
        indexes = [rr.TimeColumn(SCENARIO_TIMELINE, duration=_ns(t_s[keep]))]
        if wall_s is not None:
            indexes.append(rr.TimeColumn(WALL_TIMELINE, duration=_ns(wall_s[keep])))
        self.recording.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values[keep]))

    def close(self) -> None:
        self.recording.flush()
        self.recording.disconnect()  # writes the .rrd's footer


def _warn(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _record(commands: multiprocessing.Queue, options: ViewerOptions, scenario_path: str,
            strategies: list[str]) -> None:
    """The recorder process: follow the shared traces it is told about until "close"."""
    from harness.scenario import load_scenario

    recording = _Recording(options, load_scenario(scenario_path), strategies)
    streams: dict[str, list] = {}  # strategy: [trace, lag_rows, rows sent]
    try:
        while True:
            try:
                command = commands.get(timeout=FLUSH_S)
            except queue.Empty:
                command = None
            if command is not None and command[0] == "close":
                break
            if command is not None and command[0] == "stream":
                _, strategy, name, ticks, lag_rows = command
                streams[strategy] = [Trace.attach(name, ticks), lag_rows, 0]
            for strategy, state in streams.items():
                trace, lag_rows, sent = state
                end = trace.length - lag_rows
                if end > sent:
                    recording.send_rows(strategy, trace, sent, end)
                    state[2] = end
            if command is not None and command[0] == "end":
                _, strategy, metrics, lateness_s, latency_s = command
                if strategy in streams:
                    trace, _, sent = streams.pop(strategy)
                    recording.send_rows(strategy, trace, sent, trace.length)
                    recording.log_run_end(strategy, trace, metrics, lateness_s, latency_s)
                    trace.release()
    finally:
        for trace, _, _ in streams.values():
            trace.release()
        recording.close()


class RerunLog:
    """The loop's side of the recording: a recorder process, told what to follow.

    ``follow`` hands it a run's shared trace; ``log_run_end`` its scores and
    timing; ``close`` waits for it to write everything, then frees the shared
    memory.
    """

    CLOSE_TIMEOUT_S = 60.0        # to write out what is left of a long compare
    INTERRUPTED_TIMEOUT_S = 5.0   # after Ctrl-C: the user wants out

    def __init__(self, options: ViewerOptions, scenario: Scenario, strategies: list[str], warn=_warn) -> None:
        context = multiprocessing.get_context("spawn")
        self._commands = context.Queue()
        self._process = context.Process(target=_record, args=(self._commands, options, str(scenario.path),
                                                              strategies), name="hil-rerun", daemon=True)
        self._process.start()
        self._traces: list[Trace] = []
        self.warn = warn

    def new_trace(self, ticks: int) -> Trace:
        """A trace in shared memory that the recorder can follow; freed by :meth:`close`, whatever happens."""
        trace = Trace(ticks, shared=True)
        self._traces.append(trace)
        return trace

    def follow(self, strategy: str, trace: Trace, lag_rows: int) -> None:
        """Follow ``trace`` (from :meth:`new_trace`) live; rows older than ``lag_rows`` are final.

        In lockstep a row is final one tick later (the period's telemetry and
        command come before the next feedback); in realtime a late command
        can still fill its row, so the lag covers the 8-bit counter's reach.
        """
        self._commands.put(("stream", strategy, trace.shm.name, trace.ticks, lag_rows))

    def log_run_end(self, strategy: str, trace: Trace, metrics: dict, lateness_s: np.ndarray | None,
                    latency_s: np.ndarray | None) -> None:
        self._commands.put(("end", strategy, metrics,
                            None if lateness_s is None else lateness_s[: trace.length].copy(),
                            None if latency_s is None else latency_s[: trace.length].copy()))

    def close(self, interrupted: bool = False) -> None:
        self._commands.put(("close",))
        self._process.join(self.INTERRUPTED_TIMEOUT_S if interrupted else self.CLOSE_TIMEOUT_S)
        if self._process.is_alive():
            self.warn("hil: warning: the rerun recorder did not finish; stopping it")
            self._commands.cancel_join_thread()  # what it did not read must not hold our exit
            self._process.terminate()
            self._process.join()
        self._commands.close()
        for trace in self._traces:
            trace.release(unlink=True)
