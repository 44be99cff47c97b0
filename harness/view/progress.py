"""A progress bar on a terminal for each run longer than a second: periods done, their rate, the time left.

``hil run``, ``compare`` and ``plant`` show one (tqdm, on stderr) while a
run's clock runs; nothing when stderr is not a terminal (a CI log, a pipe).
The bar follows the run from a thread of its own that reads how many ticks the
trace holds every :data:`POLL_S`: the loop itself does nothing for it.
"""

from __future__ import annotations

import sys
import threading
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
