"""Nothing lost on any stop (issue 11, item 5), with real processes, real signals and real files.

SIGTERM, SIGHUP and a second Ctrl-C take the first Ctrl-C's path: STOP sent, the frame log and the trace
so far written, the .rrd closed with its footer (rerun's own reader says so), report.json marked incomplete
with the reason. No child process (the controller process, the frame-log writer, the rerun recorder, the
rerun binary serving a viewer) outlives the bench, even a bench killed with SIGKILL, alone or with its
whole process group; a signal to the group never reaches the children before the bench has closed them;
no shared memory block or semaphore the bench mapped is left in /dev/shm (checked by inode: other runs on
this machine make their own). A controller process slow to start is waited for before the START
handshake's timeout starts. What the bench does on each kind of stop is in docs/design.md, "Stops".
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
import rerun as rr
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from harness.bench import UNFINISHED

from conftest import NETNS_RUN, ROOT

FEEDBACK_ID = 0x100  # the speed loop's Feedback (dbc/hil_bench.dbc)
SHARED_MEMORY = Path("/dev/shm")
EXIT_INTERRUPTED = 130
BLF_HEADER_BYTES = 144  # python-can's BLF writer writes its header first, its containers as they fill


@dataclass(frozen=True)
class Child:
    """A descendant of the bench, seen while the bench ran: its pid, command line and a pidfd to wait on."""

    pid: int
    command: str
    pidfd: int | None  # None: gone already


def _processes() -> dict[int, tuple[int, str]]:
    """Every process of this machine: pid -> (parent pid, command line)."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rpartition(")")[2].split()[1])
            command = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError):  # gone meanwhile
            continue
        found[int(stat.parent.name)] = (parent, command)
    return found


class Bench:
    """``hil ARGS`` in a session of its own (its process group is its pid), its stderr read line by line:
    the run's events."""

    def __init__(self, args: list[str], wrapper: list[str] | None = None, env: dict[str, str] | None = None) -> None:
        self.process = subprocess.Popen(
            [*(wrapper or []), sys.executable, "-m", "harness.cli", *args], stderr=subprocess.PIPE,
            stdout=subprocess.DEVNULL, text=True, cwd=ROOT, start_new_session=True,
            env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
        self.lines: list[str] = []
        self.children: list[Child] = []
        self.shared_memory: set[int] = set()

    def wait_for_line(self, prefix: str) -> None:
        """Read stderr until a line starts with ``prefix``."""
        for line in self.process.stderr:
            self.lines.append(line)
            if line.startswith(prefix):
                return
        pytest.fail(f"the bench ended before a line {prefix!r}:\n{''.join(self.lines)}")

    def next_line(self) -> None:
        line = self.process.stderr.readline()
        self.lines.append(line)

    def wait_for_children(self, spawned: int) -> None:
        """Until ``spawned`` multiprocessing children (the frame-log writer, then the recorder) exist."""
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not self.ended_within(0.005):
            if len([c for c in self.descendants() if "spawn_main" in c[1]]) >= spawned:
                return
        pytest.fail(f"the bench never had {spawned} spawned children:\n{''.join(self.lines)}")

    def ended_within(self, timeout_s: float) -> bool:
        """Wait for the bench to end, at most ``timeout_s``: between two looks at what has no event of its
        own (a process appearing in /proc, a file growing), and over at once if the bench ends."""
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return False
        return True

    def descendants(self) -> list[tuple[int, str]]:
        processes = _processes()
        found, parents = [], {self.process.pid}
        while parents:
            children = [(pid, command) for pid, (parent, command) in processes.items() if parent in parents]
            found += children
            parents = {pid for pid, _ in children}
        return found

    def look(self) -> None:
        """Note the bench's children and the shared memory they and the bench map, before a stop."""
        for pid, command in self.descendants():
            try:
                pidfd = os.pidfd_open(pid)
            except ProcessLookupError:
                pidfd = None
            self.children.append(Child(pid, command, pidfd))
        for pid in [self.process.pid, *(c.pid for c in self.children)]:
            try:
                maps = Path(f"/proc/{pid}/maps").read_text()
            except OSError:
                continue
            self.shared_memory |= {int(line.split()[4]) for line in maps.splitlines() if " /dev/shm/" in line}

    def send(self, signum: int, group: bool = False) -> None:
        if group:
            os.killpg(self.process.pid, signum)
        else:
            self.process.send_signal(signum)

    def finish(self, timeout_s: float = 180) -> tuple[int, str]:
        """Its exit status and its stderr, once it and every child noted by :meth:`look` have ended."""
        try:
            rest = self.process.communicate(timeout=timeout_s)[1]
        finally:
            if self.process.poll() is None:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        stderr = "".join(self.lines) + rest
        left = self._children_left(timeout_s)
        assert not left, f"children outlived the bench: {left}\n{stderr}"
        return self.process.returncode, stderr

    def _children_left(self, timeout_s: float) -> list[Child]:
        """The children still running ``timeout_s`` after the bench ended (each waited on by its pidfd)."""
        waiting = [c for c in self.children if c.pidfd is not None]
        deadline = time.monotonic() + timeout_s
        while waiting and (remaining := deadline - time.monotonic()) > 0:
            ended, _, _ = select.select([c.pidfd for c in waiting], [], [], remaining)
            waiting = [c for c in waiting if c.pidfd not in ended]
        for child in self.children:
            if child.pidfd is not None:
                os.close(child.pidfd)
        return waiting

    def leaked_shared_memory(self) -> list[str]:
        """What the bench had mapped from /dev/shm and is still there."""
        left = []
        for entry in SHARED_MEMORY.iterdir():
            try:
                if entry.stat().st_ino in self.shared_memory:
                    left.append(entry.name)
            except FileNotFoundError:  # another run's, gone meanwhile
                pass
        return left


def recorded_speed_rows(rrd: Path, strategy: str) -> int:
    """The rows of ``strategy``'s speed in the recording, read with rerun's reader; it fails on a file
    without its footer (rerun warns that it has none) or cut short."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "RRD file has no footer/manifest"
        reader = rr.chunk.RrdReader(rrd)
    rows = 0
    for chunk in reader.stream():
        if not chunk.is_static and str(chunk.entity_path) == f"/{strategy}/plant/speed":
            rows += chunk.to_record_batch().num_rows
    return rows


def assert_nothing_lost(out: Path, reason: str) -> dict:
    """report.json marked incomplete with ``reason`` (its start); each run's trace, frame log and recording
    readable and consistent with one another. Returns the report."""
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False
    assert report["stopped"].startswith(reason), report["stopped"]
    for strategy, result in report["results"].items():
        ticks = len((out / f"trace_{strategy}.csv").read_text().splitlines()) - 1
        frames = list(can.LogReader(str(out / f"frames_{strategy}.blf")))
        assert len(frames) == result["timing"]["frames_logged"]
        feedback = sum(f.arbitration_id == FEEDBACK_ID for f in frames)
        assert feedback in (ticks, ticks + 1), (strategy, feedback, ticks)  # a stop may come before tick 0 is in
        if result["complete"]:
            assert ticks == round(report["scenario"]["duration_s"] / report["scenario"]["control_period_s"]) + 1
        assert recorded_speed_rows(out / "trace.rrd", strategy) == ticks
        assert not (out / f".trace_{strategy}").exists()
    return report


#: the scenario of a long run: 50,001 ticks, a stop lands mid-run
LONG_RUN = ["espina_table2_no_load", "--set", "scenario.duration_s=5.0"]


@pytest.mark.bus
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_keep_everything_like_ctrl_c(tmp_path, signum):
    out = tmp_path / "out"
    bench = Bench(["run", *LONG_RUN, "--strategy", "tracking", "--out", str(out)])
    bench.wait_for_line("espina_table2_no_load / tracking: running")
    bench.look()
    bench.send(signum)
    returncode, stderr = bench.finish()
    assert returncode == EXIT_INTERRUPTED, stderr
    assert "Traceback" not in stderr
    name = signal.Signals(signum).name
    report = assert_nothing_lost(out, f"interrupted (signal {name})")
    assert report["results"]["tracking"]["error"] == f"interrupted (signal {name})"
    assert f"- complete: **no**; stopped: interrupted (signal {name})\n" in (out / "report.md").read_text()
    assert bench.leaked_shared_memory() == []


@pytest.mark.bus
def test_two_ctrl_c_in_a_row_keep_the_run(tmp_path):
    """The second Ctrl-C once cut the first one's clean-up short: a report with empty results."""
    out = tmp_path / "out"
    bench = Bench(["run", *LONG_RUN, "--strategy", "tracking", "--out", str(out)])
    bench.wait_for_line("espina_table2_no_load / tracking: running")
    bench.look()
    bench.send(signal.SIGINT)
    bench.send(signal.SIGINT)
    bench.next_line()  # the first one's INCOMPLETE line: the run's files are written, the report is next
    bench.send(signal.SIGINT)
    returncode, stderr = bench.finish()
    assert returncode == EXIT_INTERRUPTED and "Traceback" not in stderr, stderr
    report = assert_nothing_lost(out, "interrupted by the user")
    assert list(report["results"]) == ["tracking"]
    assert bench.leaked_shared_memory() == []


@pytest.mark.bus
def test_a_sigterm_while_the_recorder_starts_stops_it_too(tmp_path):
    """It once left the recorder orphaned, deadlocked on an Event the bench held."""
    out = tmp_path / "out"
    bench = Bench(["run", *LONG_RUN, "--strategy", "tracking", "--out", str(out)])
    bench.wait_for_children(spawned=2)  # the frame-log writer, then the recorder, importing rerun
    bench.look()
    bench.send(signal.SIGTERM)
    returncode, stderr = bench.finish()
    assert returncode == EXIT_INTERRUPTED and "Traceback" not in stderr, stderr
    report = assert_nothing_lost(out, "interrupted (signal SIGTERM)")
    assert len([c for c in bench.children if "spawn_main" in c.command]) == 2
    assert bench.leaked_shared_memory() == []
    assert report["results"] == {}
    if (out / "trace.rrd").exists():  # the recorder had opened its file: it was closed with its footer
        assert recorded_speed_rows(out / "trace.rrd", "tracking") == 0


@pytest.mark.multiprocess
def test_a_sigterm_to_the_whole_process_group_lets_the_bench_close_its_children(namespace, tmp_path):
    """``kill -- -PGID`` (timeout, systemd, CI): the controller process still gets STOP and leaves on it,
    the BLF and the .rrd are complete. It once left a 0-byte BLF and an .rrd without a footer."""
    out = tmp_path / "out"
    bench = Bench(["run", *LONG_RUN, "--strategy", "conditioned", "-i", "udp_multicast", "--out", str(out)],
                  wrapper=[str(NETNS_RUN)])
    bench.wait_for_line("espina_table2_no_load / conditioned: running")
    bench.look()
    bench.send(signal.SIGTERM, group=True)
    returncode, stderr = bench.finish()
    assert returncode == EXIT_INTERRUPTED and "Traceback" not in stderr, stderr
    assert_nothing_lost(out, "interrupted (signal SIGTERM)")
    controller = [c for c in bench.children if "harness.cli controller" in c.command]
    assert len(controller) == 1
    log = (out / "controller_conditioned.log").read_text().splitlines()
    assert len(log) == 1 and log[0].startswith("hil controller: conditioned on udp_multicast"), log  # left on STOP
    assert bench.leaked_shared_memory() == []


@pytest.mark.multiprocess
@pytest.mark.parametrize("group", [False, True], ids=["the bench", "its process group"])
def test_sigkill_leaves_no_child_no_shared_memory_and_readable_files(namespace, tmp_path, group):
    """A SIGKILL cannot be handled: the bench writes nothing more. Its children end with it (the controller
    by its parent-death signal, the writer and the recorder once their parent's pipe closes), and they
    finish their files first: the BLF and the .rrd read back whole. The report is the one written before the
    runs, marked unfinished; the shared memory goes (multiprocessing's resource tracker unlinks it, or, with
    the whole group killed, the tracker with it, the children)."""
    out = tmp_path / "out"
    bench = Bench(["run", *LONG_RUN, "--strategy", "conditioned", "-i", "udp_multicast", "--out", str(out)],
                  wrapper=[str(NETNS_RUN)])
    bench.wait_for_line("espina_table2_no_load / conditioned: running")
    blf = out / "frames_conditioned.blf"
    while blf.stat().st_size <= BLF_HEADER_BYTES and not bench.ended_within(0.01):
        pass  # until the writer's first container is in the file
    bench.look()
    assert len(bench.children) >= 3 and any("harness.cli controller" in c.command for c in bench.children)
    bench.send(signal.SIGKILL, group=group)
    returncode, _ = bench.finish()
    assert returncode == -signal.SIGKILL
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is False and report["stopped"] == UNFINISHED and report["results"] == {}
    feedback = sum(f.arbitration_id == FEEDBACK_ID for f in can.LogReader(str(blf)))
    rows = recorded_speed_rows(out / "trace.rrd", "conditioned")  # the trace's rows when the bench died
    assert feedback > 0 and abs(rows - feedback) <= 1, (rows, feedback)
    assert bench.leaked_shared_memory() == []


@pytest.mark.multiprocess
def test_a_web_viewer_stays_open_until_ctrl_c_then_closes_with_the_bench(namespace, tmp_path):
    """``--serve-web`` (the rerun binary, headless; in a network namespace, so its ports are its own): after
    the runs the bench waits while the viewer shows the recording; Ctrl-C ends both, and the run is kept."""
    out = tmp_path / "out"
    bench = Bench(["run", "espina_table2_no_load", "--set", "scenario.duration_s=0.05", "--strategy", "clamp",
                   "--serve-web", "--out", str(out)], wrapper=[str(NETNS_RUN)])
    bench.wait_for_line("hil: the rerun viewer")
    bench.look()
    assert any("--serve-web" in c.command for c in bench.children)
    bench.send(signal.SIGINT)
    returncode, stderr = bench.finish()
    assert returncode == 0 and "Traceback" not in stderr, stderr
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] is True and report["stopped"] is None
    assert recorded_speed_rows(out / "trace.rrd", "clamp") == 501


@pytest.mark.multiprocess
def test_a_killed_bench_takes_its_web_viewer_with_it(namespace, tmp_path):
    out = tmp_path / "out"
    bench = Bench(["run", *LONG_RUN, "--strategy", "clamp", "--serve-web", "--out", str(out)], wrapper=[str(NETNS_RUN)])
    bench.wait_for_line("espina_table2_no_load / clamp: running")
    bench.look()
    assert any("--serve-web" in c.command for c in bench.children)
    bench.send(signal.SIGKILL)
    returncode, _ = bench.finish()  # every child noted, the viewer's server included, has ended
    assert returncode == -signal.SIGKILL
    assert bench.leaked_shared_memory() == []


SLOW_START = """
import os, sys
if "controller" in sys.orig_argv:  # only the controller process the bench starts
    if os.environ.get("HIL_TEST_CONTROLLER") == "slow":
        with open(os.environ["HIL_TEST_HOLD"]) as hold:  # a FIFO: held until the test writes to it
            hold.read()
    elif os.environ.get("HIL_TEST_CONTROLLER") == "dead":
        os._exit(7)
"""


def _controller_starting(tmp_path: Path, how: str) -> dict[str, str]:
    """The environment of a bench whose controller process is held as it starts (until the test writes to
    the FIFO ``tmp_path / "hold"``), or dies as it starts."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SLOW_START)
    hold = tmp_path / "hold"
    os.mkfifo(hold)
    return {"PYTHONPATH": f"{ROOT}{os.pathsep}{site}", "HIL_TEST_CONTROLLER": how, "HIL_TEST_HOLD": str(hold)}


@pytest.mark.multiprocess
def test_the_bench_waits_for_a_slow_controller_process_before_the_start_handshake(namespace, tmp_path):
    """The vcan lane failed twice with "no controller acknowledged BenchControl START within 30 s" when the
    guest was slow to start Python: the handshake's timeout now starts once the controller says its bus is
    open. Here the controller is held as it starts: the bench is still waiting 3 s later, six times the
    scenario's startup_timeout_s (it would have ended with that error), and the run goes on once released."""
    out = tmp_path / "out"
    bench = Bench(["run", "espina_table2_no_load", "--set", "scenario.duration_s=0.02", "--set",
                   "scenario.startup_timeout_s=0.5", "--strategy", "conditioned", "-i", "udp_multicast", "--no-rrd",
                   "--out", str(out)], wrapper=[str(NETNS_RUN)], env=_controller_starting(tmp_path, "slow"))
    assert not bench.ended_within(3.0), "".join(bench.lines)
    with (tmp_path / "hold").open("w") as hold:  # the controller process goes on
        hold.write("go")
    returncode, stderr = bench.finish()
    assert returncode == 0, stderr
    assert json.loads((out / "report.json").read_text())["results"]["conditioned"]["complete"] is True


@pytest.mark.multiprocess
def test_a_controller_process_that_dies_as_it_starts_is_an_error_at_once(namespace, tmp_path):
    out = tmp_path / "out"
    bench = Bench(["run", "espina_table2_no_load", "--set", "scenario.duration_s=0.02", "--strategy", "conditioned",
                   "-i", "udp_multicast", "--no-rrd", "--out", str(out)],
                  wrapper=[str(NETNS_RUN)], env=_controller_starting(tmp_path, "dead"))
    returncode, stderr = bench.finish()
    assert returncode == 3, stderr
    error = json.loads((out / "report.json").read_text())["results"]["conditioned"]["error"]
    assert "the controller process" in error and "exited with code 7" in error, error


@pytest.mark.bus
def test_debug_shows_the_traceback_instead_of_one_line(tmp_path):
    """``hil --debug``: the error's traceback, the same exit status."""
    args = ["run", "no_such_scenario", "--strategy", "clamp", "--out", str(tmp_path / "out")]
    plain, debug = Bench(args).finish(), Bench(["--debug", *args]).finish()
    assert plain[0] == debug[0] == 2
    assert "Traceback" not in plain[1] and plain[1].startswith("hil: error: ")
    assert "Traceback (most recent call last)" in debug[1] and "ScenarioError" in debug[1]


#: The events of a compare's run a stop may come at: the frame-log writer started (the bench is starting
#: its processes), the first strategy running, the first strategy over, the second running.
EVENTS = ("writer", "none: running", "none: ok", "clamp: running")
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@pytest.mark.bus
@settings(max_examples=8, deadline=None, database=None, derandomize=True, phases=(Phase.explicit, Phase.generate),
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(event=st.sampled_from(EVENTS),
       stops=st.lists(st.tuples(st.sampled_from(SIGNALS), st.booleans(), st.booleans()), min_size=1, max_size=3))
def test_any_sequence_of_stops_loses_nothing(tmp_path_factory, event, stops):
    """Property: one to three stop signals (SIGINT, SIGTERM, SIGHUP; each to the bench or to its process
    group), the first at an event of a ``hil compare`` (:data:`EVENTS`), each next one at once or at the
    bench's next stderr line. Each example is a bench process of its own: 8 examples (about a minute here, at a
    load of 2-4), and no shrinking (a failing example is reported as it was found: shrinking took minutes).
    Whatever the sequence: exit 130, report.json marked incomplete with the first stop's reason, every run's
    trace, BLF and recording readable and consistent, no child left, nothing left in /dev/shm."""
    out = tmp_path_factory.mktemp("stops") / "out"
    # 1 s: 10,001 ticks a strategy
    bench = Bench(["compare", "espina_table2_no_load", "--set", "scenario.duration_s=1.0", "--out", str(out)])
    if event == "writer":
        bench.wait_for_children(spawned=1)
    else:
        bench.wait_for_line(f"espina_table2_no_load / {event}")
    bench.look()
    for i, (signum, group, at_next_line) in enumerate(stops):
        if i and at_next_line and bench.process.poll() is None:
            bench.next_line()
        bench.send(signum, group)
    returncode, stderr = bench.finish()
    assert returncode == EXIT_INTERRUPTED and "Traceback" not in stderr, stderr
    # Signals sent together are taken in the kernel's order (the lowest number first), not the sending order:
    # the reason is any of those sent with the first one.
    together = [stops[0][0]]
    for signum, _, at_next_line in stops[1:]:
        if at_next_line:
            break
        together.append(signum)
    report = assert_nothing_lost(out, "interrupted")
    assert report["stopped"] in {_reason(signum) for signum in together}, (report["stopped"], together)
    assert bench.leaked_shared_memory() == []


def _reason(signum: int) -> str:
    """The report's "stopped" when this signal stopped the bench."""
    if signum == signal.SIGINT:
        return "interrupted by the user"
    return f"interrupted (signal {signal.Signals(signum).name})"


def test_a_stop_that_lands_in_a_finalizer_is_delivered_again():
    """Found by the property test above (when its examples were random): a SIGHUP that landed in python-can's
    ``BusABC.__del__`` raised its KeyboardInterrupt there, Python swallowed it ("Exception ignored in"), and
    the run went on to exit 0. The signal is now sent again once the finalizer has returned."""
    import sys
    import threading

    from harness.lifeline import StopHandlers

    stops = StopHandlers()
    saved = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    stops.install()
    try:
        class Finalized:
            def __del__(self):
                stops(signal.SIGHUP, sys._getframe())  # what the interpreter does when the signal lands here

        with pytest.raises(KeyboardInterrupt, match="signal SIGHUP"):
            Finalized()  # its __del__ runs here, and does not raise
            threading.Event().wait(30)  # the signal sent again ends this wait
        assert stops.first == "SIGHUP"
    finally:
        assert stops.settle() is None  # raised: nothing left unraised
        for signum, handler in saved.items():
            signal.signal(signum, handler)


def test_the_first_stop_is_the_reason_though_it_landed_in_a_finalizer():
    """Found by the property test above (CI, 2026-12-23): SIGINT and SIGTERM sent together both landed in
    python-can's ``BusABC.__del__`` (the clock's collection at a run's start); a SIGHUP a moment later was
    raised first and became the reason. The first stop is the reason, whenever it is raised."""
    import sys

    from harness.lifeline import StopHandlers

    stops = StopHandlers()
    saved = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    stops.install()
    try:
        class Finalized:
            def __del__(self):  # what the interpreter does when both land here
                stops(signal.SIGINT, sys._getframe())
                stops(signal.SIGTERM, sys._getframe())

        with pytest.raises(KeyboardInterrupt) as raised:
            Finalized()
            stops(signal.SIGHUP, sys._getframe())  # the next stop, outside the finalizer: raises the first's
        assert str(raised.value) == "" and stops.first == "SIGINT"  # Ctrl-C's own: "interrupted by the user"
    finally:
        assert stops.settle() is None  # its resender ends (one it sent meanwhile was only noted)
        for signum, handler in saved.items():
            signal.signal(signum, handler)


def test_a_stop_noted_in_a_finalizer_at_a_block_s_end_is_raised_as_the_block_ends():
    """A stop that lands in a finalizer as :func:`harness.lifeline.stops_raised`'s block ends (before its resend
    comes) is not lost: the block raises it, and leaves no resender behind with the program's own handlers."""
    import sys
    import threading

    from harness.lifeline import stops_raised

    with pytest.raises(KeyboardInterrupt, match="signal SIGTERM"):
        with stops_raised():
            stops = signal.getsignal(signal.SIGTERM)

            class Finalized:
                def __del__(self):
                    stops(signal.SIGTERM, sys._getframe())

            Finalized()
    assert not any(thread.name == "hil-stop-resend" for thread in threading.enumerate())
