"""A run's trace: one row per control tick (t = k * Ts), one column per signal with its unit in the name.

A kind of loop names its columns (``LoopKind.columns``); the mechanism adds
:data:`TIMING_COLUMNS`. Controller telemetry arrives asynchronously and is
filed under the tick whose feedback counter it echoes.
"""

from __future__ import annotations

import operator
from multiprocessing import shared_memory
from pathlib import Path
from typing import BinaryIO

import numpy as np

#: Measured on the wall clock, so kept out of the (deterministic) trace file:
#: Feedback k to the Command echoing it, and how late tick k ran in realtime.
#: They ride in the same block for the rerun recorder; realtime runs write
#: them to ``timing_<strategy>.csv``.
TIMING_COLUMNS = ("loop_latency_s", "tick_lateness_s")


class Trace:
    """A run's columns, ``length`` ticks valid, in a ring of ``capacity`` rows: tick k is row
    ``k % capacity`` (:meth:`row`).

    The ring (and ``length``) live in one float64 block: by default a plain
    array, or a ``multiprocessing.shared_memory`` block that another process
    (the rerun recorder) reads while the loop fills it, with no lock and no
    copy on the loop's side. A row is final once the loop has moved past it
    (its clock says how far: :meth:`keep`).

    A run longer than the ring spills its final rows, a chunk at a time, to
    one raw float64 file per column in ``spill_dir`` (a ``tofile`` of
    ``SPILL_ROWS`` rows, about 0.1 ms), and the rows are reused: the trace's
    memory is ``(columns + 2) * capacity * 8`` bytes whatever the run's
    length (11 MB for the speed loop's 18 columns at the default capacity).
    The complete columns are then read back a slice at a time
    (:meth:`valid`, :class:`SpilledColumn`) and the CSV is written ``SPILL_ROWS`` rows at a time. A run
    that fits in the ring never touches the disk.

    A run's memory is therefore bounded whatever its length: this ring, the frame log's ring
    (:mod:`harness.record.frame_log`, 65,536 frames, 5.6 MB) and a few chunks while it is scored
    (:mod:`harness.analysis.chunks`). Measured (``benchmarks/memory.py``, 10 kHz speed loop): the
    bench's process peaks at about 70 MB, 61 MB of it before the run starts (the interpreter,
    numpy, cantools, python-can).
    """

    CAPACITY = 1 << 16     # rows: 6.5 s at 10 kHz
    SPILL_ROWS = 1 << 12   # rows spilled at a time

    def __init__(self, ticks: int, columns: tuple[str, ...], shared: bool = False, spill_dir: Path | None = None,
                 capacity: int | None = None) -> None:
        capacity = ticks if spill_dir is None else min(ticks, capacity or self.CAPACITY)
        if capacity < ticks and (capacity % self.SPILL_ROWS or capacity < 4 * self.SPILL_ROWS):
            raise ValueError(f"a ring that spills needs a whole number of {self.SPILL_ROWS}-row chunks, "
                             f"at least four, got {capacity} rows")
        size = len(columns + TIMING_COLUMNS) * capacity + 2
        shm = shared_memory.SharedMemory(create=True, size=8 * size) if shared else None
        self._map(ticks, capacity, shm, columns)
        self._block[:] = np.nan
        self._block[-2:] = 0
        self.spill_dir = spill_dir if capacity < ticks else None
        self._files: dict[str, BinaryIO] = {}

    def _map(self, ticks: int, capacity: int, shm: shared_memory.SharedMemory | None, columns: tuple[str, ...]) -> None:
        self.ticks = ticks
        self.capacity = capacity
        self.shm = shm
        self.data_columns = columns
        self.names = columns + TIMING_COLUMNS
        self._block = np.ndarray((len(self.names) * capacity + 2,), dtype=np.float64,
                                 buffer=shm.buf if shm else None)
        #: the ring's columns: write tick k's value at ``row(k)``
        self.columns = {n: self._block[i * capacity:(i + 1) * capacity] for i, n in enumerate(self.names)}

    @classmethod
    def attach(cls, name: str, ticks: int, capacity: int, columns: tuple[str, ...]) -> Trace:
        """The same trace in another process (read it, never write it)."""
        trace = cls.__new__(cls)
        trace._map(ticks, capacity, shared_memory.SharedMemory(name=name), columns)
        trace.spill_dir = None
        return trace

    def row(self, tick: int) -> int:
        """The ring row of ``tick``."""
        return tick % self.capacity

    @property
    def length(self) -> int:
        return int(self._block[-1])

    @length.setter
    def length(self, value: int) -> None:
        self._block[-1] = value

    @property
    def spilled(self) -> int:
        """Ticks before this one are on disk (their rows are free)."""
        return int(self._block[-2])

    def keep(self, k: int, final: int) -> None:
        """Tick k begins, and ticks before ``final`` will not change: once a chunk is due, spill the final
        ticks, and clear the rows the next chunk of ticks will use (a no-op for a run that fits).

        A spilled row stays readable in the ring (for the rerun recorder) until it is cleared for reuse,
        ``capacity - SPILL_ROWS`` ticks later.
        """
        if self.spill_dir is None:
            return
        if final - self.spilled >= self.SPILL_ROWS:
            self._spill_until(final - (final - self.spilled) % self.SPILL_ROWS)
        if k % self.SPILL_ROWS == 0 and k >= self.capacity:
            if k + self.SPILL_ROWS - self.capacity > self.spilled:
                raise RuntimeError(f"tick {k} would overwrite ticks not spilled yet (spilled to {self.spilled})")
            for column in self.columns.values():
                column[k % self.capacity:k % self.capacity + self.SPILL_ROWS] = np.nan

    def finish(self) -> None:
        """The run is over: spill what is left (a run that fits keeps it in memory)."""
        if self.spill_dir is not None:
            self._spill_until(self.length)
            for file in self._files.values():
                file.close()

    def _spill_until(self, end: int) -> None:
        start = self.spilled
        if not self._files:
            self.spill_dir.mkdir(parents=True, exist_ok=True)
            self._files = {name: (self.spill_dir / f"{name}.f64").open("wb") for name in self.names}
        for begin, stop in self._spans(start, end):
            for name, column in self.columns.items():
                column[begin:stop].tofile(self._files[name])
        self._block[-2] = end

    def _spans(self, start: int, end: int) -> list[tuple[int, int]]:
        """The ring slices of ticks [start, end) (at most two: it may wrap)."""
        first, last = start % self.capacity, (end - 1) % self.capacity + 1
        if end <= start:
            return []
        return [(first, last)] if first < last else [(first, self.capacity), (0, last)]

    def rows(self, name: str, start: int, end: int) -> np.ndarray:
        """Ticks [start, end) of a column, still in the ring: a run that spills clears the rows of ticks
        older than about ``length - capacity + SPILL_ROWS`` for reuse. A view where it can be."""
        spans = self._spans(start, end)
        column = self.columns[name]
        return column[spans[0][0]:spans[0][1]] if len(spans) == 1 else np.concatenate([column[a:b] for a, b in spans])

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

    def valid(self) -> dict[str, np.ndarray | SpilledColumn]:
        """Every column's ``length`` valid ticks (after :meth:`finish`): views of the ring for a run that
        fits in it; for a run that spilled, a :class:`SpilledColumn` each, read from the spill a slice at a
        time (the scores read them a chunk at a time: ``harness.analysis.chunks.blocks``)."""
        if self.spill_dir is None:
            return {name: column[: self.length] for name, column in self.columns.items()}
        return {name: SpilledColumn(self.spill_dir / f"{name}.f64", self.length) if self.length else np.empty(0)
                for name in self.names}

    def write_csv(self, path: Path) -> None:
        """The trace file (after :meth:`finish`), ``SPILL_ROWS`` rows at a time (read from the spill, not
        mapped: the file's pages do not stay in this process; savetxt formats row by row, so the file is
        the same whatever the block)."""
        with path.open("w") as file:
            file.write(",".join(self.data_columns) + "\n")
            for start in range(0, self.length, self.SPILL_ROWS):
                count = min(self.SPILL_ROWS, self.length - start)
                data = np.column_stack([self._read(name, start, count) for name in self.data_columns])
                np.savetxt(file, data, delimiter=",", fmt="%.17g")

    def _read(self, name: str, start: int, count: int) -> np.ndarray:
        if self.spill_dir is None:
            return self.columns[name][start:start + count]
        return SpilledColumn(self.spill_dir / f"{name}.f64", self.length)[start:start + count]


class SpilledColumn:
    """A spilled column of ``length`` float64 ticks in ``path``, read a slice at a time: a slice is a copy
    read with ``np.fromfile`` (no mapping, so none of the file's pages stays in this process once the
    slice is dropped); an index reads one value; ``np.asarray(column)`` reads it whole."""

    def __init__(self, path: Path, length: int) -> None:
        self.path = path
        self.length = length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int | slice) -> np.ndarray | np.float64:
        if isinstance(index, slice):
            start, stop, step = index.indices(self.length)
            if step != 1:
                raise ValueError(f"a spilled column reads contiguous slices, got a step of {step}")
            count = max(stop - start, 0)
            return np.fromfile(self.path, dtype=np.float64, count=count, offset=8 * start) if count else np.empty(0)
        tick = operator.index(index)
        tick += self.length if tick < 0 else 0
        if not 0 <= tick < self.length:
            raise IndexError(f"tick {index} outside the column's {self.length} ticks")
        return np.fromfile(self.path, dtype=np.float64, count=1, offset=8 * tick)[0]

    def __array__(self, dtype: np.dtype | None = None, copy: bool | None = None) -> np.ndarray:
        whole = self[0:self.length]
        return whole if dtype is None else whole.astype(dtype, copy=False)

    def __repr__(self) -> str:
        return f"SpilledColumn({str(self.path)!r}, {self.length})"


def read_trace_csv(path: Path) -> dict[str, np.ndarray]:
    """A trace file (:meth:`Trace.write_csv`) as a float64 array by column; a file of one row or none gives
    arrays of that length."""
    with path.open() as file:
        names = file.readline().strip().split(",")
        data = np.loadtxt(file, delimiter=",", ndmin=2, dtype=np.float64)
    if data.size == 0:
        data = np.empty((0, len(names)))
    return {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(names)}


