"""Tasks for the executors' tests (tests/test_sweep.py): module-level functions, so that a spawned pool worker
can import them by name. ``arg`` is a folder where each call leaves a mark: how often the task was tried."""

from __future__ import annotations

import os
from pathlib import Path


def _tries(folder: Path) -> int:
    """Count this call in ``folder`` (one file a try) and return how many tries came before it."""
    before = len(list(folder.iterdir()))
    (folder / f"try-{before}-{os.getpid()}").touch()
    return before


def fails_once(folder: Path) -> str:
    if _tries(folder) == 0:
        raise RuntimeError("the first try fails")
    return "second try"


def always_fails(folder: Path) -> str:
    _tries(folder)
    raise RuntimeError("this task always fails")


def kills_its_worker_once(folder: Path) -> str:
    if _tries(folder) == 0:
        os._exit(3)  # the worker process dies without a word: the pool breaks
    return "after the worker died"


def kills_its_worker_or_squares(arg) -> int:
    """``arg`` a folder: kill the worker, every time; a number: its square (the innocent neighbours)."""
    if isinstance(arg, Path):
        _tries(arg)
        os._exit(3)
    return arg * arg


def square(x: int) -> int:
    return x * x


def holds_the_stop_signals(folder: Path) -> None:
    """Block the stop signals (as a run's write-up does, harness.lifeline.stop_signals_held) and ignore SIGTERM
    (the parent-death signal, which another thread could take), say so with a file named after this worker's
    pid, then wait for the end of the world: only the lifeline thread, on the bench's sentinel, ends it."""
    import signal
    import threading

    from harness.lifeline import stop_signals_held

    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    with stop_signals_held():
        (folder / f"worker-{os.getpid()}").touch()
        threading.Event().wait()


if __name__ == "__main__":  # python tests/sweep_tasks.py FOLDER: a bench of one pool worker running the above
    import sys

    from harness.executors import ProcessPool

    with ProcessPool(1) as pool:
        for _ in pool.run(holds_the_stop_signals, {"hold": Path(sys.argv[1])}):
            pass
