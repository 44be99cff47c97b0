"""The rerun recording, in the recorder process (``harness.viewer`` starts it).

Everything that imports rerun lives here, so the loop's own process never
loads it. The recorder follows the shared traces it is told about, sends each
final row with one ``rr.send_columns`` per series every ``FLUSH_S``, and logs
what a run knows at its end (torque limit, score markers, settling band; the
output limits of a phase-current controller).
"""

from __future__ import annotations

import math
import multiprocessing
import queue
import signal
import socket
import subprocess
import time
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from harness.recorder import Trace
from harness.scenario import Scenario
from harness.viewer import (FLUSH_S, GRPC_PORT, SERVE_WEB_GRPC_PORT, WEB_VIEWER_PORT, ViewerOptions, rerun_binary,
                            warn)

SCENARIO_TIMELINE = "scenario_time"
WALL_TIMELINE = "wall_time"
FLUSH_TIMEOUT_S = 5.0   # a viewer that never answers must not hold the run's end
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127))  # one colour per strategy, the same in every view


@dataclass(frozen=True)
class Series:
    """One logged signal: its entity path under the strategy, the trace column, its label and unit.

    ``in_compare``: it gets a view of its own, every strategy overlaid, when several strategies run
    (the phase-current loop compares phase a; b and c are in each single run's views).
    """

    path: str
    column: str
    label: str
    unit: str
    in_compare: bool = True


#: What is logged from the speed loop's trace, grouped as the default blueprint stacks them.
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
    "bus (s)": (
        Series("bus/latency", "loop_latency_s", "loop latency", "s"),
        Series("bus/tick_lateness", "tick_lateness_s", "tick lateness", "s"),
    ),
}
BUS_SERIES = VIEWS["bus (s)"]


def _per_phase(path: str, column: str, label: str, unit: str) -> tuple[Series, ...]:
    """``path/a`` etc. from ``column`` with its phase letter at ``{}``."""
    return tuple(Series(f"{path}/{p}", column.format(p), f"{label} {p}", unit, in_compare=p == "a") for p in "abc")


#: The phase-current loop's views (Ghoshal & John): y is the controller's output before saturation.
PHASE_VIEWS: dict[str, tuple[Series, ...]] = {
    "controller output y (V)": _per_phase("controller/output", "y{}_v", "y", "V"),
    "error e (V)": _per_phase("controller/error", "e{}_v", "e", "V"),
    "phase voltage (V)": (*_per_phase("controller/voltage_command", "v{}_command_v", "command", "V"),
                          *_per_phase("plant/voltage_applied", "v{}_applied_v", "applied", "V")),
    "phase current (A)": (*_per_phase("reference/current", "i{}_ref_a", "reference", "A"),
                          *_per_phase("plant/current", "i{}_a", "current", "A")),
    "saturated": (*_per_phase("controller/saturated", "saturated_{}", "saturated", ""),
                  *_per_phase("plant/voltage_limited", "voltage_limited_{}", "bus limit", "")),
    "bus (s)": BUS_SERIES,
}
TRACE_SERIES: tuple[Series, ...] = tuple(s for group in VIEWS.values() for s in group)
PHASE_SERIES: tuple[Series, ...] = tuple(s for group in PHASE_VIEWS.values() for s in group)


def views_for(kind: str) -> dict[str, tuple[Series, ...]]:
    """The views of a scenario kind; open loop has no plant, and its stimulus is the error view."""
    if kind == "speed_loop":
        return VIEWS
    if kind == "phase_current":
        return PHASE_VIEWS
    kept = {name: tuple(s for s in group if not s.path.startswith(("plant/", "reference/")))
            for name, group in PHASE_VIEWS.items()}
    return {name: group for name, group in kept.items() if group}


#: Logged once a run ends: the torque limit and the scores (speed loop), the output limits (phase current).
TORQUE_LIMIT = "plant/torque_limit"
OUTPUT_LIMITS = ("controller/output_limit/upper", "controller/output_limit/lower")
SCORE_MARKERS = ("scores/rise", "scores/peak", "scores/settling")
SETTLING_BAND = ("scores/settling_band/upper", "scores/settling_band/lower")


def _ns(seconds: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(seconds) * 1e9).astype("int64").astype("timedelta64[ns]")


#: Row shares of the compare blueprint's views (the rest get 1): the step response (or the controller's
#: output) first and largest.
COMPARE_SHARES = {"plant/speed": 5, "controller/torque_command": 2, "controller/integrator": 2,
                  "controller/output/a": 5, "controller/voltage_command/a": 2, "plant/current/a": 2}


def blueprint(strategies: list[str], kind: str = "speed_loop") -> rrb.Blueprint:
    """One strategy: the kind's views stacked. Several: one view per signal, every strategy overlaid.

    Time axes are linked; only the first view carries a legend (the series are
    named after their strategy, which hovering shows everywhere).
    """
    link = rrb.archetypes.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    hidden = rrb.archetypes.PlotLegend(visible=False)
    views = views_for(kind)
    if len(strategies) == 1:
        (strategy,) = strategies
        extra = {"speed (rad/s)": [f"/{strategy}/{p}" for p in (*SCORE_MARKERS, *SETTLING_BAND)],
                 "torque (N.m)": [f"/{strategy}/{TORQUE_LIMIT}"],
                 "controller output y (V)": [f"/{strategy}/{p}" for p in OUTPUT_LIMITS]}
        groups = [(name, [f"/{strategy}/{s.path}" for s in series] + extra.get(name, []))
                  for name, series in views.items()]
        shares = [3] + [1] * (len(groups) - 1)
    else:
        compared = [s for group in views.values() for s in group if s.in_compare]
        ordered = sorted(compared, key=lambda s: -COMPARE_SHARES.get(s.path, 1))
        groups = [(f"{s.label} ({s.unit})" if s.unit else s.label,
                   [f"/{strategy}/{s.path}" for strategy in strategies]) for s in ordered]
        shares = [COMPARE_SHARES.get(s.path, 1) for s in ordered]
    views = [rrb.TimeSeriesView(name=name, contents=contents, axis_x=link, plot_legend=None if i == 0 else hidden)
             for i, (name, contents) in enumerate(groups)]
    return rrb.Blueprint(rrb.Vertical(*views, row_shares=shares), collapse_panels=True)


class _Recording:
    """The rerun recording itself: sinks, styling, rows, end-of-run items."""

    def __init__(self, options: ViewerOptions, scenario: Scenario, strategies: list[str]) -> None:
        self.scenario = scenario
        self.period_ns = round(scenario.control_period_s * 1e9)
        self.recording = rr.RecordingStream("hil-bench")
        self.recording.send_recording_name(scenario.name)
        self.series = tuple(s for group in views_for(scenario.kind).values() for s in group)
        self._blueprint = blueprint(strategies, scenario.kind)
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
            style = rr.SeriesPoints if series.path.startswith("bus/") else rr.SeriesLines
            log(f"/{strategy}/{series.path}", style(names=f"{strategy}: {series.label}", colors=colour), static=True)
        if self.scenario.kind != "speed_loop":
            for path in OUTPUT_LIMITS:
                log(f"/{strategy}/{path}", rr.SeriesLines(names=f"{strategy}: output limit", colors=colour,
                                                          widths=0.5), static=True)
            return
        log(f"/{strategy}/{TORQUE_LIMIT}", rr.SeriesLines(names=f"{strategy}: torque limit", colors=colour),
            static=True)
        for path in SCORE_MARKERS:
            log(f"/{strategy}/{path}", rr.SeriesPoints(names=f"{strategy}: {path.split('/')[-1]}", colors=colour,
                                                       markers="diamond", marker_sizes=6.0), static=True)
        for path in SETTLING_BAND:
            log(f"/{strategy}/{path}", rr.SeriesLines(names=f"{strategy}: settling band", colors=colour,
                                                      widths=0.5), static=True)

    def send_rows(self, strategy: str, trace: Trace, start: int, end: int) -> None:
        """Rows [start, end) of every trace series, one ``send_columns`` each (with wall time in realtime)."""
        if end <= start:
            return
        times = (np.arange(start, end, dtype=np.int64) * self.period_ns).astype("timedelta64[ns]")
        lateness = trace.columns["tick_lateness_s"][start:end]
        wall = times + _ns(lateness) if np.isfinite(lateness).all() else None
        for series in self.series:
            values = trace.columns[series.column][start:end]
            keep = np.isfinite(values)
            if keep.any():
                indexes = [rr.TimeColumn(SCENARIO_TIMELINE, duration=times[keep])]
                if wall is not None:
                    indexes.append(rr.TimeColumn(WALL_TIMELINE, duration=wall[keep]))
                self.recording.send_columns(f"/{strategy}/{series.path}", indexes=indexes,
                                            columns=rr.Scalars.columns(scalars=values[keep]))

    def log_run_end(self, strategy: str, trace: Trace, metrics: dict) -> None:
        """What is known once a run ends: the torque limit it ran against, the score markers, the settling band."""
        length = trace.length
        if length == 0:
            return
        sc = self.scenario
        t_end_s = (length - 1) * sc.control_period_s
        if sc.kind != "speed_loop":
            limit_v = sc.controller.gains.output_limit_v
            for path, value in zip(OUTPUT_LIMITS, (limit_v, -limit_v)):
                self._send(f"/{strategy}/{path}", np.array([0.0, t_end_s]), np.full(2, value))
            return
        self._send(f"/{strategy}/{TORQUE_LIMIT}", np.array([0.0, t_end_s]), np.full(2, sc.controller.torque_limit_nm))
        final = metrics.get("final_value", math.nan)
        markers = {"scores/rise": ("rise_time_s", sc.step_start_rad_s + sc.scoring.rise_time_limits[1]
                                   * (final - sc.step_start_rad_s)),
                   "scores/peak": ("peak_time_s", metrics.get("peak_value", math.nan)),
                   "scores/settling": ("settling_time_s", final)}
        for path, (key, value) in markers.items():
            instant = metrics.get(key, math.nan)
            if path == "scores/rise" and sc.scoring.rise_time_limits[0] > 0:
                continue  # rise_time_s starts at the lower crossing, whose instant the scores do not give
            if math.isfinite(instant) and math.isfinite(value):
                self._send(f"/{strategy}/{path}", np.array([sc.step_time_s + instant]), np.array([value]))
        if math.isfinite(final):
            basis = abs(final if sc.scoring.settling_band_basis == "final_value" else final - sc.step_start_rad_s)
            band = sc.scoring.settling_band * basis
            window = np.array([sc.step_time_s, t_end_s])
            self._send(f"/{strategy}/{SETTLING_BAND[0]}", window, np.full(2, final + band))
            self._send(f"/{strategy}/{SETTLING_BAND[1]}", window, np.full(2, final - band))

    def _send(self, path: str, t_s: np.ndarray, values: np.ndarray) -> None:
        self.recording.send_columns(path, indexes=[rr.TimeColumn(SCENARIO_TIMELINE, duration=_ns(t_s))],
                                    columns=rr.Scalars.columns(scalars=values))

    def close(self) -> None:
        try:
            self.recording.flush(timeout_sec=FLUSH_TIMEOUT_S)
        finally:
            self.recording.disconnect()  # writes the .rrd's footer


def record(commands: multiprocessing.Queue, ready, options: ViewerOptions, scenario: Scenario,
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
                _, strategy, name, ticks, columns, lag_rows = command
                streams[strategy] = [Trace.attach(name, ticks, columns), lag_rows, 0]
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
