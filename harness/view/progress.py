"""A progress bar on a terminal for each run longer than a second: periods done, their rate, the time left.

``hil run``, ``compare`` and ``plant`` show one (tqdm, on stderr) while a
run's clock runs; nothing when stderr is not a terminal (a CI log, a pipe).
The bar follows the run from a thread of its own that reads how many ticks the
trace holds every :data:`POLL_S`: the loop itself does nothing for it.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

from harness.lifeline import stop_signals_held

POLL_S = 0.25        # how often the bar reads the run's progress
SHOW_AFTER_S = 1.0   # a run shorter than this shows no bar


@contextmanager
def progress_bar(label: str, done: Callable[[], int], total: int, stream: TextIO = sys.stderr) -> Iterator[None]:
    """A bar of ``total`` periods labelled ``label`` on ``stream``, following ``done()`` for the block, if
    ``stream`` is a terminal; removed at the block's end (the run's line follows it)."""
    if not stream.isatty():
        yield
        return
    from tqdm import tqdm  # here: a run off a terminal never imports it

    bar = tqdm(total=total, desc=label, unit=" periods", file=stream, delay=SHOW_AFTER_S, mininterval=POLL_S,
               leave=False, dynamic_ncols=True)
    stop = threading.Event()

    def follow() -> None:
        while not stop.wait(POLL_S):
            bar.update(min(done(), total) - bar.n)

    thread = threading.Thread(target=follow, name="progress-bar", daemon=True)
    with stop_signals_held():  # the thread inherits the mask: a stop signal is never delivered to it
        thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        bar.close()


@contextmanager
def count_bar(total: int, done: int, label: str = "sweep", unit: str = "runs",
              stream: TextIO = sys.stderr) -> Iterator[Callable[[int], None]]:
    """Progress over ``total`` things, ``done`` of them already (``hil sweep``'s runs): yields a function to
    call with each count done. On a terminal a bar (things done, their rate, the time left); elsewhere a line
    every tenth of them (a CI log)."""
    if stream.isatty():
        from tqdm import tqdm  # here: a sweep off a terminal never imports it

        bar = tqdm(total=total, initial=done, desc=label, unit=f" {unit}", file=stream, dynamic_ncols=True,
                   smoothing=0.1)
        try:
            yield bar.update
        finally:
            bar.close()
        return
    started, count, step = time.perf_counter(), [done], max(total // 10, 1)

    def advance(n: int) -> None:
        count[0] += n
        if count[0] % step == 0 or count[0] == total:
            rate = (count[0] - done) / max(time.perf_counter() - started, 1e-9)
            left = (total - count[0]) / rate if rate > 0 else math.inf
            print(f"{label}: {count[0]}/{total} {unit}, {rate:.2f} {unit}/s, {left:.0f} s left", file=stream,
                  flush=True)

    yield advance
