"""The ``hil`` command: run, compare, plant, controller.

Bus options mirror python-can's tools (``-i``, ``-c``, ``-b``, ``--fd``); the
default needs no root, no kernel CAN and no network (python-can's ``virtual``
bus, the reference controller in a thread).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.bench import EXTERNAL, MODES, comparison_table, run_scenario
from harness.bus import BusOptions, add_bus_arguments, open_bus
from harness.controllers import STRATEGIES
from harness.errors import HilError, RunInterrupted
from harness.launch import CONTROLLER_MODES

EXIT_FAILED, EXIT_INCOMPLETE, EXIT_FAULT, EXIT_INTERRUPTED = 1, 3, 4, 130


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description="HIL bench for PMSM speed controllers over CAN")
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_command(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument("scenario", help="scenario file, or the name of a bundled one (scenarios/NAME.toml)")
        p.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
        add_bus_arguments(p)
        return p

    run = scenario_command("run", "run one strategy against a scenario")
    run.add_argument("--strategy", choices=list(STRATEGIES),
                     help="the reference controller to start (required unless --controller external)")
    compare = scenario_command("compare", "run every strategy against a scenario and print the paper's table")
    for p in (run, compare):
        p.add_argument("--mode", choices=MODES, default="lockstep",
                       help="lockstep (deterministic, as fast as the bus allows) or realtime (on the wall clock)")
        p.add_argument("--controller", default="auto", choices=CONTROLLER_MODES,
                       help="who answers on the bus: auto = a thread on virtual, a child process otherwise; "
                            "external = someone else's controller (hil controller, firmware, an ECU)")
    scenario_command("plant", "run only the plant emulator, in realtime, for an external controller (an ECU)")

    ctl = sub.add_parser("controller", help="serve a reference speed controller on a CAN bus",
                         description="serve a reference speed controller on a CAN bus until stopped")
    ctl.add_argument("--strategy", required=True, choices=list(STRATEGIES))
    ctl.add_argument("--scenario", required=True, help="scenario whose [controller] gains and period to use")
    ctl.add_argument("--exit-on-stop", action="store_true", help="exit after the bench's STOP (one run)")
    faults = ctl.add_argument_group("fault injection (to test a bench's timing reports)")
    faults.add_argument("--answer-lag", type=int, default=0, metavar="PERIODS",
                        help="hold each answer until this many later feedback frames have arrived")
    faults.add_argument("--silent-after", type=int, metavar="PERIODS", help="stop answering after this many")
    add_bus_arguments(ctl)
    return parser


def _run(args: argparse.Namespace) -> int:
    from harness.scenario import load_scenario

    if args.command == "plant":
        args.mode, args.controller, args.strategy = "realtime", "external", None
    scenario = load_scenario(args.scenario)
    options = BusOptions.from_args(args).resolved()
    if args.controller == "external":
        if args.command == "compare":
            raise HilError("compare starts each strategy's controller itself; use 'hil run --controller external'")
        if options.interface == "virtual":
            raise HilError("an external controller cannot reach a virtual bus, which lives inside this process; "
                           "use -i socketcan, udp_multicast, pcan, ...")
        strategies = [args.strategy or EXTERNAL]
    elif args.command == "run":
        if args.strategy is None:
            raise HilError("--strategy is required unless --controller external")
        strategies = [args.strategy]
    else:
        strategies = list(STRATEGIES)
    report = run_scenario(scenario, strategies, args.out, options, args.controller, args.mode,
                          progress=lambda line: print(line, file=sys.stderr, flush=True))
    print(f"{scenario.paper_table or scenario.name}: {scenario.description} ({args.mode}; ours, paper in brackets)")
    print(comparison_table(report))
    print(f"report: {args.out / 'report.md'}")
    if not report["complete"]:
        print("hil: error: some runs are incomplete; see report.md", file=sys.stderr)
        return EXIT_INCOMPLETE
    if any(result["fault"] for result in report["results"].values()):
        print("hil: error: the plant faulted; see report.md", file=sys.stderr)
        return EXIT_FAULT
    return 0


def _controller(args: argparse.Namespace) -> int:
    from harness.codec import BenchCodec
    from harness.controller_node import ControllerNode
    from harness.controllers import SpeedLoopController
    from harness.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    codec = BenchCodec()
    options = BusOptions.from_args(args).resolved()
    controller = SpeedLoopController.from_settings(args.strategy, scenario.controller)
    bus = open_bus(options, ControllerNode.frame_ids(codec))
    try:
        node = ControllerNode(bus, codec, controller, STRATEGIES[args.strategy].telemetry_id,
                              scenario.control_period_s, answer_lag_periods=args.answer_lag,
                              silent_after_periods=args.silent_after)
        print(f"hil controller: {args.strategy} on {options.interface}:{options.channel}, "
              f"period {node.period_us} us", file=sys.stderr, flush=True)
        node.serve(exit_on_stop=args.exit_on_stop)
    finally:
        bus.shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _controller(args) if args.command == "controller" else _run(args)
    except RunInterrupted as err:
        print(f"hil: {err}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except HilError as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
