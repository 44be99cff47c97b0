"""One scenario, one or more strategies: bus, controller, plant, recorder, report.

Whatever happens to a run (a timeout, a dead controller, a bus error, Ctrl-C,
SIGTERM, SIGHUP, a bug), its frame log is closed, its trace is written and the
report marks it incomplete; the strategies already run keep their results. A
stop signal that comes while a run is written up waits until it is
(``docs/design.md``, "Stops").
"""

from __future__ import annotations

import gc
import logging
import shutil
import signal
import time
import traceback
import uuid
from collections.abc import Mapping
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from harness import criteria, resources
from harness.affinity import pinned, plan_cpus
from harness.controllers.interface import check_picklable
from harness.ecu.clock import EcuLockstepClock, FreeRunningClock
from harness.ecu.link import ECU_COLUMNS, EcuLink
from harness.ecu.mapping import EcuMapping
from harness.errors import HilError, InputError, LawError, RunInterrupted
from harness.executors import ProcessPool
from harness.faults.layer import FaultLayer
from harness.faults.record import FaultRecord
from harness.kinds import kind_of
from harness.launch import managed_controller, resolve_mode
from harness.lifeline import start_resource_tracker, stop_signals_held
from harness.loop.lockstep import LockstepClock
from harness.loop.realtime import RealtimeClock
from harness.loop.side import LoopSide
from harness.record.frame_log import FrameLogWriter, UnkeptFrameLog
from harness.record.timing import not_held
from harness.record.trace import SpilledColumn, Trace, read_trace_csv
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
    frame_log = frame_writer.open(out_dir / files["frames"]) if keep_files else UnkeptFrameLog()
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
    # a channel of its own, whatever python-can's configuration names (two runs in one Dask worker's threads)
    options = BusOptions(interface="virtual", channel=f"hil-{uuid.uuid4().hex[:12]}").resolved()
    task.out_dir.mkdir(parents=True, exist_ok=True)
    codec = Codec(resources.dbc_path())
    if not task.keep_files:
        return run_strategy(scenario, task.strategy, task.out_dir, options, "inline", codec, None,
                            progress=log.debug, law=task.law)[0]
    start_resource_tracker()
    with FrameLogWriter() as frame_writer:
        run = run_strategy(scenario, task.strategy, task.out_dir, options, "inline", codec, frame_writer,
                           progress=log.debug, law=task.law)[0]
    # The writer's semaphores are held by a reference cycle (its frame log's): freed now, for a worker that is
    # ended (ProcessPool.close) leaves them to the resource tracker, which warns of them as leaked.
    gc.collect()
    return run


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
                 laws: Mapping[str, Any] = MappingProxyType({}), watch=None, page: bool = True,
                 workers: int | None = None) -> dict:
    """Run every strategy and write report.json and report.md into ``out_dir``, and report.html beside them
    unless ``page`` is False (:mod:`harness.report_page`; its figures cost about a second a compare,
    README's "report.html").

    The strategies run in turn in this process, or on a pool of ``workers`` processes where the runs allow
    it (:func:`pool_size`; ``workers`` 1: in turn, None: the default, :data:`DEFAULT_WORKERS`): the same
    runs, files and report, bit for bit.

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
    size = pool_size(workers, scenario, strategies, options, controller_mode, mode, viewer, ecu, laws, progress)
    pooled: _PooledRuns | None = None
    try:
        codec = Codec(resources.dbc_path())
        start_resource_tracker()  # before any shared memory
        if size > 1:
            pooled = _PooledRuns(scenario, strategies, out_dir, laws, size, mode, codec, progress)
            pooled.run(lambda: RerunLog(viewer, scenario, strategies, warn=log.warning, mode=mode)
                       if viewer.enabled else None)
        else:
            frame_writer = FrameLogWriter()
            rerun_log = (RerunLog(viewer, scenario, strategies, warn=log.warning, mode=mode) if viewer.enabled
                         else None)
            for strategy in strategies:
                started = time.perf_counter()
                run, stopped = run_strategy(scenario, strategy, out_dir, options, controller_mode, codec,
                                            frame_writer, mode, progress, rerun_log, ecu, laws.get(strategy), watch)
                runs.append(run)
                progress(_status_line(scenario, run, time.perf_counter() - started))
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
                if pooled is not None:
                    runs, rerun_log = pooled.close(stopped)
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


#: ``workers`` None: in turn. On the project's 2-core machine the pool was no faster (``benchmarks/compare_pool.py``:
#: Table II's 6 strategies 0.82 times the speed in turn at load 1.5, 0.57 at load 7-8; Fig. 14's 1.01): a compare in
#: turn keeps two cores busy already (the loop, its frame-log writer, its recorder), each worker imports the bench
#: and each pooled run starts a frame-log writer of its own. ``--workers N`` is for a machine with cores to spare.
DEFAULT_WORKERS = 1


def pool_size(workers: int | None, scenario, strategies: list[str], options: BusOptions, controller_mode: str,
              mode: str, viewer: ViewerOptions, ecu: EcuMapping | None, laws: Mapping[str, Any],
              progress=log.info) -> int:
    """How many processes run a compare's strategies: 1 (in turn, in this process) unless every run can be
    a :class:`RunTask` (lockstep, python-can's virtual bus, the controller inline, no ECU mapping, no live
    viewer, your controllers picklable, and a recorded run no longer than its trace's ring, which the
    recorder follows) and there is more than one; then ``workers`` (None: :data:`DEFAULT_WORKERS`), at most
    one per strategy. Asked for more than one and given one, ``progress`` says why."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers: at least 1, not {workers}")
    wanted = workers or DEFAULT_WORKERS
    size = min(wanted, len(strategies))
    if size < 2:
        return 1
    why = None
    if mode != "lockstep":
        why = f"a {mode} run has the machine to itself"
    elif options.interface != "virtual" or controller_mode != "inline":
        why = "only runs on python-can's virtual bus with the controller inline go to a pool"
    elif ecu is not None:
        why = "an ECU's runs are on its bus"
    elif viewer.live:
        why = "a live viewer follows the runs as they go"
    elif viewer.enabled and scenario.periods + 1 > Trace.CAPACITY:
        why = (f"a recorded run longer than the trace's ring ({Trace.CAPACITY} ticks) is recorded as it goes "
               "(--no-rrd to pool it)")
    else:
        try:
            for law in laws.values():
                if law is not None:
                    check_picklable(law)
        except LawError as err:
            why = str(err)
    if why is not None:
        if workers is not None:
            progress(f"{scenario.name}: the runs go in turn, not on {wanted} workers: {why}")
        return 1
    return size


class _PooledRuns:
    """A compare's strategies on a :class:`~harness.executors.ProcessPool`: each a :func:`run_task` into
    ``out_dir`` (the same run, bit for bit, as in turn in this process), recorded here after it from its
    trace file, reported in the strategies' order.

    The recorder starts once the first run is in (its ~1-2 s of start-up then overlap the other runs); a
    stop before that leaves no recording. A task that failed twice (:meth:`Executor.run`'s retry), and the
    runs a stop leaves unfinished (their workers are ended), are reported incomplete with the reason."""

    def __init__(self, scenario, strategies: list[str], out_dir: Path, laws: Mapping[str, Any], workers: int,
                 mode: str, codec: Codec, progress) -> None:
        self.scenario = scenario
        self.strategies = strategies
        self.out_dir = out_dir
        self.laws = laws
        self.mode = mode
        self.codec = codec
        self.progress = progress
        self.pool = ProcessPool(workers)
        self.finished: dict[str, StrategyRun] = {}
        self.rerun_log: RerunLog | None = None

    def run(self, recording) -> None:
        """Every run; ``recording()``: the compare's RerunLog, or None."""
        overrides = tuple(self.scenario.overrides)
        tasks = {strategy: RunTask(str(self.scenario.path), overrides, strategy, self.out_dir,
                                   law=self.laws.get(strategy)) for strategy in self.strategies}
        self.progress(f"{self.scenario.name}: {len(tasks)} runs on a {self.pool.describe()}")
        started = time.perf_counter()
        for outcome in self.pool.run(run_task, tasks):
            run = outcome.result if outcome.ok else self._unfinished(
                outcome.key, f"{outcome.error} (the run failed {outcome.attempts} times)")
            self.finished[outcome.key] = run
            self.progress(_status_line(self.scenario, run, time.perf_counter() - started))
            if len(self.finished) == 1:
                self.rerun_log = recording()
            if self.rerun_log is not None:
                self._record(run)

    def _record(self, run: StrategyRun, stopped: str | None = None) -> None:
        """``run``'s rows from its trace file into the recording (as they were in the trace the worker
        filled: the file's ``%.17g`` reads back the same float64; in lockstep the wall-clock timing
        columns, not in the file, are not recorded), then its end."""
        if "trace" in run.files:
            columns = read_trace_csv(self.out_dir / run.files["trace"])
            trace = self.rerun_log.new_trace(self.scenario.periods + 1, tuple(columns))
            trace.length = len(next(iter(columns.values())))
            for name, values in columns.items():
                trace.columns[name][:trace.length] = values
            self.rerun_log.follow(run.strategy, trace, 0)
        self.rerun_log.log_run_end(run.strategy, run, stopped)

    def _unfinished(self, strategy: str, error: str) -> StrategyRun:
        """The result of a run that gave none: incomplete, ``error`` its reason, scored as a run with no tick
        (as a run whose bus failed is)."""
        kind = kind_of(self.scenario)
        metrics = kind.score(self.scenario, strategy, {name: np.empty(0) for name in kind.columns}, self.codec)
        outcomes = criteria.check(self.scenario.criteria, strategy, metrics,
                                  kind.paper_scores(self.scenario, strategy), kind.metric_units, complete=False)
        return StrategyRun(strategy=strategy, complete=False, error=error, fault=None, fault_t_s=None,
                           metrics=metrics, files={}, timing={"mode": self.mode, "periods": 0},
                           criteria=[outcome.as_dict() for outcome in outcomes])

    def close(self, stopped: str | None) -> tuple[list[StrategyRun], RerunLog | None]:
        """End the workers (a run still going is abandoned: ``stopped`` says why); every strategy's result
        in order, and the recording."""
        self.pool.close()
        runs = []
        for strategy in self.strategies:
            run = self.finished.get(strategy)
            if run is None:
                run = self._unfinished(strategy, stopped or "not run: the compare ended on an error")
                if self.rerun_log is not None:
                    self._record(run, stopped)
            runs.append(run)
        return runs, self.rerun_log


def _status_line(scenario, run: StrategyRun, seconds: float) -> str:
    """The progress line of a run that has ended: ok, or why not, its fault and criteria failed."""
    status = "ok" if run.complete else f"INCOMPLETE: {run.error}"
    if run.fault:
        status += f"; PLANT FAULT: {run.fault}"
    failed = [outcome["why"] for outcome in run.criteria if not outcome["passed"]]
    if failed:
        status += "; CRITERIA FAILED: " + "; ".join(failed)
    return f"{scenario.name} / {run.strategy}: {status} ({seconds:.1f} s)"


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


__all__ = ["DEFAULT_WORKERS", "EXTERNAL", "MODES", "RunTask", "check_strategies", "default_strategies", "pool_size",
           "run_scenario", "run_strategy", "run_task"]
