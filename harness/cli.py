"""The ``hil`` command: run, compare, plant, controller, tune, scenarios.

Bus options are python-can's (``-i``, ``-c``, ``-b``, ``--fd``, ``--timing``,
``--bus-kwargs``, ``--filter``, ...: ``harness.wire.bus``, ``docs/bus.md``); the
default needs no root, no kernel CAN and no network (python-can's ``virtual``
bus, the reference controller in this process).

The bench's modules are imported in the functions that use them: each
process the bench spawns (its frame-log writer, its rerun recorder) imports
this module again as its ``__main__``, and needs none of them (they were
~0.6 s of every such start).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import traceback
from contextlib import contextmanager
from pathlib import Path

import harness
from harness.errors import HilError, InputError, RunInterrupted, ScenarioError
from harness.lifeline import STOP_SIGNALS, StopHandlers, die_with_parent

#: hil's exit statuses besides 0: a failure (the bus, the controller, the frame log), bad input (an
#: InputError, as argparse's own usage errors), a run left incomplete, a plant fault, a realtime run whose
#: timing was not held (its scenario's budget), a criterion of the scenario's [criteria] that failed, an
#: interruption. The first that applies, in this order.
EXIT_FAILED, EXIT_USAGE, EXIT_INCOMPLETE, EXIT_FAULT, EXIT_TIMING, EXIT_CRITERIA, EXIT_INTERRUPTED = 1, 2, 3, 4, 5, 6, 130


#: The subcommands: (one-line help, description); only the one on the command line gets its arguments
#: (:func:`_parser`), so that ``hil --help`` imports none of the bench (numpy, python-can, the kinds).
COMMANDS = {
    "run": ("run one strategy against a scenario", None),
    "compare": ("run every strategy against a scenario and print the paper's table", None),
    "plant": ("run only the plant emulator, in realtime, for an external controller (an ECU)", None),
    "controller": ("serve a reference controller (speed or phase current) on a CAN bus",
                   "serve a reference controller on a CAN bus until stopped: the scenario's loop says which (a speed "
                   "PI, or three phase-current PI/PR controllers)"),
    "tune": ("PI gains by root locus in closed form (harness.analysis.tuning)",
             "PI gains for the speed or current loop: continuous (--wn) as Espina et al. eqs (5) and (7), or for "
             "a sampled loop with command delay (--period)"),
    "scenarios": ("list the bundled scenarios: name, kind and description",
                  "list the bundled scenarios (scenarios/NAME.toml): name, kind and description"),
    "sweep": ("run a sweep file: strategies over axes of plant and scenario parameters, on all cores or Dask",
              "run every point of a sweep file (TOML: a base scenario, its strategies, axes of scenario keys, a "
              "grid or a seeded random sample), each strategy a lockstep run on python-can's virtual bus, on a "
              "local process pool (every core) or a Dask cluster; write results.csv, sweep.html, sweep.md and "
              "sweep.json. A stopped sweep resumes from its folder (docs/sweeps.md)"),
    "reproduce": ("run every table and figure of both papers and write one page of them",
                  "run every table and figure of both papers (Espina et al., Ghoshal and John) and write "
                  "reproduce.html, reproduce.md and reproduce.json: the bench's result beside the paper's, the "
                  "difference and its measured cause"),
}
EXIT_STATUSES = ("exit status: 0 all went well; 1 a failure (the bus, the controller, the frame log); 2 bad input; "
                 "3 a run left incomplete; 4 a plant fault; 5 a realtime run whose timing budget was not held; "
                 "6 a criterion of the scenario's [criteria] failed; 130 interrupted (the first that applies)")


SWEEP_EXIT_STATUSES = ("exit status: 0 every run is in (a run that faulted or did not complete is a result); 1 a "
                       "run failed twice (in the table with its error); 2 bad input; 130 interrupted (the same "
                       "command resumes)")


def _parser(argv: list[str]) -> argparse.ArgumentParser:
    """hil's parser, with the arguments of the subcommand ``argv`` names (its first word that is not an
    option: hil's own options take no value) and only the names and help of the others."""
    parser = argparse.ArgumentParser(prog="hil", description="HIL bench for motor-drive controllers over CAN",
                                     epilog=EXIT_STATUSES)
    parser.add_argument("--version", action="version", version=f"hil-bench {harness.__version__}")  # pyproject's too
    parser.add_argument("--debug", action="store_true", help="show an error's traceback instead of one line")
    loudness = parser.add_mutually_exclusive_group()
    loudness.add_argument("-v", "--verbose", action="store_true", help="log what the bench does in detail (stderr)")
    loudness.add_argument("-q", "--quiet", action="store_true", help="log only warnings and errors (stderr)")
    sub = parser.add_subparsers(dest="command", required=True)
    named = next((word for word in argv if not word.startswith("-")), None)
    for name, (help_text, description) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=description or help_text,
                           epilog=EXIT_STATUSES if name in ("run", "compare", "plant") else
                           SWEEP_EXIT_STATUSES if name == "sweep" else None)
        if name == named:
            ARGUMENTS[name](p)
    return parser


def _scenario_arguments(p: argparse.ArgumentParser) -> None:
    """run, compare and plant: the scenario, the output folder, --set, the bus, --ecu and the viewer."""
    from harness.out_folder import RUN_FILES
    from harness.wire.bus import add_bus_arguments

    p.add_argument("scenario", help="a scenario file's path (with a slash or the .toml suffix), or the name of a "
                                    "bundled one (scenarios/NAME.toml)")
    p.add_argument("--out", type=_folder, required=True,
                   help="output folder (created if missing); one that holds another run's files is refused")
    p.add_argument("--force", action="store_true",
                   help="delete another run's files in --out first (the bench's own names only: "
                        + ", ".join(RUN_FILES) + ")")
    _setting_argument(p)
    add_bus_arguments(p)
    p.add_argument("--ecu", type=Path, metavar="MAPPING",
                   help="the controller speaks its own protocol: a mapping file onto its DBC (docs/ecu-mapping.md); "
                        "free-running in realtime by default, lockstep if its command echoes the feedback's counter")
    p.add_argument("--no-page", action="store_true",
                   help="write no report.html (the page of plots beside report.md)")
    group = p.add_argument_group("rerun viewer")
    group.add_argument("--view", action="store_true", help="spawn the rerun viewer and stream to it")
    group.add_argument("--connect", metavar="URL", type=_viewer_url,
                       help="stream to a running viewer (rerun+http://HOST:PORT/proxy)")
    files = group.add_mutually_exclusive_group()
    files.add_argument("--rrd", type=Path, metavar="FILE", help="save the recording here (default OUT/trace.rrd)")
    files.add_argument("--no-rrd", action="store_true", help="save no recording")
    group.add_argument("--serve-web", nargs="?", const="127.0.0.1", metavar="ADDRESS",
                       help="serve the web viewer (on 127.0.0.1 unless an address is given)")


def _setting_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="settings", action="append", type=_setting, default=[], metavar="KEY=VALUE",
                   help="set a scenario key over the file's, checked as the file is: a dotted key and a TOML "
                        "value (controller.kp_nm_s_per_rad=0.3, plant.motor.inertia_kg_m2=1e-3); repeatable")


def _runs_arguments(p: argparse.ArgumentParser) -> None:
    """run and compare: the clock and who answers."""
    from harness.bench import MODES
    from harness.launch import CONTROLLER_MODES
    from harness.wire.bus import whole_number

    _scenario_arguments(p)
    p.add_argument("--mode", choices=MODES,
                   help="lockstep (deterministic, as fast as the bus allows; the default) or realtime (on the "
                        "wall clock; the default with --ecu)")
    p.add_argument("--controller", default="auto", choices=CONTROLLER_MODES,
                   help="who answers on the bus: auto = in this process on virtual (inline in lockstep, a thread "
                        "in realtime), a child process otherwise; "
                        "external = someone else's controller (hil controller, firmware, an ECU)")
    p.add_argument("--workers", type=whole_number(1, "a number of processes (1 or more)"), metavar="N",
                   help="run the strategies on N processes at once (default 1: in turn): lockstep "
                        "on the virtual bus with the controller inline, no --ecu, no live viewer; the same "
                        "results, bit for bit")


def _run_arguments(p: argparse.ArgumentParser) -> None:
    from harness.kinds import all_strategies

    _runs_arguments(p)
    p.add_argument("--strategy", choices=all_strategies(),
                   help="the reference controller to start (required unless --controller external)")
    p.add_argument("--law", action="append", default=[], metavar="MODULE:FACTORY",
                   help="your own controller instead of --strategy: FACTORY(scenario) returns it "
                        "(harness.controllers.interface, docs/api.md)")


def _compare_arguments(p: argparse.ArgumentParser) -> None:
    _runs_arguments(p)
    p.add_argument("--law", action="append", default=[], metavar="MODULE:FACTORY",
                   help="your own controller, run after the strategies; repeatable")


def _tune_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--loop", choices=("speed", "current"), default="speed")
    p.add_argument("--preset", default="espina_table1", help="plant preset (plant/presets/NAME.toml)")
    p.add_argument("--zeta", type=float, default=0.707, help="damping ratio (0.707)")
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--wn", type=float, help="natural frequency in rad/s, continuous design")
    target.add_argument("--period", type=float, help="control period in s, design for its delay")
    p.add_argument("--delay-periods", type=int, default=1, help="command delay in periods (1)")
    p.add_argument("--friction", type=float, help="viscous friction in N.m.s instead of the preset's "
                                                  "(0.05 reproduces the paper's eq (7))")


def _controller_arguments(p: argparse.ArgumentParser) -> None:
    from harness.kinds import all_strategies
    from harness.wire.bus import add_bus_arguments, whole_number

    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--strategy", choices=all_strategies())
    who.add_argument("--law", metavar="MODULE:FACTORY", help="your own controller: FACTORY(scenario) returns it")
    # For the bench that starts it (harness.launch.ProcessController): its law, pickled on stdin, and the
    # run's label.
    who.add_argument("--law-stdin", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--label", help=argparse.SUPPRESS)
    p.add_argument("--scenario", default="espina_table2_no_load",
                   help="scenario whose [controller] gains and period to use (espina_table2_no_load)")
    _setting_argument(p)
    p.add_argument("--exit-on-stop", action="store_true", help="exit after the bench's STOP (one run)")
    p.add_argument("--account-file", type=Path, metavar="PATH",
                   help="write what the node detected (frames dropped, feedback timeouts, answers) here as JSON "
                        "when it exits")
    p.add_argument("--busy-poll", action="store_true",
                   help="poll the bus without sleeping (realtime, on a CPU of its own)")
    faults = p.add_argument_group("fault injection (to test a bench's timing reports)")
    periods = whole_number(0, "a number of periods (0 or more)")
    faults.add_argument("--answer-lag", type=periods, default=0, metavar="PERIODS",
                        help="hold each answer until this many later feedback frames have arrived")
    faults.add_argument("--silent-after", type=periods, metavar="PERIODS", help="stop answering after this many")
    # For the bench that starts it (harness.launch.ProcessController): say "ready" on this pipe once the bus
    # is open, and end with that process.
    p.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)
    p.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    add_bus_arguments(p)


def _reproduce_arguments(p: argparse.ArgumentParser) -> None:
    from harness.reproduce import STUDIES

    p.add_argument("--out", type=_folder, default=Path("out/reproduce"), metavar="DIR",
                   help="where the page and every run go (default: out/reproduce)")
    p.add_argument("--quick", action="store_true",
                   help="the shortened version (CI's): fewer points in each study, the same page")
    p.add_argument("--study", action="append", default=[], metavar="NAME",
                   help=f"only this study (repeatable): {', '.join(STUDIES)}")


def _sweep_arguments(p: argparse.ArgumentParser) -> None:
    from harness.executors import EXECUTORS
    from harness.wire.bus import whole_number

    p.add_argument("sweep_file", type=Path, metavar="SWEEP_FILE", help="the sweep file (TOML, docs/sweeps.md)")
    p.add_argument("--out", type=_folder, metavar="DIR",
                   help="output folder (required unless --dry-run); one that holds this sweep's earlier runs "
                        "resumes them")
    p.add_argument("--force", action="store_true", help="delete an earlier sweep's files in --out first")
    p.add_argument("--dry-run", action="store_true",
                   help="check the sweep file against its scenario and list its points; run nothing")
    p.add_argument("--executor", choices=EXECUTORS, default="pool",
                   help="pool: processes on this machine (the default); dask: an existing Dask cluster")
    p.add_argument("--workers", type=whole_number(1, "a number of processes (1 or more)"), metavar="N",
                   help="the pool's processes (default: one per CPU this process may use)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="the Dask scheduler's address (tcp://127.0.0.1:8786)")


ARGUMENTS = {"run": _run_arguments, "compare": _compare_arguments, "plant": _scenario_arguments,
             "controller": _controller_arguments, "tune": _tune_arguments, "scenarios": lambda p: None,
             "reproduce": _reproduce_arguments, "sweep": _sweep_arguments}



def _run(args: argparse.Namespace) -> int:
    """hil run, compare and plant: :class:`harness.api.Bench` with the command line's options."""
    from harness.api import Bench, load_scenario
    from harness.bench import default_strategies
    from harness.controllers.interface import load_law
    from harness.kinds import kind_of
    from harness.report import comparison_table
    from harness.view.options import ViewerOptions
    from harness.view.progress import progress_bar
    from harness.wire.bus import BusOptions

    if args.command == "plant":
        args.mode, args.controller, args.strategy, args.law = "realtime", "external", None, []
    scenario = load_scenario(args.scenario, dict(args.settings))
    if args.controller == "external":
        if args.command == "compare":
            raise InputError("compare starts each strategy's controller itself; use 'hil run --controller external'")
        if args.law:
            raise InputError("--law: the bench runs your controller itself; not with --controller external")
        controllers = [args.strategy]
    elif args.command == "run":
        if args.strategy is not None and args.law:
            raise InputError("give --strategy or --law, not both")
        if args.strategy is None and len(args.law) != 1:
            raise InputError("hil run takes one --law (hil compare takes several)" if args.law
                             else "--strategy is required unless --controller external")
        controllers = [args.strategy] if args.strategy else [load_law(args.law[0], scenario)]
    else:
        controllers = [*default_strategies(scenario), *(load_law(spec, scenario) for spec in args.law)]
    viewer = ViewerOptions(rrd_path=None if args.no_rrd else (args.rrd or args.out / "trace.rrd"),
                           spawn=args.view, connect_url=args.connect, serve_web_bind=args.serve_web)
    bench = Bench(args.out, BusOptions.from_args(args), args.mode, args.controller, args.ecu, viewer=viewer,
                  force=args.force, page=not args.no_page, workers=getattr(args, "workers", None))
    kind = kind_of(scenario)

    def show(report: dict) -> None:  # before the bench waits for a viewer to be closed
        print(kind.headline(scenario, report["mode"]))
        print(comparison_table(kind, report))
        print(f"report: {args.out / 'report.md'}", flush=True)

    return _exit_status(bench.compare(scenario, controllers, folder=args.out, on_report=show,
                                      watch=None if args.quiet else progress_bar))


def _exit_status(report) -> int:
    """hil's exit status for a :class:`harness.results.Report`, its reasons on stderr."""
    if not report.complete:
        print("hil: error: some runs are incomplete; see report.md", file=sys.stderr)
        return EXIT_INCOMPLETE
    if report.faulted:
        print("hil: error: the plant faulted; see report.md", file=sys.stderr)
        return EXIT_FAULT
    late = {name: result.timing["not_held"] for name, result in report.results.items()
            if result.timing.get("held") is False}
    for name, result in report.results.items():
        timing = result.timing
        if timing.get("held") is None and timing.get("overruns"):  # realtime, no budget set
            print(f"hil: warning: {name}: {timing['overruns']} of {timing['periods']} periods overran (a budget: "
                  "[scenario] max_overruns_pct, max_tick_lateness_s)", file=sys.stderr)
    if late:
        print("hil: error: the timing was not held: " + "; ".join(f"{name}: {why}" for name, why in late.items()),
              file=sys.stderr)
        return EXIT_TIMING
    if report.passed is False:
        for name, result in report.results.items():
            for why in result.failed_criteria:
                print(f"hil: error: {name}: criterion failed: {why}", file=sys.stderr)
        return EXIT_CRITERIA
    return 0


def _controller(args: argparse.Namespace) -> int:
    import gc

    from harness import resources
    from harness.bench import check_strategies
    from harness.controllers.interface import law_label, load_law, read_law
    from harness.kinds import load_scenario
    from harness.launch import make_node, open_node_bus
    from harness.wire.bus import BusOptions
    from harness.wire.codec import Codec

    if args.parent_pid is not None:
        die_with_parent(args.parent_pid)
    scenario = load_scenario(args.scenario, dict(args.settings))
    law = None
    if args.law_stdin:
        law = read_law(sys.stdin.buffer.read())
    elif args.law is not None:
        law = load_law(args.law, scenario)
    label = args.strategy or law_label(law, args.label)
    if law is None:
        check_strategies(scenario, [args.strategy])
    codec = Codec(resources.dbc_path())
    options = BusOptions.from_args(args).resolved()
    bus = open_node_bus(options, codec, scenario)
    node = None
    try:
        node = make_node(bus, codec, scenario, label, law, answer_lag_periods=args.answer_lag,
                         silent_after_periods=args.silent_after)
        print(f"hil controller: {label} on {options.interface}:{options.channel}, "
              f"period {node.period_us} us", file=sys.stderr, flush=True)
        if args.ready_fd is not None:
            os.write(args.ready_fd, b"ready\n")
            os.close(args.ready_fd)
        gc.collect()
        gc.freeze()  # a full collection over the imported modules would stall an answer by milliseconds
        node.serve(exit_on_stop=args.exit_on_stop, busy_poll=args.busy_poll)
    finally:
        bus.shutdown()
        if node is not None and args.account_file is not None:
            _write_account(args.account_file, node.account())
    return 0


def _write_account(path: Path, account: dict) -> None:
    """The node's account as JSON, whole or not at all (a reader never sees half a file)."""
    import json

    partial = path.with_name(path.name + ".partial")
    try:
        partial.write_text(json.dumps(account, indent=1) + "\n")
        partial.replace(path)
    except OSError as err:
        print(f"hil controller: cannot write its account to {path}: {err.strerror or err}", file=sys.stderr,
              flush=True)


def _tune(args: argparse.Namespace) -> int:
    from harness.analysis import tuning
    from plant.presets import load_preset

    try:
        params = load_preset(args.preset)
    except ValueError as err:
        raise InputError(str(err)) from err
    motor = params.motor
    if args.loop == "speed":
        storage, loss, unit = motor.inertia_kg_m2, motor.viscous_friction_nm_s, ("N.m.s/rad", "N.m/rad")
        if args.friction is not None:
            loss = args.friction
    else:
        storage, loss, unit = motor.q_inductance_h, motor.stator_resistance_ohm, ("V/A", "V/(A.s)")
    try:
        if args.wn is not None:
            kp, ki = tuning.pi_from_second_order(args.zeta, args.wn, storage, loss)
            wn, how = args.wn, "continuous"
        else:
            if not (args.period > 0 and args.delay_periods >= 0):
                raise ValueError("--period must be > 0 and --delay-periods >= 0")
            delay_s = (args.delay_periods + 0.5) * args.period
            kp, ki, wn = tuning.pi_for_delayed_loop(args.zeta, storage, loss, delay_s)
            how = f"{args.period * 1e3:g} ms period, {args.delay_periods} period(s) of delay ({delay_s * 1e3:g} ms)"
    except ValueError as err:
        raise InputError(str(err)) from err
    print(f"{args.loop} loop of {args.preset} ({how}): zeta {args.zeta:g}, wn {wn:.1f} rad/s")
    print(f"Kp = {kp:.6g} {unit[0]}")
    print(f"Ki = {ki:.6g} {unit[1]}")
    return 0


def _viewer_url(text: str) -> str:
    from harness.view.options import viewer_url

    try:
        return viewer_url(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def _setting(text: str):
    from harness.schema import parse_setting

    try:
        return parse_setting(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def _folder(text: str) -> Path:
    """--out: a folder's path; an empty one would write into the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path: give the output folder")
    return Path(text)


def _reproduce(args: argparse.Namespace) -> int:
    """hil reproduce: :func:`harness.reproduce.runner.reproduce`; exit 1 if a study failed."""
    from harness.reproduce.page import PAGE_HTML
    from harness.reproduce.runner import reproduce

    outcomes = reproduce(args.out, quick=args.quick, studies=args.study)
    print(f"hil: {args.out / PAGE_HTML}")
    return EXIT_FAILED if any(outcome.error for outcome in outcomes) else 0


def _sweep(args: argparse.Namespace) -> int:
    """hil sweep: :func:`harness.sweep.runner.sweep`; exit 1 if a run failed twice."""
    from harness.executors import make_executor
    from harness.sweep.files import PAGE_HTML, RESULTS_CSV
    from harness.sweep.runner import sweep
    from harness.sweep.spec import load_sweep
    from harness.view.progress import count_bar

    spec = load_sweep(args.sweep_file)
    if args.dry_run:
        return _sweep_plan(spec, args.out or Path("."))
    if args.out is None:
        raise InputError("--out DIR is required (or --dry-run)")
    outcome = sweep(spec, args.out, make_executor(args.executor, args.workers, args.scheduler), force=args.force,
                    progress=None if args.quiet else count_bar)
    print(f"hil: {len(outcome.rows)} runs: {args.out / RESULTS_CSV}, {args.out / PAGE_HTML}")
    if outcome.failed:
        print(f"hil: error: {outcome.failed} runs failed twice; see {args.out / PAGE_HTML}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def _sweep_plan(spec, out: Path) -> int:
    """hil sweep --dry-run: the sweep checked (:func:`harness.sweep.runner.plan_sweep`) and its points listed,
    each axis's value as given and as the scenario gets it."""
    from harness.sweep.runner import plan_sweep, run_key

    plan = plan_sweep(spec, out)
    sample = f"a random sample, seed {spec.seed}" if spec.sample == "random" else "a grid"
    print(f"{spec.name}: {len(plan.points)} points ({sample}) x {len(plan.strategies)} strategies "
          f"({', '.join(plan.strategies)}) = {len(plan.tasks)} lockstep runs of {plan.base.name}")
    shown = LISTED_POINTS
    for point in plan.points[:shown]:
        given = dict(plan.tasks[run_key(point, plan.strategies[0])].overrides)
        print(f"  {point.index:>6}  " + ", ".join(
            f"{path}={value:g}" + (f" ({given[path]:g})" if given[path] != value else "") for path, value in point.values))
    if len(plan.points) > shown:
        print(f"  ... and {len(plan.points) - shown} more")
    return 0


LISTED_POINTS = 20  # hil sweep --dry-run: the points listed


def _scenarios(args: argparse.Namespace) -> int:
    import tomllib

    from harness import resources
    from harness.kinds import DEFAULT_KIND

    resources.scenario_folder()  # ResourceError if the scenarios are not installed
    rows = []
    for name in resources.scenario_names():
        path = resources.scenario_path(name)
        try:
            head = tomllib.loads(path.read_text(encoding="utf-8")).get("scenario", {})
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ScenarioError(f"{path}: not valid TOML: {err}") from err
        if not isinstance(head, dict):
            raise ScenarioError(f"{path}: [scenario]: expected a table")
        rows.append((name, str(head.get("kind", DEFAULT_KIND)), " ".join(str(head.get("description", "")).split())))
    name_width = max(len(name) for name, _, _ in rows)
    kind_width = max(len(kind) for _, kind, _ in rows)
    for name, kind, description in rows:
        print(f"{name:<{name_width}}  {kind:<{kind_width}}  {description}".rstrip())
    return 0


@contextmanager
def _logging_to_stderr(level: int):
    """The library's log (the ``harness`` loggers) on stderr, a line a record, from ``level`` up, until the
    command ends (hil runs inside a test's process too: its logging is left as it was)."""
    logger = logging.getLogger("harness")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    saved_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(saved_level)


def main(argv: list[str] | None = None) -> int:
    handlers = StopHandlers()
    handlers.install()
    try:
        status = _command(argv)
    finally:
        unraised = handlers.settle()
        # Done: a stop signal now would only cut the exit short. Ignored, process-wide: as Python ends it puts
        # the default action back for a signal whose handler is a Python function, and a SIGTERM or SIGHUP
        # delivered to any thread then (the kernel picks one that does not block it) killed hil and changed
        # its exit status; an ignored signal stays ignored (the property test of tests/test_stops.py).
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
    if unraised is not None and status == 0:  # a stop noted in a finalizer as the command ended, never raised
        print(f"hil: interrupted ({unraised})", file=sys.stderr)
        return EXIT_INTERRUPTED
    return status


def _command(argv: list[str] | None) -> int:
    """hil's command line, run: its exit status (:data:`EXIT_STATUSES`)."""
    try:
        argv = sys.argv[1:] if argv is None else argv
        args = _parser(argv).parse_args(argv)
    except KeyboardInterrupt:  # a stop while the modules load (a controller process stopped as it starts)
        print("hil: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    commands = {"controller": _controller, "tune": _tune, "scenarios": _scenarios, "reproduce": _reproduce,
                "sweep": _sweep}
    try:
        with _logging_to_stderr(logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO):
            return commands.get(args.command, _run)(args)
    except RunInterrupted as err:
        print(f"hil: {err}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # whoever read stdout stopped first (hil scenarios | head): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit would fail again
        return EXIT_FAILED
    except HilError as err:
        if args.debug:
            traceback.print_exc()
        else:
            for line in str(err).splitlines() or [""]:  # a mapping file's mistakes: a line each
                print(f"hil: error: {line}", file=sys.stderr)
        return EXIT_USAGE if isinstance(err, InputError) else EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
