"""What report.html's figures are made of: a run's trace read back a chunk at a time, decimated to a min/max
envelope, and matplotlib figures (Agg, imported only when a figure is made: ``import harness.bench`` and
``hil --help`` never load matplotlib).

A kind draws its own figures (:meth:`harness.loop.kind.LoopKind.page_figures`, in its folder's ``page.py``)
from a :class:`PageTraces`; :mod:`harness.report_page` lays them out.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.record.trace import read_trace_csv
from harness.view.series import STRATEGY_COLOURS

#: Points across a plot's width: a window of more samples than twice this is drawn as the min and max of each
#: of this many bins of time (every extreme kept, the cost bounded whatever the run's length).
ENVELOPE_BINS = 1500
#: Rows read from a trace file at a time (its columns in memory: at most this many rows).
READ_ROWS = 1 << 16
#: A trace file of at most this many bytes is read once and kept for every figure (about 100,000 rows of the
#: speed loop's 18 columns: 14 MB of float64).
CACHED_BYTES = 32 << 20
#: Figure width in inches and resolution of the PNGs: 1000 px across, what a page's column shows.
FIGURE_WIDTH_IN = 10.0
FIGURE_DPI = 100


@dataclass(frozen=True)
class PageFigure:
    """One figure of report.html: its title, a line on what it shows, and the matplotlib figure."""

    title: str
    caption: str
    figure: Any  # matplotlib.figure.Figure


def envelope(t_s: np.ndarray, values: np.ndarray, t_from_s: float, t_to_s: float,
             bins: int = ENVELOPE_BINS) -> tuple[np.ndarray, np.ndarray]:
    """The samples of ``values`` in [t_from_s, t_to_s], or, if more than ``2 * bins``, the min and max of
    each of ``bins`` equal spans of time, in turn (a polyline through every bin's extremes: the picture
    of the whole, at a bounded cost). NaN samples are left out; a bin without a finite one is NaN."""
    inside = (t_s >= t_from_s) & (t_s <= t_to_s)
    t, y = t_s[inside], values[inside]
    if len(t) <= 2 * bins:
        return t, y
    return _bin_extremes(t, y, t_from_s, t_to_s, bins)


def _bin_extremes(t: np.ndarray, y: np.ndarray, t_from_s: float, t_to_s: float,
                  bins: int) -> tuple[np.ndarray, np.ndarray]:
    lows, highs = _empty_bins(bins)
    _fold(lows, highs, t, y, t_from_s, t_to_s)
    return _polyline(lows, highs, t_from_s, t_to_s)


def _empty_bins(bins: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full(bins, np.inf), np.full(bins, -np.inf)


def _fold(lows: np.ndarray, highs: np.ndarray, t: np.ndarray, y: np.ndarray, t_from_s: float,
          t_to_s: float) -> None:
    """Fold samples into the bins' running min and max."""
    finite = np.isfinite(y) & (t >= t_from_s) & (t <= t_to_s)
    bins = len(lows)
    index = np.minimum(((t[finite] - t_from_s) / (t_to_s - t_from_s) * bins).astype(np.int64), bins - 1)
    np.minimum.at(lows, index, y[finite])
    np.maximum.at(highs, index, y[finite])


def _polyline(lows: np.ndarray, highs: np.ndarray, t_from_s: float, t_to_s: float) -> tuple[np.ndarray, np.ndarray]:
    bins = len(lows)
    centres = t_from_s + (np.arange(bins) + 0.5) * (t_to_s - t_from_s) / bins
    empty = ~np.isfinite(lows)
    lows, highs = np.where(empty, np.nan, lows), np.where(empty, np.nan, highs)
    return np.repeat(centres, 2), np.column_stack([lows, highs]).ravel()


class PageTraces:
    """The traces of a run's folder, by strategy (report.json's ``results[s]["files"]["trace"]``), for
    figures: a window of columns, decimated (:meth:`series`), or every row a chunk at a time (:meth:`chunks`).

    A trace file of at most :data:`CACHED_BYTES` is read once; a longer one is read :data:`READ_ROWS` rows at
    a time on each call, so the memory stays bounded whatever the run's length."""

    def __init__(self, folder: Path, results: Mapping[str, Mapping[str, Any]], period_s: float) -> None:
        self.folder = folder
        self.period_s = period_s
        self.files: dict[str, Path] = {}
        for name, result in results.items():
            trace = (result.get("files") or {}).get("trace")
            if trace and (folder / trace).is_file() and _has_rows(folder / trace):
                self.files[name] = folder / trace
        self._cache: dict[str, dict[str, np.ndarray]] = {}

    @property
    def strategies(self) -> list[str]:
        """The strategies whose trace file is there with a row at least (an interrupted compare's first ones)."""
        return list(self.files)

    def chunks(self, strategy: str, columns: Sequence[str]) -> Iterator[dict[str, np.ndarray]]:
        """Every row of ``columns`` (and ``t_s``): the whole file at once if it is kept (:meth:`_whole`), else
        :data:`READ_ROWS` rows at a time."""
        names = ["t_s", *(c for c in columns if c != "t_s")]
        whole = self._whole(strategy)
        if whole is not None:
            yield {name: whole[name] for name in names}
            return
        yield from read_csv_chunks(self.files[strategy], names)

    def _whole(self, strategy: str) -> dict[str, np.ndarray] | None:
        """The trace, read once and kept, if its file is at most :data:`CACHED_BYTES`; else None."""
        if strategy not in self._cache and self.files[strategy].stat().st_size <= CACHED_BYTES:
            self._cache[strategy] = read_trace_csv(self.files[strategy])
        return self._cache.get(strategy)

    def series(self, strategy: str, column: str, t_from_s: float, t_to_s: float,
               bins: int = ENVELOPE_BINS) -> tuple[np.ndarray, np.ndarray]:
        """``column`` over [t_from_s, t_to_s]: its samples, or their min/max envelope (:func:`envelope`)."""
        if not t_to_s > t_from_s:
            return np.empty(0), np.empty(0)
        whole = self._whole(strategy)
        if whole is not None:
            return envelope(whole["t_s"], whole[column], t_from_s, t_to_s, bins)
        rows = (t_to_s - t_from_s) / self.period_s + 1
        if rows <= 2 * bins:
            t_parts, y_parts = [], []
            for chunk in self.chunks(strategy, [column]):
                inside = (chunk["t_s"] >= t_from_s) & (chunk["t_s"] <= t_to_s)
                t_parts.append(chunk["t_s"][inside])
                y_parts.append(chunk[column][inside])
            return np.concatenate(t_parts or [np.empty(0)]), np.concatenate(y_parts or [np.empty(0)])
        lows, highs = _empty_bins(bins)
        for chunk in self.chunks(strategy, [column]):
            _fold(lows, highs, chunk["t_s"], chunk[column], t_from_s, t_to_s)
        return _polyline(lows, highs, t_from_s, t_to_s)

    def end_s(self, strategy: str) -> float:
        """The last tick's time of a trace (NaN if it has none)."""
        last = math.nan
        for chunk in self.chunks(strategy, []):
            if len(chunk["t_s"]):
                last = float(chunk["t_s"][-1])
        return last


def read_csv_chunks(path: Path, names: Sequence[str], rows: int = READ_ROWS) -> Iterator[dict[str, np.ndarray]]:
    """The columns ``names`` of a CSV file with a header (a trace, a timing file), ``rows`` rows at a time:
    bounded memory whatever the file's length."""
    with path.open() as file:
        header = file.readline().strip().split(",")
        use = [header.index(name) for name in names]
        while True:
            data = np.loadtxt(file, delimiter=",", ndmin=2, dtype=np.float64, max_rows=rows, usecols=use)
            if data.size == 0:
                return
            yield {name: np.ascontiguousarray(data[:, i]) for i, name in enumerate(names)}
            if len(data) < rows:
                return


def _has_rows(path: Path) -> bool:
    """A trace file with a row under its header (a run that failed before its first tick has none)."""
    with path.open() as file:
        file.readline()
        return bool(file.readline().strip())


def colours(strategies: Sequence[str]) -> dict[str, str]:
    """A colour per strategy, the same in every figure of a page and in the rerun recording
    (:data:`~harness.view.series.STRATEGY_COLOURS`)."""
    return {name: "#{:02x}{:02x}{:02x}".format(*STRATEGY_COLOURS[i % len(STRATEGY_COLOURS)])
            for i, name in enumerate(strategies)}


def new_figure(rows: int = 1, height_in: float = 3.6, sharex: bool = True, columns: int = 1):
    """A matplotlib figure of ``rows`` axes stacked, ``height_in`` each, drawn by Agg (pyplot is never used,
    so no figure is kept anywhere once it is drawn); ``columns`` > 1: that many side by side in each row,
    the axes row by row. Fixed margins: matplotlib's constrained layout would cost a third of the page's
    time."""
    from matplotlib.figure import Figure

    height = height_in * rows
    figure = Figure(figsize=(FIGURE_WIDTH_IN, height), dpi=FIGURE_DPI)
    figure.subplots_adjust(left=0.85 / FIGURE_WIDTH_IN, right=1 - 0.2 / FIGURE_WIDTH_IN, top=1 - 0.35 / height,
                           bottom=0.5 / height, hspace=0.85 / height_in, wspace=1.1 * columns / FIGURE_WIDTH_IN)
    axes = figure.subplots(rows, columns, sharex=sharex, squeeze=False).ravel()
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return figure, list(axes)


def padded(low: float, high: float, margin: float = 0.08) -> tuple[float, float]:
    """[low, high] widened by ``margin`` of its span on each side (a span of zero: by 1 each side)."""
    span = high - low
    if not span > 0:
        return low - 1.0, high + 1.0
    return low - margin * span, high + margin * span


def png_bytes(figure) -> bytes:
    """The figure as a PNG (Agg)."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=FIGURE_DPI)
    return buffer.getvalue()
