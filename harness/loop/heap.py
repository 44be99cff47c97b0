"""The clocks' garbage collection: the heap a run starts with is never scanned again during it.

CPython's full collections walk every tracked object, the imported modules' included (cantools'
database, numpy, python-can): milliseconds each. ``gc.freeze`` moves what exists at the start of
the loop out of the collector's reach; the objects a period makes are still collected young.
Measured in lockstep on ``virtual``: 0.92x the loop's CPU time a period (the realtime clock took
it first, for its tick lateness).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def frozen_heap() -> Iterator[None]:
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
