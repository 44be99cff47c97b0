"""Long columns a chunk at a time: the tools of the bounded-memory scoring.

A run longer than the trace's ring is read back from its spill files
(``harness.record.trace.SpilledColumn``); its scores are computed
:data:`CHUNK_ROWS` rows at a time, so that scoring takes a few chunks
(512 KB a column a chunk) and a 65,536-bin histogram whatever the run's
length. :func:`blocks` and :func:`where_span` walk the columns;
:func:`order_statistics` and :func:`percentiles` give exact order statistics
(medians, percentiles: the same values as numpy's whole-array ones);
:func:`finite_peak` is a maximum;
:func:`chunked_sum_bound` says how far a sum added a chunk at a time may be
from numpy's pairwise sum of the whole column (up to one chunk they are the
same sum).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["CHUNK_ROWS", "Column", "ColumnWindow", "blocks", "chunked_sum_bound", "finite_peak", "median_period_s",
           "order_statistics", "pairwise_depth", "percentiles", "where_span"]

#: Rows read at a time from a long column: the trace's ring (``Trace.CAPACITY``), 512 KB of float64.
CHUNK_ROWS = 1 << 16


#: Bits of the sort key fixed by each counting pass of :func:`order_statistics` (a 65,536-bin histogram).
_RADIX_BITS = 16


_SIGN_BIT = np.uint64(1 << 63)


_ALL_BITS = np.uint64(0xFFFF_FFFF_FFFF_FFFF)


class Column(Protocol):
    """A 1-D float64 column read a slice at a time: an ndarray, or a long trace's column on disk
    (``harness.record.trace.SpilledColumn``), whose slices are copies read from the file."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: slice) -> NDArray[np.float64]: ...


class ColumnWindow:
    """Rows [start, stop) of a :class:`Column`, itself a Column (row 0 is the column's ``start``): an
    event's window of a long run's column, read a slice at a time as the column is (nothing is copied
    until a slice is read)."""

    def __init__(self, column: Column, start: int, stop: int) -> None:
        self.column = column
        self.start = max(0, min(start, len(column)))
        self.stop = max(self.start, min(stop, len(column)))

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, index: slice) -> NDArray[np.float64]:
        begin, end, step = index.indices(len(self))
        if step != 1:
            raise ValueError(f"a column's window reads contiguous slices, got a step of {step}")
        return np.asarray(self.column[self.start + begin:self.start + max(end, begin)], dtype=float)


def blocks(*columns: Column, start: int = 0, stop: int | None = None,
           rows: int = CHUNK_ROWS) -> Iterator[tuple[int, tuple[NDArray[np.float64], ...]]]:
    """Rows [start, stop) of same-length ``columns``, ``rows`` at a time: (first row, one block per column)."""
    stop = len(columns[0]) if stop is None else stop
    for begin in range(start, stop, rows):
        end = min(begin + rows, stop)
        yield begin, tuple(np.asarray(column[begin:end], dtype=float) for column in columns)


def finite_peak(column: Column, *, magnitude: bool = False, rows: int = CHUNK_ROWS) -> float:
    """The largest finite sample of ``column`` (of its absolute values if ``magnitude``), a chunk of
    ``rows`` at a time; nan if it has none."""
    peak = -math.inf
    for _, (block,) in blocks(column, rows=rows):
        finite = block[np.isfinite(block)]
        if finite.size:
            peak = max(peak, float(np.max(np.abs(finite) if magnitude else finite)))
    return math.nan if peak == -math.inf else peak


def where_span(predicate: Callable[..., NDArray[np.bool_]], *columns: Column, start: int = 0,
               rows: int = CHUNK_ROWS) -> tuple[int, int, int] | None:
    """(first row, last row + 1, count) of the rows >= ``start`` where ``predicate(*blocks)`` holds; None if none."""
    first = last = -1
    count = 0
    for begin, block in blocks(*columns, start=start, rows=rows):
        hits = np.flatnonzero(predicate(*block))
        if hits.size:
            first = begin + int(hits[0]) if first < 0 else first
            last = begin + int(hits[-1])
            count += hits.size
    return None if first < 0 else (first, last + 1, count)


def chunked_sum_bound(abs_sum: float, count: int, rows: int = CHUNK_ROWS) -> float:
    """How far a chunked sum of at most ``count`` terms may be from numpy's ``np.sum`` of them all, given
    the sum of the terms' absolute values.

    numpy sums a contiguous float64 array pairwise (blocks of at most 128 terms summed by 8 interleaved
    accumulators, then halved recursively): a summation tree of depth at most ``d(count)``
    (:func:`pairwise_depth`; ``tests/test_scoring_chunks.py`` checks the tree against ``np.sum``). The
    chunked sums here add each chunk of ``rows`` terms with ``np.sum`` (depth ``d(rows)``) and the
    chunks' sums with ``math.fsum`` (one rounding). A tree of depth d, each term rounded once a level,
    has an error of at most gamma_d * sum |x_i|, gamma_d = d u / (1 - d u), u = 2**-53 (Higham, "Accuracy
    and Stability of Numerical Algorithms", 2nd ed., section 4.2); so
    ``|chunked - numpy| <= (gamma_d(count) + (1 + u) gamma_d(rows) + u) * sum |x_i|``: for 6,000,001
    terms in chunks of 65,536, 8.5e-15 * sum |x_i|. Rows that fit in one chunk give one ``np.sum`` of
    the same terms: the same sum, bit for bit.
    """
    u = 2.0 ** -53

    def gamma(depth: int) -> float:
        return depth * u / (1 - depth * u)

    return (gamma(pairwise_depth(count)) + (1 + u) * gamma(pairwise_depth(rows)) + u) * abs_sum


def pairwise_depth(count: int) -> int:
    """A bound of the depth of numpy's pairwise summation tree for at most ``count`` contiguous float64
    terms, non-decreasing in ``count``. numpy's ``pairwise_sum`` adds up to 128 terms with 8 accumulators
    of up to 16 terms (depth 15), joins them in 3 levels and adds up to 7 leftovers (at most 25 in all);
    more it splits in two at a multiple of 8, each part at most ``count // 2 + 8`` terms, one level more.
    """
    depth = 25
    while count > 128:
        count = count // 2 + 8
        depth += 1
    return depth


def _sort_keys(values: NDArray[np.float64]) -> NDArray[np.uint64]:
    """uint64 keys in the order of the (non-NaN) floats: -0.0 just before +0.0."""
    bits = np.ascontiguousarray(values, dtype=np.float64).view(np.uint64)
    return bits ^ np.where(bits & _SIGN_BIT, _ALL_BITS, _SIGN_BIT)


def _float_of(key: int) -> np.float64:
    bits = np.uint64(key)
    bits = bits ^ _SIGN_BIT if bits & _SIGN_BIT else ~bits
    return np.array([bits], dtype=np.uint64).view(np.float64)[0]


def order_statistics(values: Callable[[], Iterable[NDArray[np.float64]]], ranks: Sequence[int],
                     limit_rows: int = CHUNK_ROWS, count: int | None = None) -> list[np.float64]:
    """The values of 0-based ``ranks`` in the sorted samples, exactly (as ``np.partition`` would place them),
    in memory bounded by ``limit_rows``.

    ``values()`` gives the samples (no NaN) anew, a block at a time; ``count``: how many, if known. A
    radix selection: each pass over the blocks counts, in a 65,536-bin histogram, the next 16 bits of an
    order-preserving key of the samples that share the bits fixed so far, and fixes the bin holding the
    rank; once at most ``limit_rows`` samples share them (or all 64 bits are fixed) a last pass collects
    them and partitions. At most 5 passes (and a count); memory: a histogram (512 KB) and at most
    ``limit_rows`` samples a rank, beside a block and its keys.
    Equal values compare equal whatever their order, but a rank that falls on zeros of both signs is
    -0.0 before +0.0 here, where ``np.partition`` may give either.

    Raises:
        ValueError: a rank outside [0, number of samples).
    """
    wanted = sorted(set(int(rank) for rank in ranks))
    count = sum(np.asarray(block).size for block in values()) if count is None else count
    if wanted and not 0 <= wanted[0] <= wanted[-1] < count:
        raise ValueError(f"ranks {list(ranks)} outside [0, {count}) samples")
    # per rank: bits fixed so far (the key's top 64 - shift bits), rank among the samples sharing them, their count
    state = {rank: (0, 64, rank, count) for rank in wanted}
    found: dict[int, np.float64] = {}
    while len(found) < len(wanted):
        open_ranks = [rank for rank in wanted if rank not in found]
        histograms = {rank: np.zeros(1 << _RADIX_BITS, dtype=np.int64) for rank in open_ranks
                      if state[rank][3] > limit_rows}
        collected: dict[int, list[NDArray[np.float64]]] = {rank: [] for rank in open_ranks if rank not in histograms}
        for block in values():
            block = np.asarray(block, dtype=float)
            keys = _sort_keys(block)
            for rank in open_ranks:
                prefix, shift, _, _ = state[rank]
                sharing = (slice(None) if shift == 64
                           else (keys >> np.uint64(shift)) == np.uint64(prefix))
                if rank in histograms:
                    digits = (keys[sharing] >> np.uint64(shift - _RADIX_BITS)) & np.uint64((1 << _RADIX_BITS) - 1)
                    histograms[rank] += np.bincount(digits.astype(np.intp), minlength=1 << _RADIX_BITS)
                else:
                    collected[rank].append(block[sharing])
        for rank, parts in collected.items():
            within = state[rank][2]
            found[rank] = np.partition(np.concatenate(parts), within)[within]
        for rank, histogram in histograms.items():
            prefix, shift, within, _ = state[rank]
            below = np.cumsum(histogram)
            digit = int(np.searchsorted(below, within, side="right"))
            within -= int(below[digit - 1]) if digit else 0
            prefix, shift = (prefix << _RADIX_BITS) | digit, shift - _RADIX_BITS
            state[rank] = (prefix, shift, within, int(histogram[digit]))
            if shift == 0:
                found[rank] = _float_of(prefix)
    return [found[int(rank)] for rank in ranks]


def percentiles(column: Column, q_pct: Sequence[float], rows: int = CHUNK_ROWS) -> NDArray[np.float64]:
    """``np.percentile(column[np.isfinite(column)], q_pct)`` (its default "linear" method), to the last
    bit, a chunk of ``rows`` at a time: the two order statistics around each virtual index, exact
    (:func:`order_statistics`), interpolated as numpy does (numpy 2's ``_lerp``). nan where there is no
    finite sample."""
    def finite() -> Iterator[NDArray[np.float64]]:
        for _, (block,) in blocks(column, rows=rows):
            yield block[np.isfinite(block)]

    count = sum(block.size for block in finite())
    quantiles = np.true_divide(np.asarray(q_pct, dtype=float), 100)
    if count == 0:
        return np.full(quantiles.shape, math.nan)
    virtual = (count - 1) * quantiles
    below = np.floor(virtual)
    last = virtual >= count - 1
    lower = np.where(last, count - 1, below).astype(np.intp)
    upper = np.where(last, count - 1, below + 1).astype(np.intp)
    gamma = virtual - below
    values = order_statistics(finite, [*lower, *upper], limit_rows=rows, count=count)
    a = np.array(values[:len(lower)], dtype=float)
    b = np.array(values[len(lower):], dtype=float)
    difference = b - a
    return np.where(gamma >= 0.5, b - difference * (1 - gamma), a + difference * gamma)


def _diffs(t_s: Column, start: int, rows: int) -> Iterator[NDArray[np.float64]]:
    """``np.diff(t_s[start:])``, a block at a time."""
    previous: NDArray[np.float64] = np.empty(0)
    for _, (t,) in blocks(t_s, start=start, rows=rows):
        yield np.diff(np.concatenate([previous, t]))
        previous = t[-1:]


def median_period_s(t_s: Column, start: int = 0, rows: int = CHUNK_ROWS) -> float:
    """``np.median(np.diff(t_s[start:]))`` to the last bit, a chunk at a time (the finite, increasing
    instants of :func:`time_where_chunked`)."""
    count = len(t_s) - start - 1
    if count < 1:
        raise ValueError(f"a median period needs at least 2 samples, got {count + 1}")
    middle = [(count - 1) // 2] if count % 2 else [count // 2 - 1, count // 2]
    middle_values = order_statistics(lambda: _diffs(t_s, start, rows), middle, rows, count=count)
    return float(np.mean(np.array(middle_values)))
