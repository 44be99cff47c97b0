"""What a kind of loop shows in rerun: its series and its end-of-run marks (plain data, no rerun import)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Series:
    """One logged signal: its entity path under the strategy, the trace column, its label and unit.

    ``in_compare``: it gets a view of its own, every strategy overlaid, when several strategies run;
    ``compare_share``: that view's height, relative to the others' (1).
    """

    path: str
    column: str
    label: str
    unit: str
    in_compare: bool = True
    compare_share: int = 1


@dataclass(frozen=True)
class Mark:
    """Something known once a run ends (a limit, a score's instant), logged under ``path``.

    ``style``: ``line``, ``thin`` (a band or a limit) or ``points`` (diamonds);
    ``view``: the single-run view (a key of the kind's views) it is drawn in.
    """

    path: str
    label: str
    style: str
    view: str
