"""The bench's lockstep loop against the floor of the python-can bus it runs on, side by side in one run.

Two paths, each measured both ways, repeats interleaved (a, b, a, b, ...):

* (a) in process on python-can's ``virtual`` bus;
* (b) across processes on ``udp_multicast``, inside ``scripts/netns-run``'s
  private network namespace (loopback only: nothing leaves the machine).

The bench: ``python -m harness.cli run SCENARIO --strategy conditioned -i
virtual|udp_multicast --no-rrd`` with ``PYTHONPATH=TREE`` and this checkout's
virtualenv, so the same code measures any tree; its figure is the report's
``timing.periods / timing.wall_s`` (the loop only, start-up excluded). On
``virtual`` the controller runs inline (in the bench's thread, pumped after
each frame sent), on ``udp_multicast`` in a process of its own.

The floor: the same three 8-byte frames a period and nothing else (no codec,
no plant, no log) between two python-can buses opened as the bench opens its
own (interface, channel, classic CAN, and a filter on the frames each side takes, on
``udp_multicast`` in the kernel too, ``harness.wire.udp_filter``): the
"bench" sends a ``Feedback``-id frame carrying the period's counter and waits
for the two frames that echo it (``ControllerTelemetry`` and ``Command`` ids)
before the next period. (a) both buses in one thread of a fresh process, the
"controller" bus polled with ``recv(timeout=0)`` right after each send, as
the bench pumps its inline controller; (b) an echo child process answering
the parent, both in one private namespace. Each floor run times as many
periods as the bench run before it (its ``timing.periods``), after one
untimed round trip, as the bench's START handshake is one. The bench also
sends a ``SpeedReference`` and a ``PlantStatus`` every 10 ms of scenario time
(about 3.02 frames a period at 10 kHz): its frames a period are printed.

The ratios bench / floor are taken pair by pair (each bench run against the
floor run next to it). ``--before REV`` adds an earlier commit's bench
(``git archive REV``), its runs next to the same floor runs.

    .venv/bin/python benchmarks/floor.py --repeat 5
    .venv/bin/python benchmarks/floor.py --before 1c2677f --repeat 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import can

from _common import NETNS_RUN, REPORTED_EXITS, ROOT, export_commit, spread, verdict
from harness.errors import HilError
from harness.wire.bus import BusOptions, FrameId, open_bus

SCRIPT = Path(__file__).resolve()
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
SCENARIO = "espina_table2_no_load"
STRATEGY = "conditioned"
TARGET_RATIO = 0.67            # bench / floor, on both paths (the issue)

# The ids of docs/protocol.md: the plant's Feedback, the controller's ControllerTelemetry and Command.
FEEDBACK_ID, TELEMETRY_ID, COMMAND_ID = 0x100, 0x180, 0x101
FLOOR_FRAMES_PER_PERIOD = 3.0  # Feedback out, ControllerTelemetry and Command back
UDP_CHANNEL = "239.74.163.2"   # python-can's default IPv4 group, which the bench uses too
ANSWER_TIMEOUT_S = 5.0         # the scenarios' default answer_timeout_s
ECHO_READY_TIMEOUT_S = 30.0    # for the echo child to open its bus
ECHO_POLL_S = 0.25             # how often an idle echo child looks whether its parent is still there
STOP_GRACE_S = 5.0             # SIGTERM, then this long, then SIGKILL
TIMEOUT_EXIT = 2               # the exit status of a timeout, here and in the floor's own children
CHILD_PATH = "/usr/local/bin:/usr/bin:/bin:/usr/sbin:/sbin"   # unshare and ip for netns-run; no CAN_* variables


class FloorError(HilError):
    """A measurement that could not be taken (names the command and its log)."""


class FloorTimeout(FloorError):
    """A child process or an answer that did not come in time (the child was stopped)."""


@dataclass(frozen=True)
class BusPath:
    """One of the two paths the bench runs on."""

    key: str        # "a" or "b"
    title: str
    interface: str
    issue_ratio: float   # bench / floor in the issue, measured side by side on a quiet machine

    @property
    def in_namespace(self) -> bool:
        return self.interface == "udp_multicast"


PATHS = (BusPath("a", "in process, virtual", "virtual", 0.30),
         BusPath("b", "across processes, udp_multicast", "udp_multicast", 0.41))


@dataclass(frozen=True)
class Tree:
    """A source tree whose bench is measured."""

    key: str        # "before" or "tested": names its runs' folders
    label: str
    path: Path


@dataclass(frozen=True)
class Plan:
    """What one invocation measures."""

    trees: tuple[Tree, ...]     # the earlier commit's first, if any; the tree under test last
    scenario: str
    strategy: str
    repeat: int
    timeout_s: float            # for any one child run


@dataclass(frozen=True)
class Rate:
    """One timed run: ``periods`` lockstep periods in ``wall_s``."""

    periods: int
    wall_s: float
    frames_per_period: float    # frames the bench side sent and received, a period

    @property
    def periods_per_s(self) -> float:
        return self.periods / self.wall_s


# -- child processes ---------------------------------------------------------------


def signal_group(pgid: int, sig: signal.Signals) -> None:
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:  # nobody left in the group
        pass


def stop_process_group(process: subprocess.Popen) -> None:
    """Stop the child started with ``start_new_session`` and its group (by the child's pid): SIGTERM,
    SIGKILL after STOP_GRACE_S; reaps the child; then SIGKILL to whatever it left in its group."""
    signal_group(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        signal_group(process.pid, signal.SIGKILL)
        process.wait()
    signal_group(process.pid, signal.SIGKILL)


def run_child(command: list[str], *, cwd: Path, env: dict[str, str], timeout_s: float, log_path: Path,
              ok_exits: tuple[int, ...] = (0,), timeout_exit: int | None = None) -> str:
    """Run ``command`` in a process group of its own; its stdout (its stderr goes to ``log_path``).

    The group is stopped by the child's pid on a timeout, an interrupt, and at the end (a straggler the
    child left behind). ``timeout_exit``: the child's own exit status for a timeout of its own.
    """
    shown = " ".join(str(part) for part in command)
    with log_path.open("w") as log:
        process = subprocess.Popen([str(part) for part in command], cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.PIPE, stderr=log, text=True, start_new_session=True)
        try:
            stdout, _ = process.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired as err:
            stop_process_group(process)
            raise FloorTimeout(f"{shown} still running after {timeout_s:g} s; stopped (pid {process.pid}); "
                               f"log: {log_path}") from err
        except BaseException:
            stop_process_group(process)
            raise
        signal_group(process.pid, signal.SIGKILL)  # the child has exited: this reaches only what it left behind
    if process.returncode not in ok_exits:
        lines = log_path.read_text(errors="replace").strip().splitlines()
        last = lines[-1] if lines else "no output"
        error = FloorTimeout if process.returncode == timeout_exit else FloorError
        raise error(f"{shown} exited with {process.returncode}: {last} (log: {log_path})")
    return stdout


def child_env(pythonpath: Path | None = None) -> dict[str, str]:
    """A clean environment: no CAN_* variables (python-can would read them), the tree on PYTHONPATH."""
    env = {"PATH": CHILD_PATH, "HOME": os.environ.get("HOME", "/"), "LANG": "C.UTF-8"}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return env


# -- the two measurements, from the orchestrating process ----------------------------


def measure_bench(tree: Tree, path: BusPath, plan: Plan, out_dir: Path) -> Rate:
    """One ``hil run`` of ``tree`` on ``path`` (udp_multicast inside scripts/netns-run)."""
    command = [VENV_PYTHON, "-m", "harness.cli", "run", plan.scenario, "--strategy", plan.strategy,
               "-i", path.interface, "--no-rrd", "--out", out_dir]
    if path.in_namespace:
        command = [NETNS_RUN, *command]
    out_dir.mkdir(parents=True)
    run_child(command, cwd=tree.path, env=child_env(tree.path), timeout_s=plan.timeout_s,
              log_path=out_dir / "hil.log", ok_exits=REPORTED_EXITS)
    report = json.loads((out_dir / "report.json").read_text())
    if report.get("kind", "speed_loop") != "speed_loop":
        raise FloorError(f"{plan.scenario} is a {report['kind']} scenario; the floor is the speed loop's")
    result = report["results"][plan.strategy]
    if not report["complete"] or result["fault"]:
        raise FloorError(f"the bench of {tree.label} on {path.interface} did not complete: "
                         f"{result['error'] or result['fault']} (outputs: {out_dir})")
    timing = result["timing"]
    return Rate(timing["periods"], timing["wall_s"], timing["frames_per_s"] * report["scenario"]["control_period_s"])


def measure_floor(path: BusPath, periods: int, plan: Plan, out_dir: Path) -> Rate:
    """One floor run of ``periods`` periods on ``path``, in a fresh process (udp_multicast: two, in a namespace)."""
    command = [VENV_PYTHON, SCRIPT, "--role", f"floor-{path.interface}", "--periods", str(periods)]
    if path.in_namespace:
        command = [NETNS_RUN, *command]
    out_dir.mkdir(parents=True)
    stdout = run_child(command, cwd=ROOT, env=child_env(), timeout_s=plan.timeout_s,
                       log_path=out_dir / "floor.log", timeout_exit=TIMEOUT_EXIT)
    (out_dir / "floor.json").write_text(stdout)
    result = json.loads(stdout.strip().splitlines()[-1])
    return Rate(result["periods"], result["wall_s"], FLOOR_FRAMES_PER_PERIOD)


# -- the floor itself (run as --role children) ---------------------------------------


def opened(options: BusOptions, *frame_ids: int) -> can.BusABC:
    """A bus taking these standard ids only, opened as the bench opens its own (``open_bus``:
    python-can's filters, and on udp_multicast the same filter in the kernel)."""
    return open_bus(options, [FrameId(frame_id) for frame_id in frame_ids])


def frame(frame_id: int, counter: int) -> can.Message:
    """A standard 8-byte frame carrying an 8-bit counter in its first byte."""
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes((counter, 0, 0, 0, 0, 0, 0, 0)))


def answer(bus: can.BusABC, counter: int) -> None:
    """The controller's two frames, telemetry first, echoing ``counter``."""
    bus.send(frame(TELEMETRY_ID, counter))
    bus.send(frame(COMMAND_ID, counter))


def round_trip(bench: can.BusABC, k: int, pump) -> None:
    """Period ``k``: one frame out, ``pump()``, then wait for both frames that echo its counter."""
    counter = k & 0xFF
    bench.send(frame(FEEDBACK_ID, counter))
    pump()
    telemetry = command = False
    while not (telemetry and command):
        msg = bench.recv(timeout=ANSWER_TIMEOUT_S)
        if msg is None:
            raise FloorTimeout(f"no answer to period {k} within {ANSWER_TIMEOUT_S:g} s")
        if msg.data[0] != counter:
            continue
        if msg.arbitration_id == COMMAND_ID:
            command = True
        elif msg.arbitration_id == TELEMETRY_ID:
            telemetry = True


def timed_periods(bench: can.BusABC, periods: int, pump=lambda: None) -> dict[str, float]:
    """One untimed round trip, then ``periods`` timed ones."""
    round_trip(bench, 0, pump)
    started = time.perf_counter()
    for k in range(periods):
        round_trip(bench, k, pump)
    return {"periods": periods, "wall_s": time.perf_counter() - started}


def virtual_floor(periods: int) -> dict[str, float]:
    """Two ``virtual`` buses in one thread; the controller's polled after each send (the bench's inline pump)."""
    channel = f"floor-{uuid.uuid4().hex[:12]}"
    options = BusOptions(interface="virtual", channel=channel)
    bench = opened(options, TELEMETRY_ID, COMMAND_ID)
    controller = opened(options, FEEDBACK_ID)

    def pump() -> None:
        while (msg := controller.recv(timeout=0)) is not None:
            if msg.arbitration_id == FEEDBACK_ID:
                answer(controller, msg.data[0])

    try:
        return timed_periods(bench, periods, pump)
    finally:
        controller.shutdown()
        bench.shutdown()


def require_private_namespace() -> None:
    """FloorError unless the only network interface is loopback (inside scripts/netns-run)."""
    names = [name for _, name in socket.if_nameindex()]
    if names != ["lo"]:
        raise FloorError(f"udp_multicast runs only inside scripts/netns-run; this namespace has the interfaces "
                         f"{', '.join(names)}")


def udp_bus(*frame_ids: int) -> can.BusABC:
    return opened(BusOptions(interface="udp_multicast", channel=UDP_CHANNEL), *frame_ids)


def udp_floor(periods: int) -> dict[str, float]:
    """This process times the round trips; an echo child answers; the child is stopped by pid at the end."""
    require_private_namespace()
    bench = udp_bus(TELEMETRY_ID, COMMAND_ID)
    echo = None
    try:
        echo = subprocess.Popen([sys.executable, SCRIPT, "--role", "echo-udp_multicast", "--parent-pid",
                                 str(os.getpid())], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
        with selectors.DefaultSelector() as selector:
            selector.register(echo.stdout, selectors.EVENT_READ)
            if not selector.select(timeout=ECHO_READY_TIMEOUT_S):
                raise FloorTimeout(f"the echo child (pid {echo.pid}) did not open its bus within "
                                   f"{ECHO_READY_TIMEOUT_S:g} s")
        if echo.stdout.readline().strip() != "ready":
            raise FloorError(f"the echo child (pid {echo.pid}) exited with {echo.wait()} before opening its bus")
        return timed_periods(bench, periods)
    finally:
        if echo is not None:
            echo.terminate()
            try:
                echo.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                echo.kill()
                echo.wait()
            echo.stdout.close()
        bench.shutdown()


def udp_echo(parent_pid: int) -> None:
    """Answer every Feedback-id frame with two frames until stopped, or until the parent is gone."""
    require_private_namespace()
    bus = udp_bus(FEEDBACK_ID)
    try:
        print("ready", flush=True)
        while True:
            msg = bus.recv(timeout=ECHO_POLL_S)
            if msg is None:
                if os.getppid() != parent_pid:
                    return
            elif msg.arbitration_id == FEEDBACK_ID:
                answer(bus, msg.data[0])
    finally:
        bus.shutdown()


def run_role(args: argparse.Namespace) -> int:
    """The floor's own child processes; the result is one JSON line on stdout."""
    try:
        if args.role == "floor-virtual":
            print(json.dumps(virtual_floor(args.periods)))
        elif args.role == "floor-udp_multicast":
            print(json.dumps(udp_floor(args.periods)))
        else:
            udp_echo(args.parent_pid)
    except FloorError as err:
        print(f"floor ({args.role}): {err}", file=sys.stderr)
        return TIMEOUT_EXIT if isinstance(err, FloorTimeout) else 1
    return 0


# -- orchestration and the table ---------------------------------------------------------


def machine_line() -> str:
    """What the figures were measured on (the first line printed)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    return (f"CPU {cpu}, {os.cpu_count()} cores ({usable} usable), load average {load} (1, 5, 15 min); "
            f"Python {platform.python_version()}, python-can {can.__version__}; "
            f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")


def export_before(rev: str, into: Path) -> str:
    """``git archive REV`` of this checkout into ``into``; the commit's short hash."""
    resolved = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "--short", f"{rev}^{{commit}}"],
                              capture_output=True, text=True)
    if resolved.returncode != 0:
        raise FloorError(f"--before {rev}: not a commit of {ROOT}: {resolved.stderr.strip()}")
    commit = resolved.stdout.strip()
    export_commit(commit, into)
    return commit


def check_tree(path: Path) -> None:
    if not (path / "harness" / "cli.py").is_file():
        raise FloorError(f"{path} is not a bench tree (no harness/cli.py)")


@dataclass
class Samples:
    """Every run of one invocation, in the order taken: ``bench[(tree label, path key)]``, ``floor[path key]``."""

    bench: dict[tuple[str, str], list[Rate]]
    floor: dict[str, list[Rate]]


def measure_all(plan: Plan, base: Path) -> Samples:
    """Repeats interleaved over the paths; within a path the floor run between the trees' bench runs, the
    trees' order alternating from one repeat to the next. The floor times as many periods as the first
    bench run of its repeat."""
    samples = Samples({(tree.label, path.key): [] for tree in plan.trees for path in PATHS},
                      {path.key: [] for path in PATHS})
    for rep in range(1, plan.repeat + 1):
        first, *others = plan.trees if rep % 2 else plan.trees[::-1]
        for path in PATHS:
            periods = 0
            for tree in (first, None, *others):  # None: the floor
                if tree is None:
                    rate = measure_floor(path, periods, plan, base / f"rep{rep}-{path.key}-floor")
                    samples.floor[path.key].append(rate)
                    what = "floor"
                else:
                    rate = measure_bench(tree, path, plan, base / f"rep{rep}-{path.key}-bench-{tree.key}")
                    samples.bench[tree.label, path.key].append(rate)
                    periods = periods or rate.periods
                    what = f"bench {tree.label}"
                print(f"  run {rep}/{plan.repeat} ({path.key}) {what}: {rate.periods} periods in "
                      f"{rate.wall_s:.3f} s = {rate.periods_per_s:,.0f} periods/s", flush=True)
    return samples


def cell(values: list[float], digits: int) -> str:
    med, lo, hi = spread(values)
    return f"{med:,.{digits}f} [{lo:,.{digits}f}, {hi:,.{digits}f}]"


def print_table(plan: Plan, samples: Samples) -> None:
    """The figures side by side: a column per path, a row per measurement and per ratio."""
    tested = plan.trees[-1]
    rows: list[tuple[str, list[str]]] = []
    for tree in plan.trees:
        rows.append((f"bench {tree.label}, periods/s",
                     [cell([r.periods_per_s for r in samples.bench[tree.label, p.key]], 0) for p in PATHS]))
    rows.append(("floor (python-can alone), periods/s",
                 [cell([r.periods_per_s for r in samples.floor[p.key]], 0) for p in PATHS]))
    rows.append((f"bench {tested.label}: frames a period",
                 [cell([r.frames_per_period for r in samples.bench[tested.label, p.key]], 3) + "  (floor: 3)"
                  for p in PATHS]))
    ratios: dict[tuple[str, str], list[float]] = {}
    for tree in plan.trees:
        for p in PATHS:
            ratios[tree.label, p.key] = [b.periods_per_s / f.periods_per_s
                                         for b, f in zip(samples.bench[tree.label, p.key], samples.floor[p.key])]
        rows.append((f"bench {tree.label} / floor", [cell(ratios[tree.label, p.key], 2) for p in PATHS]))
    if len(plan.trees) == 2:
        before = plan.trees[0]
        rows.append((f"bench {tested.label} / bench {before.label}", [
            cell([now.periods_per_s / then.periods_per_s
                  for now, then in zip(samples.bench[tested.label, p.key], samples.bench[before.label, p.key])], 3)
            for p in PATHS]))
    rows.append(("the issue, quiet machine: bench / floor", [f"{p.issue_ratio:.2f}" for p in PATHS]))

    print(f"\nlockstep, {plan.scenario} / {plan.strategy}, --no-rrd: {plan.repeat} runs of each, interleaved, "
          f"median [min, max]; each floor run times as many periods as the bench run before it")
    width = max(len(label) for label, _ in rows) + 2
    column = max(max(len(text) for _, cells in rows for text in cells), *(len(p.title) + 4 for p in PATHS)) + 3
    print(f"{'':{width}}" + "".join(f"{f'({p.key}) {p.title}':{column}}" for p in PATHS).rstrip())
    for label, cells in rows:
        print(f"{label:{width}}" + "".join(f"{text:{column}}" for text in cells).rstrip())
    met = ", ".join(f"({p.key}) {verdict(spread(ratios[tested.label, p.key])[0] >= TARGET_RATIO)}" for p in PATHS)
    print(f"target (the issue): bench / floor >= {TARGET_RATIO} on both; median of {tested.label}: {met}")
    print("ratios pair by pair: each bench run against the floor run next to it (same repeat, same path)")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tree", type=Path, default=ROOT,
                        help="the tree whose bench is measured (default: this checkout)")
    parser.add_argument("--before", metavar="REV", help="also measure this earlier commit's bench (git archive)")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each measurement (5)")
    parser.add_argument("--scenario", default=SCENARIO, help=f"a speed-loop scenario both trees have ({SCENARIO}); "
                                                             "the floor is the speed loop's three frames a period")
    parser.add_argument("--strategy", default=STRATEGY, help=f"the bench's strategy ({STRATEGY})")
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S",
                        help="stop any one child run after this long and exit 2 (300)")
    parser.add_argument("--out", type=Path,
                        help="keep the runs' outputs here (default: a temporary directory, removed unless a run fails)")
    parser.add_argument("--role", choices=("floor-virtual", "floor-udp_multicast", "echo-udp_multicast"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--periods", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    return args


def measure_and_print(args: argparse.Namespace, base: Path) -> None:
    """Every run of the invocation into ``base``, then the table."""
    if not VENV_PYTHON.is_file():
        raise FloorError(f"no virtualenv at {VENV_PYTHON}: run ./scripts/bootstrap")
    tree_path = args.tree.resolve()
    check_tree(tree_path)
    tested = Tree("tested", "this checkout" if tree_path == ROOT else str(tree_path), tree_path)
    with tempfile.TemporaryDirectory(prefix="bench-floor-before-") as tmp:
        trees: tuple[Tree, ...] = (tested,)
        if args.before:
            trees = (Tree("before", f"{export_before(args.before, Path(tmp))} (before)", Path(tmp)), tested)
        plan = Plan(trees, args.scenario, args.strategy, args.repeat, args.timeout)
        samples = measure_all(plan, base)
    print_table(plan, samples)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.role:
        return run_role(args)
    print(machine_line(), flush=True)
    started = time.perf_counter()
    base = args.out.resolve() if args.out else Path(tempfile.mkdtemp(prefix="bench-floor-runs-"))
    base.mkdir(parents=True, exist_ok=True)
    kept = "" if args.out else f" (the runs' outputs are kept in {base})"
    try:
        measure_and_print(args, base)
    except FloorTimeout as err:
        print(f"floor: timeout: {err}{kept}", file=sys.stderr)
        return TIMEOUT_EXIT
    except FloorError as err:
        print(f"floor: error: {err}{kept}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"floor: interrupted; every child process was stopped{kept}", file=sys.stderr)
        return 130
    if not args.out:
        shutil.rmtree(base)
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg())
    print(f"took {time.perf_counter() - started:.0f} s; load average now {load} (1, 5, 15 min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
