"""What a study of ``hil reproduce`` gives back: each table or figure of a paper, the bench's result beside
the paper's, the difference and its measured cause.

A study (a module of :data:`harness.reproduce.STUDIES`) is a function ``study(context) -> list[Reproduction]``:
it runs what it needs into ``context.folder(name)`` and returns one :class:`Reproduction` per table or figure
of a paper. :mod:`harness.reproduce.page` lays them all out on one page.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The two papers, as the page names them.
ESPINA = "Espina et al."
GHOSHAL = "Ghoshal and John"


@dataclass(frozen=True)
class Comparison:
    """One number of a paper beside the bench's.

    ``paper`` None: the paper prints no number (a figure read by eye, or the bench's own reading); ``cause``:
    the measured cause of the difference, where there is one (a sentence the page prints beside it).
    ``tolerance``: the absolute difference the study accepts, in ``unit``; None: none is claimed.
    """

    quantity: str
    unit: str
    bench: float
    paper: float | None = None
    tolerance: float | None = None
    cause: str = ""

    @property
    def difference(self) -> float:
        """bench - paper (NaN without a paper value)."""
        return math.nan if self.paper is None else self.bench - self.paper

    @property
    def within(self) -> bool | None:
        """|bench - paper| <= tolerance; None where no tolerance or no paper value is given."""
        if self.tolerance is None or self.paper is None:
            return None
        return abs(self.difference) <= self.tolerance


@dataclass(frozen=True)
class Figure:
    """A figure the study drew (a PNG it wrote), with what it shows."""

    path: Path
    caption: str


@dataclass(frozen=True)
class Reproduction:
    """One table or figure of a paper on the bench.

    ``item``: as the paper numbers it ("Table II", "Fig. 13", "eq (9)"); ``runs``: the bench's run folders
    (each with its report.md and report.html) the numbers come from; ``notes``: what the page says of it
    beyond the numbers (the reading taken, what the paper does not print).
    """

    paper: str
    item: str
    title: str
    comparisons: tuple[Comparison, ...] = ()
    figures: tuple[Figure, ...] = ()
    runs: tuple[Path, ...] = ()
    notes: str = ""


@dataclass(frozen=True)
class StudyContext:
    """What a study is given: its own output folder (``hil reproduce``'s ``--out``/<study>), whether to run the
    shortened version (CI's) and a
    bench factory (``bench(folder)``: ``harness.api.Bench`` writing into ``folder``, no rerun file, no
    per-run page unless the study asks)."""

    out: Path
    quick: bool
    make_bench: Callable[..., Any] = field(repr=False)

    def folder(self, name: str) -> Path:
        """``out/name``, created."""
        path = self.out / name
        path.mkdir(parents=True, exist_ok=True)
        return path

    def bench(self, name: str, **options: Any):
        """A bench writing into ``out/name`` (``options`` are ``Bench``'s fields)."""
        return self.make_bench(self.folder(name), **options)


@dataclass(frozen=True)
class StudyOutcome:
    """One study's reproductions, its wall time, and its error if it failed."""

    name: str
    reproductions: tuple[Reproduction, ...]
    wall_s: float
    error: str = ""
