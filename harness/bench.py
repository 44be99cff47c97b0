"""One scenario, one or more strategies: bus, controller, plant, recorder, report.

Whatever happens to a run (a timeout, a dead controller, Ctrl-C), its frame
log is closed, its trace is written and the report marks it incomplete.
"""

from __future__ import annotations

import time
from pathlib import Path

from harness.bus import BusOptions, open_bus
from harness.codec import BenchCodec
from harness.errors import HilError, RunInterrupted
from harness.launch import managed_controller, resolve_mode
from harness.lockstep import LockstepRunner
from harness.recorder import FrameLog, Trace
from harness.report import StrategyRun, build_report, comparison_table, score_trace, write_reports
from harness.scenario import Scenario


def run_strategy(scenario: Scenario, strategy: str, out_dir: Path, options: BusOptions, controller_mode: str,
                 codec: BenchCodec, progress=print) -> tuple[StrategyRun, bool]:
    """Run one strategy; returns its result and whether the user interrupted it."""
    files = {"trace": f"trace_{strategy}.csv", "frames": f"frames_{strategy}.blf"}
    controller_log = out_dir / f"controller_{strategy}.log"
    trace = Trace(scenario.periods + 1)
    error: str | None = None
    interrupted = False
    runner: LockstepRunner | None = None
    wall_s = float("nan")
    frame_log = FrameLog(out_dir / files["frames"])
    try:
        controller = managed_controller(controller_mode, scenario, strategy, options, codec, controller_log)
        bus = open_bus(options, LockstepRunner.frame_ids(codec))
        try:
            with controller:
                runner = LockstepRunner(scenario, bus, codec, frame_log, trace, liveness=controller.check,
                                        on_start=lambda: progress(f"{scenario.name} / {strategy}: running"))
                started = time.perf_counter()
                try:
                    runner.run()
                finally:
                    wall_s = time.perf_counter() - started
        finally:
            bus.shutdown()
    except HilError as err:
        error = str(err)
    except KeyboardInterrupt:
        error = "interrupted by the user"
        interrupted = True
    finally:
        frame_log.close()
        trace.write_csv(out_dir / files["trace"])
    if controller_log.exists():
        files["controller_log"] = controller_log.name
    complete = error is None and trace.length == scenario.periods + 1
    run = StrategyRun(
        strategy=strategy, complete=complete, error=error, fault=runner.fault if runner else None,
        metrics=score_trace(scenario, trace.valid()), files=files,
        timing={"periods": max(trace.length - 1, 0), "wall_s": wall_s, "frames_logged": frame_log.frames},
    )
    return run, interrupted


def run_scenario(scenario: Scenario, strategies: list[str], out_dir: Path, options: BusOptions,
                 controller_mode: str, progress=print) -> dict:
    """Run every strategy in turn and write report.json and report.md into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    options = options.resolved()
    controller_mode = resolve_mode(controller_mode, options)
    codec = BenchCodec()
    runs: list[StrategyRun] = []
    interrupted = False
    for strategy in strategies:
        run, interrupted = run_strategy(scenario, strategy, out_dir, options, controller_mode, codec, progress)
        runs.append(run)
        status = "ok" if run.complete else f"INCOMPLETE: {run.error}"
        progress(f"{scenario.name} / {strategy}: {status}")
        if interrupted:
            break
    report = build_report(scenario, runs, mode="lockstep", bus=options.describe(), controller=controller_mode)
    write_reports(report, out_dir)
    if interrupted:
        raise RunInterrupted(f"interrupted; partial results in {out_dir}")
    return report


__all__ = ["comparison_table", "run_scenario", "run_strategy"]
