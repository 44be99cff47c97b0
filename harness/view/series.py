"""What a kind of loop shows in rerun: its series and its end-of-run marks, and what the recorder is told of a
compare (plain data, no rerun import)."""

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


#: What the clock and the bus did, for every kind (the trace's timing columns).
BUS_VIEW = "bus (s)"
BUS_SERIES = (
    Series("bus/latency", "loop_latency_s", "loop latency", "s"),
    Series("bus/tick_lateness", "tick_lateness_s", "tick lateness", "s"),
)


def views_of(kind, scenario) -> dict[str, tuple[Series, ...]]:
    """The views of ``scenario`` by its kind (a :class:`harness.loop.kind.LoopKind`), then the bus's."""
    return {**{name: tuple(group) for name, group in kind.views(scenario).items()}, BUS_VIEW: BUS_SERIES}


@dataclass(frozen=True)
class RecordingPlan:
    """What the recorder process is told of a compare, as plain data: it never imports the kinds
    (their import is ~0.3 s of every recorder's start-up).

    ``views``: the series by view, as :func:`views_of` gives them; ``marks``: the kind's end-of-run marks.
    """

    scenario_name: str
    control_period_s: float
    strategies: tuple[str, ...]
    views: dict[str, tuple[Series, ...]]
    marks: tuple[Mark, ...]

    @property
    def series(self) -> tuple[Series, ...]:
        """Every logged series, view after view."""
        return tuple(s for group in self.views.values() for s in group)
