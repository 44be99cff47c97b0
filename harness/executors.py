"""Where many independent runs go: a local process pool (every core), or an existing Dask cluster.

A task is a picklable call ``fn(arg)`` whose result is picklable: one lockstep
run in process on python-can's ``virtual`` bus (``hil sweep``'s points,
``hil compare``'s strategies), fully determined by its argument, so any
worker gives the same result bit for bit. :meth:`Executor.run` yields each
task's :class:`TaskOutcome` as it completes; a task that raised (or whose
worker died) is run once more (``retries``), then reported as failed with
its error, never lost.

- :class:`ProcessPool`: ``concurrent.futures``' pool of spawned processes
  (one per CPU this process may use). Each worker is in a process group of
  its own (a stop signal is the bench's to handle: it ends its workers by
  pid), and the kernel ends it if the bench dies
  (:func:`harness.lifeline.die_with_parent`): no worker outlives the bench. A worker that dies breaks the pool; a new one is made and the
  tasks that were running are retried.
- :class:`DaskCluster`: a ``dask.distributed`` client of the scheduler at an
  address (the optional extra ``hil-bench[dask]``); the workers need the
  same hil-bench installed. Dask's retries of a task that raised are off:
  that retry is ours, the same as the pool's (the scheduler still reruns a
  task whose worker died, up to its ``allowed-failures``, before it fails
  with KilledWorker, which ours retries once more). A closed executor
  cancels what it left on the cluster; a run already going finishes there,
  its result dropped.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import threading
from collections import deque
import uuid
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from harness.errors import HilError, InputError
from harness.lifeline import STOP_SIGNALS, die_with_parent, leave_process_group, stop_signals_held

EXECUTORS = ("pool", "dask")
DASK_CONNECT_TIMEOUT_S = 10.0
DASK_ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9a-fA-F:]+\]|[^\s:/\[\]]+):\d{1,5}")  # what Client(address) takes


@dataclass(frozen=True)
class TaskOutcome:
    """What became of one task: its result, or the error of its last attempt (``result`` None)."""

    key: str
    result: Any
    error: str | None
    attempts: int

    @property
    def ok(self) -> bool:
        return self.error is None


def describe_error(err: BaseException) -> str:
    """One line for a task's error: a bench error's own words, else its type and message."""
    text = " ".join(str(err).split())
    if isinstance(err, HilError) and text:
        return text
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


class Executor:
    """Runs tasks; a context manager that stops its workers at the end (:meth:`close`)."""

    name = ""
    workers = 1
    #: whether a task may start processes of its own (a kept frame log's writer: ``keep_files``)
    children_allowed = True

    def run(self, fn: Callable[[Any], Any], tasks: Mapping[str, Any], retries: int = 1) -> Iterator[TaskOutcome]:
        raise NotImplementedError

    def close(self) -> None:
        """Stop the workers (a task still running is abandoned)."""

    def describe(self) -> str:
        return f"{self.name}, {self.workers} worker{'s' if self.workers != 1 else ''}"

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity), which a pool's default fills."""
    return len(os.sched_getaffinity(0))


def _worker_start(parent_pid: int) -> None:
    """A pool worker's first act (started with the stop signals held: :meth:`ProcessPool.run`): a
    process group of its own, so that a stop signal to the bench's group (a terminal's Ctrl-C, ``timeout``)
    reaches the bench alone, which ends its workers by pid; and it ends when the bench does, however the
    bench ends (``harness.lifeline``): by the kernel's parent-death signal, and, should a run have held that
    signal back (a run's write-up holds the stop signals), by a thread that watches the bench's sentinel."""
    leave_process_group({signum: signal.SIG_DFL for signum in STOP_SIGNALS})
    die_with_parent(parent_pid)
    sentinel = multiprocessing.parent_process().sentinel
    threading.Thread(target=_exit_with_parent, args=(sentinel,), name="hil-worker-lifeline", daemon=True).start()


def _exit_with_parent(sentinel: int) -> None:
    multiprocessing.connection.wait([sentinel])
    os._exit(1)


class ProcessPool(Executor):
    """A pool of ``workers`` spawned processes on this machine (default: one per usable CPU)."""

    name = "pool"
    LEAVE_TIMEOUT_S = 10.0  # for an idle worker to leave when the pool is closed

    def __init__(self, workers: int | None = None) -> None:
        self.workers = usable_cpus() if workers is None else workers
        if self.workers < 1:
            raise InputError(f"--workers: at least 1, not {self.workers}")
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict[Future, str] = {}  # the tasks in the pool, by future (:meth:`run`)

    def _new_pool(self) -> ProcessPoolExecutor:
        self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_worker_start, initargs=(os.getpid(),))
        return self._pool

    def run(self, fn: Callable[[Any], Any], tasks: Mapping[str, Any], retries: int = 1) -> Iterator[TaskOutcome]:
        """As :meth:`Executor.run`. At most two tasks a worker are in the pool at a time (``wait`` is linear
        in them). A worker that dies breaks the pool, and every task in it with it: those are run again on
        a new pool, each by itself and uncharged, so that only the one that kills its worker running alone
        is charged an attempt (an innocent neighbour never fails for it)."""
        pool = self._pool or self._new_pool()
        waiting = deque(tasks)
        suspects: deque[str] = deque()  # in the pool when it broke: each by itself until the culprit is found
        tries = dict.fromkeys(tasks, 0)
        running = self._running
        alone = False  # one task alone in the pool (a suspect run by itself, or the last one)
        while waiting or suspects or running:
            if not running:
                alone = bool(suspects)
            while (suspects if alone else waiting) and len(running) < (1 if alone else 2 * self.workers):
                key = (suspects if alone else waiting).popleft()
                tries[key] += 1
                with stop_signals_held():  # a submit may start a worker: it starts with them held, as it is known
                    running[pool.submit(fn, tasks[key])] = key
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            alone = alone or len(running) == 1  # a worker that dies now was killed by this task
            broken = False
            for future in done:
                key = running.pop(future)
                err = future.exception()
                died = isinstance(err, BrokenProcessPool)
                broken = broken or died
                if err is None:
                    yield TaskOutcome(key, future.result(), None, tries[key])
                elif died and not alone:
                    tries[key] -= 1
                    suspects.append(key)
                elif tries[key] <= retries:
                    (suspects if died else waiting).appendleft(key)
                else:
                    yield TaskOutcome(key, None, describe_error(err), tries[key])
            if broken:
                for key in running.values():
                    tries[key] -= 1
                    suspects.append(key)
                running.clear()
                self._terminate()
                pool = self._new_pool()

    def _terminate(self) -> None:
        """End the pool: its idle workers leave as asked; one still running a task is ended by pid
        (``concurrent.futures`` would wait for its task), and so is one that does not leave in time."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list(getattr(pool, "_processes", {}).values())  # the pool's own table of its workers
        busy = any(not future.done() for future in self._running)
        self._running.clear()
        if busy:
            for process in processes:
                process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.join(self.LEAVE_TIMEOUT_S)
            if process.is_alive():
                process.kill()
                process.join(self.LEAVE_TIMEOUT_S)

    def close(self) -> None:
        self._terminate()


class DaskCluster(Executor):
    """The Dask distributed cluster whose scheduler is at ``address`` (``tcp://127.0.0.1:8786``)."""

    name = "dask"
    children_allowed = False  # Dask's workers are daemonic processes (multiprocessing refuses them children)

    def __init__(self, address: str, connect_timeout_s: float = DASK_CONNECT_TIMEOUT_S) -> None:
        try:
            import distributed
        except ImportError:
            raise InputError("--executor dask needs dask.distributed: pip install 'hil-bench[dask]'") from None
        if not DASK_ADDRESS.fullmatch(address):
            raise InputError(f"--scheduler {address!r}: expected a Dask scheduler's address, tcp://HOST:PORT")
        self._distributed = distributed
        self.address = address
        try:
            self._client = distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            raise HilError(f"cannot reach the Dask scheduler at {address}: {describe_error(err)}") from err
        self.workers = max(sum(self._client.nthreads().values()), 1)
        self._token = uuid.uuid4().hex[:8]  # task keys unique on a cluster others may use too
        self._pending: dict[str, tuple[Any, str, int]] = {}  # by Dask key: (future, task key, attempt)

    def describe(self) -> str:
        return f"dask at {self.address}, {self.workers} worker thread{'s' if self.workers != 1 else ''}"

    def run(self, fn: Callable[[Any], Any], tasks: Mapping[str, Any], retries: int = 1) -> Iterator[TaskOutcome]:
        pending = self._pending

        def submit(key: str, attempt: int):
            future = self._client.submit(fn, tasks[key], key=f"hil-{self._token}-{key}-{attempt}", pure=False,
                                         retries=0)
            pending[future.key] = (future, key, attempt)
            return future

        completed = self._distributed.as_completed([submit(key, 1) for key in tasks], loop=self._client.loop)
        for future in completed:
            _, key, attempt = pending.pop(future.key)
            if future.status == "finished":
                yield TaskOutcome(key, future.result(), None, attempt)
            elif attempt <= retries:
                completed.add(submit(key, attempt + 1))
            else:
                yield TaskOutcome(key, None, _dask_error(future), attempt)
            future.release()

    def close(self) -> None:
        """Cancel what is still on the cluster (a run already going finishes there, its result dropped), then
        leave it."""
        futures = [future for future, _, _ in self._pending.values()]
        self._pending.clear()
        try:
            if futures:
                self._client.cancel(futures)
        finally:
            self._client.close()


def _dask_error(future) -> str:
    """A failed Dask future's error as one line (a cancelled one has no exception to give)."""
    try:
        err = future.exception()
    except Exception as lost:  # distributed may raise for a task it lost
        err = lost
    return describe_error(err) if err is not None else f"the cluster gave no result (the task {future.status})"


def make_executor(name: str = "pool", workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor ``hil sweep --executor NAME`` names (InputError, one line, for a bad combination)."""
    if name == "pool":
        if scheduler is not None:
            raise InputError("--scheduler: only with --executor dask")
        return ProcessPool(workers)
    if name == "dask":
        if scheduler is None:
            raise InputError("--executor dask needs --scheduler ADDRESS (a running Dask scheduler's, "
                             "tcp://127.0.0.1:8786)")
        if workers is not None:
            raise InputError("--workers: the Dask cluster has its own workers; not with --executor dask")
        return DaskCluster(scheduler)
    raise InputError(f"unknown executor {name!r}; allowed: {', '.join(EXECUTORS)}")
