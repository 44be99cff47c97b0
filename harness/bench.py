"""One scenario, one or more strategies: bus, controller, plant, recorder, report.

Whatever happens to a run (a timeout, a dead controller, a bus error, Ctrl-C,
SIGTERM, SIGHUP, a bug), its frame log is closed, its trace is written and the
report marks it incomplete; the strategies already run keep their results. A
stop signal that comes while a run is written up waits until it is
(``docs/design.md``, "Stops").
"""

from __future__ import annotations

import logging
import shutil
import signal
import time
import traceback
from collections.abc import Mapping
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from harness import criteria, resources
from harness.affinity import pinned, plan_cpus
from harness.ecu.clock import EcuLockstepClock, FreeRunningClock
from harness.ecu.link import ECU_COLUMNS, EcuLink
from harness.ecu.mapping import EcuMapping
from harness.errors import HilError, InputError, RunInterrupted
from harness.faults.layer import FaultLayer
from harness.faults.record import FaultRecord
from harness.kinds import kind_of
from harness.launch import managed_controller, resolve_mode
from harness.lifeline import start_resource_tracker, stop_signals_held
from harness.loop.lockstep import LockstepClock
from harness.loop.realtime import RealtimeClock
from harness.loop.side import LoopSide
from harness.record.frame_log import FrameLogWriter, UncountedFrameLog
from harness.record.timing import not_held
from harness.record.trace import SpilledColumn, Trace
from harness.report import PAGE_NAME, UNFINISHED, StrategyRun, build_report, write_reports
from harness.report_page import write_page
from harness.view.live import RerunLog
from harness.view.options import ViewerOptions
from harness.wire.bus import BusOptions, FrameId, echoes_own, open_bus
from harness.wire.codec import Codec

MODES = ("lockstep", "realtime")
EXTERNAL = "external"  # the result label of a controller the bench did not start
log = logging.getLogger(__name__)


def default_strategies(scenario) -> list[str]:
    """What ``hil compare`` runs: the kind says."""
    return kind_of(scenario).default_strategies(scenario)


def check_strategies(scenario, strategies: list[str], laws: Mapping[str, Any] = MappingProxyType({})) -> None:
    """HilError (one line) if a strategy does not belong to the scenario's kind (``laws``: the labels of your
    own controllers, :mod:`harness.controllers.interface`, each allowed; a label may not be a strategy's)."""
    allowed = kind_of(scenario).strategies
    for label in laws:
        if label in allowed or label == EXTERNAL:
            raise InputError(f"a controller of yours may not be labelled {label!r}, a reference strategy's name")
    if len(set(strategies)) != len(strategies):
        raise InputError(f"a strategy or controller given twice: {', '.join(strategies)}")
    for strategy in strategies:
        if strategy not in allowed and strategy != EXTERNAL and strategy not in laws:
            raise InputError(f"strategy {strategy!r} is not for {scenario.kind} scenarios; allowed: {', '.join(allowed)}")


def _clock(mode: str, side: LoopSide, busy_poll: bool) -> LockstepClock | RealtimeClock:
    return RealtimeClock(side, busy_poll) if mode == "realtime" else LockstepClock(side)


def run_strategy(scenario, strategy: str, out_dir: Path, options: BusOptions, controller_mode: str,
                 codec: Codec, frame_writer: FrameLogWriter | None, mode: str = "lockstep", progress=log.info,
                 rerun_log: RerunLog | None = None, ecu: EcuMapping | None = None,
                 law: Any = None, watch=None) -> tuple[StrategyRun, str | None]:
    """Run one strategy (its frame log through ``frame_writer``); returns its result and, if a stop (Ctrl-C,
    SIGTERM, SIGHUP) came during the run or as it was written up, why the bench must stop.

    ``ecu``: the controller speaks its own protocol through this mapping (:mod:`harness.ecu`), on the
    free-running clock. ``law``: your own controller (:mod:`harness.controllers.interface`), labelled
    ``strategy``, run by the bench's node. ``watch(label, ticks_done, ticks)``: a context manager the clock
    runs in, that may follow its progress (:func:`harness.view.progress.progress_bar`). ``frame_writer`` None:
    the run's frames and trace are not written, only scored (a sweep's point, :mod:`harness.sweep`)."""
    keep_files = frame_writer is not None
    files = {"trace": f"trace_{strategy}.csv", "frames": f"frames_{strategy}.blf"} if keep_files else {}
    controller_log = out_dir / f"controller_{strategy}.log"
    kind = kind_of(scenario)
    ticks = scenario.periods + 1
    spill_dir = out_dir / f".trace_{strategy}"  # a run longer than the trace's ring spills there, then it goes
    columns = kind.columns + (ECU_COLUMNS if ecu is not None else ())
    trace = (rerun_log.new_trace(ticks, columns, spill_dir) if rerun_log
             else Trace(ticks, columns, spill_dir=spill_dir))
    error: str | None = None
    stopped: str | None = None
    side: LoopSide | None = None
    clock: LockstepClock | RealtimeClock | FreeRunningClock | EcuLockstepClock | None = None
    link: EcuLink | None = None
    controller = None  # its manager: the controller's own account, once it has stopped
    cpus = plan_cpus() if mode == "realtime" else None
    busy_poll = cpus is not None and controller_mode != "thread"
    kept: list[int] = []  # stop signals held back while the run was written up
    frame_log = frame_writer.open(out_dir / files["frames"]) if keep_files else UncountedFrameLog()
    record: FaultRecord | None = None
    if scenario.faults:
        files["faults"] = f"faults_{strategy}.csv"
        record = FaultRecord.for_scenario(scenario, out_dir / files["faults"])
    try:
        if ecu is not None:
            own = [FrameId(ecu.frame_id(name), ecu.codec.frame(name).is_extended_id) for name in ecu.bench_sends()]
        else:
            own = [codec.frame(name) for name in kind.frames.plant_sends()]
        bus = open_bus(options, own=own)
        try:
            with managed_controller(controller_mode, scenario, strategy, options, codec, controller_log,
                                    cpus.controller if cpus else None, law) as controller:
                layer = None
                hooks = {}
                if record is not None and any(spec.family != "plant" for spec in scenario.faults):
                    layer = FaultLayer(bus, scenario.faults, codec, kind.frames, scenario.control_period_s, record,
                                       echoes_own=echoes_own(bus), pump=controller.pump)
                    hooks["exchange_lost"] = layer.lost
                side = kind.make_side(scenario, layer or bus, codec, frame_log, trace,
                                      liveness=controller.check, pump=controller.pump, fault_record=record,
                                      on_start=lambda: progress(f"{scenario.name} / {strategy}: running"), **hooks)
                if layer is not None:
                    layer.follow(lambda: -1 if side.run_over else side.tick)
                if ecu is not None:
                    link = EcuLink(ecu, kind.ecu_roles, side)
                    clock = (FreeRunningClock(side, link, busy_poll) if mode == "realtime"
                             else EcuLockstepClock(side, link))
                else:
                    clock = _clock(mode, side, busy_poll)
                if rerun_log is not None:
                    rerun_log.follow(strategy, trace, clock.settled_ticks)
                try:
                    watching = (watch(f"{scenario.name} / {strategy}", lambda: trace.length, ticks)
                                if watch is not None else nullcontext())
                    with pinned(cpus.plant if cpus else None), watching:
                        clock.run()
                except KeyboardInterrupt:
                    # The loop sends no STOP after a signal (a virtual bus's lock may be held); a controller
                    # process, or an ECU, is on another bus, with no lock to hold: it gets STOP (or the disable
                    # frames) and leaves on it.
                    if options.interface != "virtual":
                        if link is not None:
                            link.disable()
                        elif controller_mode == "process":
                            side.stop()
                    raise
        finally:
            bus.shutdown()
    except HilError as err:
        error = str(err)
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM or SIGHUP (hil turns them into this)
        error = stopped = _interruption(err)
    except Exception as err:  # a bug or an unexpected library error: keep the data, say what it was
        error = f"unexpected {type(err).__name__}: {err}"
        (out_dir / f"error_{strategy}.txt").write_text(traceback.format_exc())
        files["error"] = f"error_{strategy}.txt"
    # Every error is caught above. From here on a stop (a signal: the first, or one after it) waits: the
    # run's files and its result are written first (harness.lifeline); it then ends the compare as Ctrl-C does.
    with stop_signals_held(kept):
        try:
            try:
                if side is not None:
                    side.log_frames()  # what came before a failure outside the clock's loop (a START refused)
            finally:
                frame_log.close()
        except HilError as err:  # the log may be incomplete: say so, and keep the trace all the same
            error = error or str(err)
        if record is not None:
            record.close()
        trace.finish()
        if keep_files:
            trace.write_csv(out_dir / files["trace"])
        columns = trace.valid()
        if controller_log.exists():
            files["controller_log"] = controller_log.name
        timing: dict[str, object] = {"mode": mode, "periods": 0}
        if side is not None and clock is not None:
            timing = side.timing.summary(max(trace.length - 1, 0), clock.missing_commands(), options.bitrate,
                                         columns["tick_lateness_s"], columns["loop_latency_s"])
            if mode == "realtime":
                if scenario.max_overruns_pct is not None or scenario.max_tick_lateness_s is not None:
                    reason = not_held(timing, scenario.max_overruns_pct, scenario.max_tick_lateness_s)
                    timing["held"], timing["not_held"] = reason is None, reason
                files["timing"] = f"timing_{strategy}.csv"
                _write_timing_csv(out_dir / files["timing"], scenario.control_period_s, columns, trace.capacity)
        if side is not None:
            timing["frame_checks"] = side.checks.summary()
        if link is not None:
            timing["ecu"] = link.summary()
        timing["controller_account"] = controller.account() if controller is not None else None
        account_file = controller_log.with_suffix(".account.json")  # a controller process's (harness.launch)
        if account_file.exists():
            files["controller_account"] = account_file.name
        timing["frames_logged"] = frame_log.frames
        timing["frame_log_stalls"] = frame_log.stalls
        if cpus:
            timing["cpus"] = {"plant": sorted(cpus.plant),
                              "controller": sorted(cpus.controller) if controller_mode == "process" else None}
            timing["busy_poll"] = busy_poll
        fault = side.fault if side is not None else None
        metrics = kind.score(scenario, strategy, columns, codec)
        complete = error is None and trace.length == scenario.periods + 1
        outcomes = criteria.check(scenario.criteria, strategy, metrics, kind.paper_scores(scenario, strategy),
                                  kind.metric_units, complete)
        run = StrategyRun(
            strategy=strategy, complete=complete, error=error,
            fault=fault.message if fault else None, fault_t_s=fault.t_s if fault else None,
            metrics=metrics, files=files, timing=timing,
            faults=record.summary() if record is not None else [],
            criteria=[outcome.as_dict() for outcome in outcomes],
        )
        del columns
        shutil.rmtree(spill_dir, ignore_errors=True)
        if rerun_log is not None:
            rerun_log.log_run_end(strategy, run, stopped)
    return run, stopped or (_held_stop(kept[0]) if kept else None)


@dataclass(frozen=True)
class RunTask:
    """One lockstep run in process, on a virtual bus of its own, fully determined by these fields: what an
    executor's worker runs (:mod:`harness.executors`; ``hil sweep``'s points, ``hil compare``'s strategies).

    ``scenario``: a scenario file's path or a bundled name, with ``overrides`` (dotted keys) over it;
    ``keep_files``: the run's frame log and trace in ``out_dir`` as ``hil run`` writes them (False: its scores
    only); ``law``: your own controller labelled ``strategy`` (picklable)."""

    scenario: str
    overrides: tuple[tuple[str, Any], ...]
    strategy: str
    out_dir: Path
    keep_files: bool = True
    law: Any = None


def run_task(task: RunTask) -> StrategyRun:
    """Run ``task`` (in this process, the controller inline): the same run, bit for bit, as the strategy's in
    ``hil compare`` of the same scenario in lockstep on the virtual bus."""
    from harness.kinds import load_scenario

    scenario = load_scenario(task.scenario, dict(task.overrides))
    options = BusOptions(interface="virtual").resolved()  # a fresh channel, whatever python-can's configuration
    task.out_dir.mkdir(parents=True, exist_ok=True)
    codec = Codec(resources.dbc_path())
    if not task.keep_files:
        return run_strategy(scenario, task.strategy, task.out_dir, options, "inline", codec, None,
                            progress=log.debug, law=task.law)[0]
    start_resource_tracker()
    with FrameLogWriter() as frame_writer:
        return run_strategy(scenario, task.strategy, task.out_dir, options, "inline", codec, frame_writer,
                            progress=log.debug, law=task.law)[0]


def _write_timing_csv(path: Path, period_s: float, columns: dict[str, np.ndarray | SpilledColumn],
                      rows: int) -> None:
    """timing_<strategy>.csv, ``rows`` ticks at a time (the columns may be a long run's, read from its spill
    a slice at a time)."""
    length = len(columns["t_s"])
    with path.open("w") as file:
        file.write("tick,t_s,tick_lateness_s,loop_latency_s\n")
        for start in range(0, length, rows):
            ticks = np.arange(start, min(start + rows, length))
            data = np.column_stack([ticks, ticks * period_s, columns["tick_lateness_s"][ticks[0]:ticks[-1] + 1],
                                    columns["loop_latency_s"][ticks[0]:ticks[-1] + 1]])
            np.savetxt(file, data, delimiter=",", fmt=["%d", "%.17g", "%.9g", "%.9g"])


def run_scenario(scenario, strategies: list[str], out_dir: Path, options: BusOptions,
                 controller_mode: str, mode: str = "lockstep", progress=log.info,
                 viewer: ViewerOptions = ViewerOptions(), on_report=None, ecu: EcuMapping | None = None,
                 laws: Mapping[str, Any] = MappingProxyType({}), watch=None, page: bool = True) -> dict:
    """Run every strategy in turn and write report.json and report.md into ``out_dir``, and report.html
    beside them unless ``page`` is False (:mod:`harness.report_page`; its figures cost about a second a
    compare, README's "report.html").

    ``ecu``: the controller speaks its own protocol through this mapping (realtime only: free-running).
    ``laws``: your own controllers by label (:mod:`harness.controllers.interface`); a strategy that names
    one runs it. ``progress``: where a line on each run's progress goes (this module's logger); ``watch``:
    what follows each run's clock (:func:`run_strategy`).

    ``viewer`` says where the rerun recording goes (nowhere by default). ``on_report(report)`` is called
    once the runs are over and their report written, before the bench waits for a viewer to be closed.
    """
    if mode not in MODES:
        raise InputError(f"unknown mode {mode!r}; allowed: {', '.join(MODES)}")
    kind = kind_of(scenario)
    check_strategies(scenario, strategies, laws)
    options = options.resolved()
    controller_mode = resolve_mode(controller_mode, options, mode)
    open_bus(options).shutdown()  # a bus that cannot be opened is one error, not one per strategy
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise HilError(f"cannot make the output folder {out_dir}: {err.strerror}") from err
    runs: list[StrategyRun] = []
    if ecu is not None and any(spec.family != "plant" for spec in scenario.faults):
        raise InputError(f"{scenario.path}: [[faults]] on frames or sensors act on the bench's own protocol, not "
                         f"on an ECU's ({ecu.path}): only plant faults run with --ecu")
    if ecu is not None and mode == "lockstep":
        echoed = ecu.echo_of
        if echoed is None:
            raise InputError(f"{ecu.path}: lockstep needs a command that echoes the feedback's counter "
                             f"([command.{ecu.command.role}] echo), and this protocol has none: run it in realtime "
                             "(free-running)")
        if abs(echoed.cycle_s - scenario.control_period_s) > 1e-9:
            raise InputError(f"{ecu.path}: [{echoed.key}] cycle_s: lockstep sends the feedback whose counter is "
                             f"echoed every control period ({scenario.control_period_s:g} s), not every "
                             f"{echoed.cycle_s:g} s")
    describe = {"mode": mode, "bus": options.describe(), "controller": controller_mode,
                "ecu": ecu.describe() if ecu is not None else None}
    try:  # until the runs are written up, the report says that they are not: what a SIGKILL leaves
        started = build_report(kind, scenario, runs, **describe, stopped=UNFINISHED)
        write_reports(kind, started, out_dir, PAGE_NAME if page else None)
        if page:
            write_page(kind, scenario, started, out_dir, figures=False)
    except OSError as err:
        raise HilError(f"cannot write into the output folder {out_dir}: {err.strerror}") from err
    stopped: str | None = None  # why the runs ended early, if a stop (Ctrl-C, SIGTERM, SIGHUP) ended them
    kept: list[int] = []        # stop signals held back while the report was written
    frame_writer = rerun_log = None
    try:
        codec = Codec(resources.dbc_path())
        start_resource_tracker()  # before any shared memory
        frame_writer = FrameLogWriter()
        rerun_log = RerunLog(viewer, scenario, strategies, warn=log.warning, mode=mode) if viewer.enabled else None
        for strategy in strategies:
            started = time.perf_counter()
            run, stopped = run_strategy(scenario, strategy, out_dir, options, controller_mode, codec,
                                        frame_writer, mode, progress, rerun_log, ecu, laws.get(strategy), watch)
            runs.append(run)
            status = "ok" if run.complete else f"INCOMPLETE: {run.error}"
            if run.fault:
                status += f"; PLANT FAULT: {run.fault}"
            failed = [outcome["why"] for outcome in run.criteria if not outcome["passed"]]
            if failed:
                status += "; CRITERIA FAILED: " + "; ".join(failed)
            progress(f"{scenario.name} / {strategy}: {status} ({time.perf_counter() - started:.1f} s)")
            if stopped is not None:
                break
    except KeyboardInterrupt as err:  # between runs, or while the bench's processes started
        stopped = _interruption(err)
        raise
    finally:
        with stop_signals_held(kept):  # a stop now waits for the report and the recording
            try:
                if frame_writer is not None:
                    frame_writer.close()
                report = build_report(kind, scenario, runs, **describe, stopped=stopped)
                write_reports(kind, report, out_dir, PAGE_NAME if page else None)
                if page:
                    _write_page(kind, scenario, report, out_dir)
            finally:
                if rerun_log is not None:
                    rerun_log.log_compare_end({run.strategy: run.metrics for run in runs})
                    rerun_log.close(interrupted=stopped is not None)
    if stopped is not None or kept:
        raise RunInterrupted(f"interrupted; partial results in {out_dir}")
    if on_report is not None:
        on_report(report)
    if rerun_log is not None:
        rerun_log.wait_for_viewers()
    return report


def _write_page(kind, scenario, report: dict, out_dir: Path) -> None:
    """report.html, after report.json and report.md: a page that cannot be drawn is a warning, never a lost
    run (its reason in the page, which keeps its tables)."""
    try:
        write_page(kind, scenario, report, out_dir)
    except OSError as err:
        log.warning("%s not written: %s", out_dir / PAGE_NAME, err)
    except Exception as err:  # a plotting library's error: the tables still say everything
        log.warning("%s: its figures could not be drawn (%s: %s); written without them", out_dir / PAGE_NAME,
                    type(err).__name__, err)
        (out_dir / "error_page.txt").write_text(traceback.format_exc())
        write_page(kind, scenario, report, out_dir, figures=False)


def _interruption(stop: KeyboardInterrupt) -> str:
    """Why a stop ended the runs: hil raises Ctrl-C's KeyboardInterrupt for SIGINT, KeyboardInterrupt("signal
    SIGTERM") for the others."""
    return f"interrupted ({stop})" if str(stop) else "interrupted by the user"


def _held_stop(signum: int) -> str:
    """The same for a stop signal held back as a run was written up (:func:`_interruption`'s words)."""
    if signum == signal.SIGINT:
        return "interrupted by the user"
    return f"interrupted (signal {signal.Signals(signum).name})"


__all__ = ["EXTERNAL", "MODES", "RunTask", "check_strategies", "default_strategies", "run_scenario", "run_strategy",
           "run_task"]
