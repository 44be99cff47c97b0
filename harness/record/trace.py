"""A run's trace: one row per control tick (t = k * Ts), one column per signal with its unit in the name.

A kind of loop names its columns (``LoopKind.columns``); the mechanism adds
:data:`TIMING_COLUMNS`. Controller telemetry arrives asynchronously and is
filed under the tick whose feedback counter it echoes.
"""

from __future__ import annotations

from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

#: Measured on the wall clock, so kept out of the (deterministic) trace file:
#: Feedback k to the Command echoing it, and how late tick k ran in realtime.
#: They ride in the same block for the rerun recorder; realtime runs write
#: them to ``timing_<strategy>.csv``.
TIMING_COLUMNS = ("loop_latency_s", "tick_lateness_s")


class Trace:
    """Preallocated columns for ``ticks`` samples; ``length`` ticks are valid.

    The columns (and ``length``) live in one float64 block: by default a plain
    array, or a ``multiprocessing.shared_memory`` block that another process
    (the rerun recorder) reads while the loop fills it, with no lock and no
    copy on the loop's side. A row is final once the loop has moved past it.
    """

    def __init__(self, ticks: int, columns: tuple[str, ...], shared: bool = False) -> None:
        size = len(columns + TIMING_COLUMNS) * ticks + 1
        shm = shared_memory.SharedMemory(create=True, size=8 * size) if shared else None
        self._map(ticks, shm, columns)
        self._block[:] = np.nan
        self._block[-1] = 0

    def _map(self, ticks: int, shm: shared_memory.SharedMemory | None, columns: tuple[str, ...]) -> None:
        self.ticks = ticks
        self.shm = shm
        self.data_columns = columns
        names = columns + TIMING_COLUMNS
        self._block = np.ndarray((len(names) * ticks + 1,), dtype=np.float64, buffer=shm.buf if shm else None)
        self.columns = {n: self._block[i * ticks:(i + 1) * ticks] for i, n in enumerate(names)}

    @classmethod
    def attach(cls, name: str, ticks: int, columns: tuple[str, ...]) -> Trace:
        """The same trace in another process (read it, never write it)."""
        trace = cls.__new__(cls)
        trace._map(ticks, shared_memory.SharedMemory(name=name), columns)
        return trace

    @property
    def length(self) -> int:
        return int(self._block[-1])

    @length.setter
    def length(self, value: int) -> None:
        self._block[-1] = value

    def release(self, unlink: bool = False) -> None:
        """Let go of the shared block (``unlink`` by its creator, once nobody reads it)."""
        if self.shm is not None:
            self.columns = {}
            self._block = None
            try:
                self.shm.close()
            except BufferError:  # a view of it is still alive somewhere: the mapping goes with the process
                pass
            if unlink:
                self.shm.unlink()
            self.shm = None

    def valid(self) -> dict[str, np.ndarray]:
        return {name: column[: self.length] for name, column in self.columns.items()}

    def write_csv(self, path: Path) -> None:
        data = np.column_stack([self.columns[name][: self.length] for name in self.data_columns])
        np.savetxt(path, data, delimiter=",", header=",".join(self.data_columns), comments="", fmt="%.17g")


def read_trace_csv(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}


