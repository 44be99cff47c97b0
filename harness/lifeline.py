"""The bench's child processes: out of the way of the signals meant for the bench, and never without it.

Every process the bench starts (the controller process, the frame-log
writer, the rerun recorder, a viewer) runs in a process group of its own,
so that a signal sent to the bench's group (a terminal's Ctrl-C, ``timeout``,
``kill -- -PGID``, a CI runner) reaches the bench alone: the bench then
stops its children in order (STOP to the controller, the frame log written
out, the .rrd closed) instead of having them die before it. And each child
ends when the bench does, however the bench ends, SIGKILL included: the
spawned Python children watch their parent's sentinel (a pipe that
multiprocessing closes when the parent dies) and finish their files first;
the others ask the kernel for a parent-death signal (:func:`die_with_parent`).
``docs/design.md`` ("Stops") says what happens on each kind of stop.

``python -m harness.lifeline PARENT_PID COMMAND...`` runs a command that
cannot ask for a parent-death signal itself (the rerun viewer binary) with
one: the signal survives ``execve``.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

#: What stops the bench (hil turns each into Ctrl-C's KeyboardInterrupt).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
PR_SET_PDEATHSIG = 1      # <linux/prctl.h>
SHARED_MEMORY = Path("/dev/shm")  # where Linux keeps POSIX shared memory and named semaphores


@contextmanager
def stop_signals_held(kept: list[int] | None = None) -> Iterator[None]:
    """Hold the stop signals back in this thread for the block: while a child process is started (the
    child inherits the mask, and lets them through once it has left the bench's process group and set its
    own handlers: :func:`leave_process_group`; multiprocessing starts its resource tracker the same way),
    or while the bench writes what a stop must not cut short.

    A stop signal that comes meanwhile is raised as the block ends; given ``kept``, it is appended to it
    instead, for the caller to act on.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        if kept is not None:
            while (info := signal.sigtimedwait(STOP_SIGNALS, 0)) is not None:
                kept.append(info.si_signo)
                handlers = signal.getsignal(info.si_signo)
                if isinstance(handlers, StopHandlers):  # taken here: the caller acts on it as on one raised
                    handlers.taken(info.si_signo)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


RESEND_S = 0.01  # after a stop signal that landed in a finalizer (StopHandlers)


def _in_finalizer(frame) -> bool:
    """Whether ``frame`` or one of its callers is a ``__del__``."""
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


class StopHandlers:
    """SIGINT (Ctrl-C), SIGTERM and SIGHUP: the first is raised as KeyboardInterrupt (Ctrl-C's own, or one
    naming the signal), which stops the run and writes what it has (``harness.bench``); the next ones are
    only noted, so that they never cut that short (``docs/design.md``, "Stops").

    Python swallows an exception raised in a ``__del__`` ("Exception ignored in"), and the stop with it (the
    property test of tests/test_stops.py found them in python-can's ``BusABC.__del__``): a stop that lands in
    one is noted as the reason there, and raised at the next stop signal, another one's or its own, which a
    thread started by :meth:`install` sends again every :data:`RESEND_S` until it is (one resend could land in
    a finalizer too). :meth:`settle` ends that thread, and says whether a stop was noted and never raised."""

    def __init__(self) -> None:
        self.first: str | None = None    # the first stop signal's name: the reason, whenever it is raised
        self._raised = threading.Event()  # the stop is raised (or taken: :meth:`taken`), or the handlers settled
        self._noted = threading.Event()   # a stop landed in a finalizer: the resender sends it again
        self._noted_signum = 0
        self._resender: threading.Thread | None = None

    def __call__(self, signum: int, frame: object) -> None:
        name = signal.Signals(signum).name
        if signum in signal.pthread_sigmask(signal.SIG_BLOCK, []):
            # Held back in this thread (harness.lifeline.stop_signals_held) but delivered through another
            # one: keep it waiting here until the block ends.
            signal.pthread_kill(threading.get_ident(), signum)
            return
        if self._raised.is_set():
            print(f"hil: {name}: stopping already (after {self.first}); writing what the run has", file=sys.stderr,
                  flush=True)
            return
        if _in_finalizer(frame):
            if self.first is None:
                self.first, self._noted_signum = name, signum
                self._noted.set()
            return
        self.first = self.first or name
        self._raised.set()
        raise interruption(self.first)

    def taken(self, signum: int) -> None:
        """A stop signal taken off the queue while held (:func:`stop_signals_held`'s ``kept``): the stop is
        acted on as if raised, and no longer sent again."""
        self.first = self.first or signal.Signals(signum).name
        self._raised.set()

    def install(self) -> None:
        """These handlers for the stop signals, and the thread that sends a stop noted in a finalizer again
        (started here, not in a handler: a thread's start takes a lock that a finalizer may run under)."""
        for signum in STOP_SIGNALS:
            signal.signal(signum, self)
        self._resender = threading.Thread(target=self._resend, args=(threading.main_thread().ident,),
                                          name="hil-stop-resend", daemon=True)
        with stop_signals_held():  # the thread inherits the mask: no stop signal is ever delivered to it
            self._resender.start()

    def settle(self) -> str | None:
        """Stop sending a noted stop again (the handlers are about to go); the stop's reason if one was noted
        and never raised (the program must still stop), else None."""
        unraised = self.first if self.first is not None and not self._raised.is_set() else None
        self._raised.set()
        self._noted.set()
        if self._resender is not None:
            self._resender.join()
        return unraised

    def _resend(self, thread_id: int) -> None:
        self._noted.wait()
        while not self._raised.wait(RESEND_S):
            signal.pthread_kill(thread_id, self._noted_signum)


def interruption(reason: str) -> KeyboardInterrupt:
    """The KeyboardInterrupt :class:`StopHandlers` raises for a stop named ``reason`` (``"SIGTERM"``)."""
    return KeyboardInterrupt() if reason == "SIGINT" else KeyboardInterrupt(f"signal {reason}")


@contextmanager
def stops_raised() -> Iterator[None]:
    """For the block, the stop signals raised as :class:`StopHandlers` raises them, in a program that is not
    ``hil`` (the bench used as a library, in a script or a test): a SIGTERM then stops a run as Ctrl-C does,
    its data kept. The program's own handlers are put back after. Nothing changes if hil's handlers are
    installed already, or off the main thread (Python runs signal handlers in the main thread only)."""
    if (threading.current_thread() is not threading.main_thread()
            or isinstance(signal.getsignal(signal.SIGTERM), StopHandlers)):
        yield
        return
    saved = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    handlers = StopHandlers()
    handlers.install()
    try:
        yield
    finally:
        unraised = handlers.settle()
        for signum, handler in saved.items():
            signal.signal(signum, handler)
    if unraised is not None:  # noted in a finalizer at the block's very end (and not raised): not lost
        raise interruption(unraised)


def leave_process_group(handlers: dict[int, object]) -> int:
    """In a child started under :func:`stop_signals_held`: a process group of its own, ``handlers`` for
    the stop signals (``signal.SIG_IGN`` or a function), then the signals let through. Returns the
    bench's process group (for :func:`forget_shared_memory`)."""
    bench_group = os.getpgid(0)
    os.setpgid(0, 0)
    for signum, handler in handlers.items():
        signal.signal(signum, handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    return bench_group


def start_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (what unlinks the shared memory of a bench that was killed)
    with the stop signals held, if it is not running yet. It ignores SIGINT and SIGTERM itself and stays in
    the bench's process group; held, SIGHUP stays blocked in it too: a SIGHUP to the group killed it, and the
    bench's next unlink started another one, which knew nothing of the blocks and said so in tracebacks."""
    from multiprocessing import resource_tracker

    with stop_signals_held():
        resource_tracker.ensure_running()


def die_with_parent(parent_pid: int, signum: int = signal.SIGTERM) -> None:
    """Have the kernel send ``signum`` to this process when its parent ends (Linux's
    ``prctl(PR_SET_PDEATHSIG)``); at once if ``parent_pid`` has already ended (it is no longer the parent).

    The parent is the thread that started this process: the bench starts its children from its main thread.
    """
    import ctypes  # here: every spawned child imports this module, and only a few need it

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0) != 0:
        error = ctypes.get_errno()
        raise OSError(error, f"prctl(PR_SET_PDEATHSIG): {os.strerror(error)}")
    if os.getppid() != parent_pid:  # it ended before the prctl: nobody will send the signal
        os.kill(os.getpid(), signum)


def forget_shared_memory(bench_group: int, blocks: tuple[str, ...] = (), semaphores: tuple[str, ...] = ()) -> None:
    """In a child whose bench was killed: unlink the POSIX shared memory ``blocks`` and named
    ``semaphores`` it shared (by name; those already gone are skipped), unless someone of the bench's
    process group is left. That is multiprocessing's resource tracker, which unlinks what the bench made
    once the bench and its children have all ended; a kill of the whole group took the tracker too.
    (multiprocessing's own unlink would start a tracker of its own in the child.)"""
    if _group_lives(bench_group):
        return
    paths = [SHARED_MEMORY / name.lstrip("/") for name in blocks]
    paths += [SHARED_MEMORY / f"sem.{name.lstrip('/')}" for name in semaphores]
    for path in paths:
        with suppress(FileNotFoundError):
            os.unlink(path)


def _group_lives(group: int) -> bool:
    """Whether a process of ``group`` is still running (not a zombie, which ``killpg(group, 0)`` counts)."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, _, pgrp = stat.read_text().rpartition(")")[2].split()[:3]
        except OSError:  # gone meanwhile
            continue
        if int(pgrp) == group and state not in "ZX":
            return True
    return False


def main(argv: list[str]) -> None:
    """``PARENT_PID COMMAND...``: exec COMMAND with a parent-death SIGTERM."""
    parent_pid, *command = argv
    die_with_parent(int(parent_pid))
    os.execvp(command[0], command)


if __name__ == "__main__":
    main(sys.argv[1:])
