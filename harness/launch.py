"""Starting and stopping the reference controller the bench runs against.

The node is the scenario's kind's (``LoopKind.make_node``):

* ``inline``: the node on its own python-can bus object in
  this process, run in the bench's own thread: the bench pumps it after every
  frame it sends. The same frames through the same ``virtual`` bus as a
  thread, without thread switches: the lockstep default on ``virtual``;
* ``thread``: the node in a thread of this process (the realtime default on
  ``virtual``: a realtime controller must run beside the plant's clock);
* ``process``: ``hil controller`` as a child process on the same bus options
  (any other interface), waited for until its bus is open; stopped by STOP, then by pid, and never
  left behind;
* ``external``: nothing is started: someone else's controller is on the bus.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from harness.controllers.interface import law_bytes
from harness.errors import ControllerError, InputError
from harness.kinds import kind_of
from harness.loop.node import NodeBase
from harness.schema import toml_value
from harness.wire.bus import BusOptions, open_bus
from harness.wire.codec import Codec

CONTROLLER_MODES = ("auto", "inline", "thread", "process", "external")
STOP_GRACE_S = 5.0    # for a controller to exit after the bench's STOP, then SIGTERM, then SIGKILL
FAILED_GRACE_S = 0.5  # the same after a failed run


class ExternalController:
    """Nothing to start or stop; liveness is the lockstep timeout's business."""

    def __enter__(self) -> ExternalController:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def check(self) -> None:
        pass

    def pump(self) -> None:
        pass

    def account(self) -> dict | None:
        """The controller's own account of the run (:meth:`NodeBase.account`), None if not known: a
        controller the bench did not start."""
        return None


def make_node(bus, codec: Codec, scenario, strategy: str, law: Any = None, **options) -> NodeBase:
    """The reference controller node of ``strategy`` for the scenario's kind, on ``bus``; or, given a
    ``law`` (:mod:`harness.controllers.interface`), the node that runs it (``strategy`` is then its label).

    ``options`` are NodeBase's (the fault injections, the log); its feedback watchdog is the scenario's
    ``controller_watchdog_s`` unless they say otherwise.
    """
    options = {"feedback_timeout_s": scenario.controller_watchdog_s, **options}
    if law is not None:
        return kind_of(scenario).make_law_node(bus, codec, scenario, law, **options)
    return kind_of(scenario).make_node(bus, codec, scenario, strategy, **options)


def open_node_bus(options: BusOptions, codec: Codec, scenario):
    """A bus for the scenario's controller node, delivering only the frames it reads."""
    return open_bus(options, [codec.frame(name) for name in kind_of(scenario).frames.controller_receives()])


class InlineController(ExternalController):
    def __init__(self, scenario, strategy: str, options: BusOptions, codec: Codec, law: Any = None) -> None:
        self._args = (codec, scenario, strategy, law)
        self._options = options
        self._node: NodeBase | None = None

    def __enter__(self) -> InlineController:
        codec, scenario, _, _ = self._args
        bus = open_node_bus(self._options, codec, scenario)
        with ExitStack() as unless_made:  # a node that cannot be made leaves no bus open
            unless_made.callback(bus.shutdown)
            self._node = make_node(bus, *self._args)
            unless_made.pop_all()
        self._waiting = self._node.bus.queue.qsize  # inline runs on python-can's VirtualBus only
        return self

    def __exit__(self, *exc: object) -> None:
        self._node.bus.shutdown()

    def pump(self) -> None:
        self._node.pump(self._waiting)

    def account(self) -> dict | None:
        return None if self._node is None else self._node.account()


class ThreadController(ExternalController):
    def __init__(self, scenario, strategy: str, options: BusOptions, codec: Codec, law: Any = None) -> None:
        self._strategy = strategy
        self._law = law
        self._scenario = scenario
        self._options = options
        self._codec = codec
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name=f"controller-{strategy}", daemon=True)
        self._bus = None
        self._node: NodeBase | None = None

    def _serve(self) -> None:
        try:
            self._node = make_node(self._bus, self._codec, self._scenario, self._strategy, self._law)
            self._node.serve(exit_on_stop=True, stop=self._stop)
        except Exception as err:  # reported to the bench by check()
            self._error = err

    def __enter__(self) -> ThreadController:
        self._bus = open_node_bus(self._options, self._codec, self._scenario)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=STOP_GRACE_S)
        self._bus.shutdown()

    def check(self) -> None:
        if self._error is not None:
            raise ControllerError(f"the controller thread died: {self._error!r}") from self._error
        if not self._thread.is_alive():
            raise ControllerError("the controller thread stopped before the run ended")

    def account(self) -> dict | None:
        """The node's account; read once the thread has ended (after the run), else as it stands."""
        return None if self._node is None else self._node.account()


class ProcessController(ExternalController):
    """``hil controller`` in a child process: in a process group of its own (a signal to the bench's group
    reaches the bench alone, which sends STOP), with a parent-death SIGTERM (it ends with the bench, even a
    killed one: :mod:`harness.lifeline`). Entered once the controller has said it is ready: its bus is
    open and its node made (``--ready-fd``), so that the START handshake's ``startup_timeout_s`` times the
    handshake, not a slow machine's Python start. It writes its account (``--account-file``) as it exits,
    next to its log: ``controller_<strategy>.account.json``. A law of yours goes to it pickled over its
    stdin (a pipe, never a file), and the child imports its class from this process's ``sys.path`` (its
    ``PYTHONPATH``)."""

    #: for a controller process to open its bus: a cold Python importing python-can and cantools took
    #: over 30 s in the vcan lane's emulated guest; a dead process is an error at once
    READY_TIMEOUT_S = 300.0
    READY_POLL_S = 0.25  # its liveness is looked at this often meanwhile

    def __init__(self, scenario, strategy: str, options: BusOptions, log_path: Path,
                 cpus: frozenset[int] | None = None, law: Any = None) -> None:
        self.account_path = log_path.with_suffix(".account.json")
        settings = [arg for key, value in scenario.overrides for arg in ("--set", f"{key}={toml_value(value)}")]
        who = ["--strategy", strategy]
        self.env = None
        self._law = None if law is None else law_bytes(law)
        if law is not None:
            who = ["--law-stdin", "--label", strategy]
            self.env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        self.command = [sys.executable, "-m", "harness.cli", "controller", *who,
                        "--scenario", str(scenario.path), *settings, "--exit-on-stop", "--account-file",
                        str(self.account_path), *options.cli_args()]
        self.log_path = log_path
        self.cpus = cpus
        self._process: subprocess.Popen | None = None

    def __enter__(self) -> ProcessController:
        ready_fd, said_ready_fd = os.pipe()
        entered = False
        try:
            with self.log_path.open("wb") as log:
                self._process = subprocess.Popen(
                    [*self.command, "--ready-fd", str(said_ready_fd), "--parent-pid", str(os.getpid())],
                    stdin=subprocess.DEVNULL if self._law is None else subprocess.PIPE, stdout=log,
                    stderr=subprocess.STDOUT, pass_fds=(said_ready_fd,), process_group=0, env=self.env)
            fd, said_ready_fd = said_ready_fd, None
            os.close(fd)
            if self._law is not None:
                try:
                    self._process.stdin.write(self._law)
                    self._process.stdin.close()
                except BrokenPipeError:  # the child exited first: _await_ready's check() says why
                    pass
            if self.cpus:
                try:
                    os.sched_setaffinity(self._process.pid, self.cpus)
                except OSError:  # the child already exited: check() will say why
                    pass
            self._await_ready(ready_fd)
            entered = True
        finally:
            os.close(ready_fd)
            if said_ready_fd is not None:
                os.close(said_ready_fd)
            if not entered:  # a stop or a failure while it started: it must not outlive the bench
                self.__exit__(ControllerError)
        return self

    def _await_ready(self, ready_fd: int) -> None:
        """Return once the controller has said it is ready; ControllerError if it exits first or takes
        longer than READY_TIMEOUT_S."""
        deadline = time.monotonic() + self.READY_TIMEOUT_S
        while (remaining := deadline - time.monotonic()) > 0:
            readable, _, _ = select.select([ready_fd], [], [], min(self.READY_POLL_S, remaining))
            if readable and os.read(ready_fd, 64):
                return
            if readable:  # the pipe's end without a word: it is exiting
                try:
                    self._process.wait(self.READY_POLL_S)
                except subprocess.TimeoutExpired:
                    raise ControllerError(f"the controller process (pid {self._process.pid}) closed its ready pipe "
                                          f"without a word (log: {self.log_path})") from None
            self.check()
        raise ControllerError(f"the controller process (pid {self._process.pid}) did not open its bus within "
                              f"{self.READY_TIMEOUT_S:g} s (log: {self.log_path})")

    def __exit__(self, exc_type: type | None, *exc: object) -> None:
        process = self._process
        if process is None:
            return
        stopped = exc_type is None or issubclass(exc_type, KeyboardInterrupt)  # the bench sent STOP (harness.bench)
        try:  # after a failure the child may not be listening any more
            process.wait(timeout=STOP_GRACE_S if stopped else FAILED_GRACE_S)
        except subprocess.TimeoutExpired:
            process.terminate()
            try:
                process.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def account(self) -> dict | None:
        """The account the child wrote as it exited; None while it runs, or if it wrote none (killed)."""
        if self._process is None or self._process.poll() is None:
            return None
        try:
            return json.loads(self.account_path.read_text())
        except (OSError, ValueError):
            return None

    def check(self) -> None:
        if self._process is not None and self._process.poll() is not None:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
            last = lines[-1] if lines else "no output"
            raise ControllerError(f"the controller process (pid {self._process.pid}) exited with code "
                                  f"{self._process.returncode}: {last} (log: {self.log_path})")


def resolve_mode(mode: str, options: BusOptions, timing: str = "lockstep") -> str:
    """``auto`` made concrete for these (resolved) bus options; InputError if they cannot work together."""
    if mode not in CONTROLLER_MODES:
        raise InputError(f"unknown controller mode {mode!r}; allowed: {', '.join(CONTROLLER_MODES)}")
    if mode == "auto":
        if options.interface != "virtual":
            return "process"
        return "inline" if timing == "lockstep" else "thread"
    if mode in ("inline", "thread") and options.interface != "virtual":
        raise InputError(f"--controller {mode} needs the virtual interface (it shares this process's bus)")
    if mode == "process" and options.interface == "virtual":
        raise InputError("--controller process cannot reach a virtual bus, which lives inside one process; "
                       "use udp_multicast or socketcan")
    return mode


def managed_controller(mode: str, scenario, strategy: str, options: BusOptions, codec: Codec,
                       log_path: Path, cpus: frozenset[int] | None = None, law: Any = None):
    """The context manager that runs the controller of one strategy's run (``mode`` from resolve_mode):
    the reference ``strategy``'s, or your own ``law`` (labelled ``strategy``).

    ``cpus``: where a controller process may run (realtime runs keep the plant's CPU for the plant).
    """
    if mode == "external":
        return ExternalController()
    if mode == "inline":
        return InlineController(scenario, strategy, options, codec, law)
    if mode == "thread":
        return ThreadController(scenario, strategy, options, codec, law)
    return ProcessController(scenario, strategy, options, log_path, cpus, law)
