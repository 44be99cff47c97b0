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
from harness.launch import managed_controller
from harness.lockstep import LockstepRunner
from harness.recorder import FrameLog, Trace
from harness.report import StrategyRun, build_report, comparison_table, score_trace, write_reports
from harness.scenario import Scenario


def run_strategy(scenario: Scenario, strategy: str, out_dir: Path, options: BusOptions, controller_mode: str,
                 codec: BenchCodec) -> tuple[StrategyRun, bool]:
    """Run one strategy; returns its result and whether the user interrupted it."""
    files = {"trace": f"trace_{strategy}.csv", "frames": f"frames_{strategy}.blf"}
    trace = Trace(scenario.periods + 1)
    error: str | None = None
    interrupted = False
    fault = None
    wall_s = float("nan")
    controller = managed_controller(controller_mode, scenario, strategy, options, codec,
                                    out_dir / f"controller_{strategy}.log")
    if hasattr(controller, "log_path"):
        files["controller_log"] = controller.log_path.name
    with FrameLog(out_dir / files["frames"]) as frame_log:
        try:
            bus = open_bus(options, LockstepRunner.frame_ids(codec))
            try:
                with controller:
                    runner = LockstepRunner(scenario, bus, codec, frame_log, trace, liveness=controller.check)
                    started = time.perf_counter()
                    try:
                        runner.run()
                    finally:
                        wall_s = time.perf_counter() - started
                        fault = runner.fault
            finally:
                bus.shutdown()
        except HilError as err:
            error = str(err)
        except KeyboardInterrupt:
            error = "interrupted by the user"
            interrupted = True
        finally:
            trace.write_csv(out_dir / files["trace"])
    complete = error is None and trace.length == scenario.periods + 1
    metrics = score_trace(scenario, trace.valid()) if trace.length >= 2 else {}
    run = StrategyRun(strategy=strategy, complete=complete, error=error, fault=fault, metrics=metrics,
                      files=files, timing={"periods": max(trace.length - 1, 0), "wall_s": wall_s,
                                           "frames_logged": frame_log.frames})
    return run, interrupted


def run_scenario(scenario: Scenario, strategies: list[str], out_dir: Path, options: BusOptions,
                 controller_mode: str, progress=print) -> dict:
    """Run every strategy in turn and write report.json and report.md into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    options = options.resolved()
    codec = BenchCodec()
    runs: list[StrategyRun] = []
    interrupted = False
    for strategy in strategies:
        run, interrupted = run_strategy(scenario, strategy, out_dir, options, controller_mode, codec)
        runs.append(run)
        status = "ok" if run.complete else f"INCOMPLETE: {run.error}"
        progress(f"{scenario.name} / {strategy}: {status}")
        if interrupted:
            break
    described = controller_mode if controller_mode != "auto" else (
        "thread" if options.interface == "virtual" else "process")
    report = build_report(scenario, runs, mode="lockstep", bus=options.describe(), controller=described)
    write_reports(report, out_dir)
    if interrupted:
        raise RunInterrupted(f"interrupted; partial results in {out_dir}")
    return report


__all__ = ["comparison_table", "run_scenario", "run_strategy"]
