"""Where a lockstep period goes across processes: the bench against the floor of its bus, segment by segment.

One bench run (``hil run SCENARIO --strategy conditioned -i udp_multicast
--no-rrd``, controller in its own process) and one floor run of as many
periods (``floor.py``'s: three 8-byte frames a period between two python-can
buses, an echo child answering), one after the other, both inside
``scripts/netns-run``'s private namespace (loopback only). In every process of
both, a ``sitecustomize`` module (written to a temporary folder put first on
``PYTHONPATH``) wraps python-can's ``UdpMulticastBus.send`` and
``._recv_internal``: a ``time.perf_counter`` stamp (CLOCK_MONOTONIC, one clock
for every process of the machine) as each send begins and ends, as each receive
begins, and as each frame has been received. Each process writes its stamps as
it exits (the floor's echo child, stopped with SIGTERM, through ``sys.exit``); nothing else in the runs changes (a stamp costs well under 1 us).

Per period, after the first ``--skip`` (2000): the plant's side sends Feedback
(0x100), the controller's side answers ControllerTelemetry (0x180) then Command
(0x101). The segments printed, median and mean in us, bench beside floor:

* plant: sendto Feedback; after it, busy until it waits for the answer
  (receiving its own Feedback back, as udp_multicast returns each frame to its
  sender, is part of that);
* Feedback on the wire: from the plant's send beginning to the controller having it;
* controller: from Feedback to beginning to send; sendto ControllerTelemetry;
  sendto Command;
* the answer on the wire: from the telemetry's send end to the plant having it;
  the plant from telemetry to Command in hand; from Command to the next Feedback's send;
* how often the plant was still busy when the telemetry had been sent (then the
  plant's side is the critical path of that period, else the controller's).

    .venv/bin/python benchmarks/critical_path.py    # ~10 s; --tree DIR, --scenario, --skip, --timeout S, --out DIR
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

from floor import (NETNS_RUN, ROOT, SCRIPT, STRATEGY, TIMEOUT_EXIT, VENV_PYTHON, FloorError, child_env,
                   machine_line, run_child)

FEEDBACK, TELEMETRY, COMMAND = "100", "180", "101"  # the ids of docs/protocol.md, in hex as the stamps name them

SITECUSTOMIZE = '''
import atexit, os, sys, time
_argv = " ".join(sys.argv)
_role = ("controller" if " controller " in f" {_argv} " else "echo" if "echo-udp_multicast" in _argv
         else "floor" if "floor-udp_multicast" in _argv else "bench" if " run " in f" {_argv} " else None)
if _role is not None:
    from can.interfaces.udp_multicast import bus as _udp
    _stamps, _now = [], time.perf_counter
    _send, _recv = _udp.UdpMulticastBus.send, _udp.UdpMulticastBus._recv_internal

    def send(self, msg, timeout=None):
        _stamps.append(("s%xb" % msg.arbitration_id, _now()))
        _send(self, msg, timeout)
        _stamps.append(("s%xe" % msg.arbitration_id, _now()))

    def _recv_internal(self, timeout):
        _stamps.append(("w", _now()))
        msg, filtered = _recv(self, timeout)
        if msg is not None:
            _stamps.append(("r%x" % msg.arbitration_id, _now()))
        return msg, filtered

    def _dump():
        with open(os.path.join(os.environ["CRITICAL_PATH_OUT"], f"{_role}.txt"), "w") as out:
            out.writelines(f"{name} {t!r}\\n" for name, t in _stamps)

    _udp.UdpMulticastBus.send, _udp.UdpMulticastBus._recv_internal = send, _recv_internal
    atexit.register(_dump)
    if _role == "echo":  # the floor stops its echo child with SIGTERM: exit through atexit instead
        import signal
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
'''

SEGMENTS = (
    "plant: sendto Feedback",
    "plant: busy after the send, until it waits",
    "Feedback: send begins -> controller has it",
    "controller: Feedback -> its first send begins",
    "controller: sendto ControllerTelemetry",
    "controller: sendto Command",
    "telemetry sent -> plant has it",
    "plant: telemetry -> Command in hand",
    "plant: Command -> next Feedback send begins",
    "period",
)


def read_stamps(path: Path) -> list[tuple[str, float]]:
    if not path.is_file():
        raise FloorError(f"no stamps in {path}: did the process exit normally? (see the logs beside it)")
    return [(name, float(t)) for name, t in (line.split() for line in path.read_text().splitlines())]


def plant_periods(stamps: list[tuple[str, float]]) -> list[dict[str, float]]:
    """One dict a Feedback sent: its send, the plant's own copy back, the wait before the telemetry, the answer."""
    periods: list[dict[str, float]] = []
    waited = None
    for name, t in stamps:
        if name == f"s{FEEDBACK}b":
            periods.append({"send": t})
        elif not periods:
            continue
        elif name == "w":
            waited = t
        else:
            period = periods[-1]
            key = {f"s{FEEDBACK}e": "sent", f"r{TELEMETRY}": "telemetry", f"r{COMMAND}": "command"}.get(name)
            if key and key not in period:
                period[key] = t
                if key == "telemetry":
                    period["waits"] = waited
    return periods


def controller_periods(stamps: list[tuple[str, float]]) -> list[dict[str, float]]:
    """One dict a Feedback received: then the two sends that answer it."""
    periods: list[dict[str, float]] = []
    names = {f"s{TELEMETRY}b": "telemetry_begins", f"s{TELEMETRY}e": "telemetry_sent",
             f"s{COMMAND}b": "command_begins", f"s{COMMAND}e": "command_sent"}
    for name, t in stamps:
        if name == f"r{FEEDBACK}":
            periods.append({"feedback": t})
        elif periods and name in names and names[name] not in periods[-1]:
            periods[-1][names[name]] = t
    return periods


def segments(plant: list[dict[str, float]], controller: list[dict[str, float]], skip: int) -> dict[str, list[float]]:
    """The periods both sides saw whole, from the ``skip``-th on, matched by order (lockstep: one answer a Feedback)."""
    found: dict[str, list[float]] = defaultdict(list)
    plant_busy = 0
    # The plant's last periods: the handshake's frames come before the first, the run's last is unanswered.
    for p, c, following in zip(plant[skip:], controller[skip:], plant[skip + 1:]):
        if len(p) < 5 or len(c) < 5:
            continue
        values = (p["sent"] - p["send"], p["waits"] - p["sent"], c["feedback"] - p["send"],
                  c["telemetry_begins"] - c["feedback"], c["telemetry_sent"] - c["telemetry_begins"],
                  c["command_sent"] - c["command_begins"], p["telemetry"] - c["telemetry_sent"],
                  p["command"] - p["telemetry"], following["send"] - p["command"], following["send"] - p["send"])
        for name, value in zip(SEGMENTS, values):
            found[name].append(value * 1e6)
        plant_busy += p["waits"] > c["telemetry_sent"]
    found["plant still busy when the telemetry was sent"] = [100.0 * plant_busy / max(len(found["period"]), 1)]
    return found


def run_instrumented(command: list, cwd: Path, pythonpath: str, stamps_dir: Path, timeout_s: float) -> str:
    stamps_dir.mkdir(parents=True)
    env = child_env()
    env.update(PYTHONPATH=pythonpath, CRITICAL_PATH_OUT=str(stamps_dir))
    return run_child([NETNS_RUN, *command], cwd=cwd, env=env, timeout_s=timeout_s,
                     log_path=stamps_dir / "log.txt", ok_exits=(0,), timeout_exit=TIMEOUT_EXIT)


def measure(tree: Path, scenario: str, skip: int, timeout_s: float, base: Path) -> dict[str, dict[str, list[float]]]:
    hook = base / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(SITECUSTOMIZE)
    bench_dir = base / "bench"
    run_instrumented([VENV_PYTHON, "-m", "harness.cli", "run", scenario, "--strategy", STRATEGY,
                      "-i", "udp_multicast", "--no-rrd", "--out", bench_dir / "run"],
                     tree, f"{hook}:{tree}", bench_dir, timeout_s)
    periods = json.loads((bench_dir / "run" / "report.json").read_text())["results"][STRATEGY]["timing"]["periods"]
    if periods <= skip + 10:
        raise FloorError(f"{scenario} has {periods} periods: fewer than --skip {skip} + 10")
    floor_dir = base / "floor"
    run_instrumented([VENV_PYTHON, SCRIPT, "--role", "floor-udp_multicast", "--periods", str(periods)],
                     ROOT, str(hook), floor_dir, timeout_s)
    return {
        "bench": segments(plant_periods(read_stamps(bench_dir / "bench.txt")),
                          controller_periods(read_stamps(bench_dir / "controller.txt")), skip),
        "floor": segments(plant_periods(read_stamps(floor_dir / "floor.txt")),
                          controller_periods(read_stamps(floor_dir / "echo.txt")), skip),
    }


def print_table(tree: Path, scenario: str, found: dict[str, dict[str, list[float]]]) -> None:
    print(f"\nlockstep across processes on udp_multicast, {scenario} / {STRATEGY}, the bench of {tree}: "
          f"{len(found['bench']['period'])} periods of the bench, {len(found['floor']['period'])} of the floor; us")
    print(f"{'':46s} {'bench median':>12s} {'mean':>8s}   {'floor median':>12s} {'mean':>8s}")
    for name in SEGMENTS:
        bench, floor = found["bench"][name], found["floor"][name]
        print(f"{name:46s} {statistics.median(bench):12.1f} {statistics.fmean(bench):8.1f}   "
              f"{statistics.median(floor):12.1f} {statistics.fmean(floor):8.1f}")
    busy = "plant still busy when the telemetry was sent"
    print(f"{busy + ', % of periods':46s} {found['bench'][busy][0]:12.0f} {'':8s}   {found['floor'][busy][0]:12.0f}")
    ratio = statistics.fmean(found["floor"]["period"]) / statistics.fmean(found["bench"]["period"])
    print(f"bench / floor in periods per second (mean periods): {ratio:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="espina_table2_no_load", help="a speed-loop scenario (espina_table2_no_load)")
    parser.add_argument("--skip", type=int, default=2000, help="periods left out at the start (2000)")
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S", help="for each run (300)")
    parser.add_argument("--tree", type=Path, default=ROOT,
                        help="the bench's source tree (this checkout; a `git archive` of another commit works too)")
    parser.add_argument("--out", type=Path, help="keep the runs and their stamps here")
    args = parser.parse_args(argv)
    if args.skip < 0:
        parser.error("--skip must be at least 0")
    if args.out and args.out.exists() and (not args.out.is_dir() or any(args.out.iterdir())):
        parser.error(f"--out {args.out}: not an empty folder")
    print(machine_line(), flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-critical-path-") as tmp:
        base = args.out.resolve() if args.out else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        try:
            found = measure(args.tree.resolve(), args.scenario, args.skip, args.timeout, base)
        except FloorError as err:
            print(f"critical_path: error: {err}", file=sys.stderr)
            return 1
    print_table(args.tree.resolve(), args.scenario, found)
    return 0


if __name__ == "__main__":
    sys.exit(main())
