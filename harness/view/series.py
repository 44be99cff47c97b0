"""What a kind of loop shows in rerun: its series, its end-of-run marks, the panel a compare zooms on, and what
the recorder is told of a compare (plain data, no rerun import)."""

from __future__ import annotations

from dataclasses import dataclass


#: One colour per strategy, in the order a compare runs them, the same in rerun and on report.html
#: (matplotlib's tab10 cycle, as RGB).
STRATEGY_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                    (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


@dataclass(frozen=True)
class Series:
    """One logged signal: its entity path under the strategy, the trace column, its label and unit.

    ``in_compare``: it gets a view of its own, every strategy overlaid, when several strategies run;
    ``compare_share``: that view's height, relative to the others' (1); ``compare_shown``: that view is shown
    (False: it is in the blueprint, hidden, for the viewer's blueprint panel to show; a compare's screen
    holds the few views whose legends fit). ``common``: the scenario's, the
    same in every strategy's run (a reference): drawn in grey, named without a strategy; ``drawn_on``: a
    compare draws it once (the first strategy's) in the view of the compared series at that path.
    """

    path: str
    column: str
    label: str
    unit: str
    in_compare: bool = True
    compare_share: int = 1
    compare_shown: bool = True
    common: bool = False
    drawn_on: str = ""


@dataclass(frozen=True)
class Mark:
    """Something known once a run ends (a limit, a score's instant), logged under ``path``.

    ``style``: ``line``, ``thin`` (a band or a limit) or ``points`` (diamonds);
    ``view``: the single-run view (a key of the kind's views) it is drawn in; ``drawn_on``: the compared
    series (its path) in whose compare view it is drawn, each strategy's in its colour ("" none);
    ``common``: the scenario's, the same for every strategy (a limit): drawn once, in grey.
    """

    path: str
    label: str
    style: str
    view: str
    drawn_on: str = ""
    common: bool = False


@dataclass(frozen=True)
class Zoom:
    """A compare's panel zoomed on what the comparison is about, as Espina et al.'s Fig. 13 zooms on the
    step response's overshoots: the compared series at ``path``, from ``time_s[0]`` to ``time_s[1]`` (s on
    the scenario's timeline) and from ``value[0]`` to ``value[1]`` (its unit). The recorder shows it above a
    panel of the whole run."""

    path: str
    time_s: tuple[float, float]
    value: tuple[float, float]


#: What the clock and the bus did, for every kind (the trace's timing columns): wall-clock figures, logged
#: in realtime only (lockstep's round trip is the host's speed, and it has no deadlines).
BUS_VIEW = "bus (s)"
BUS_SERIES = (
    Series("bus/latency", "loop_latency_s", "loop latency", "s"),
    Series("bus/tick_lateness", "tick_lateness_s", "tick lateness", "s"),
)
WALL_CLOCK_MODES = ("realtime",)


def views_of(kind, scenario, mode: str = "lockstep") -> dict[str, tuple[Series, ...]]:
    """The views of ``scenario`` by its kind (a :class:`harness.loop.kind.LoopKind`), then the bus's in a
    ``mode`` on the wall clock."""
    views = {name: tuple(group) for name, group in kind.views(scenario).items()}
    return {**views, BUS_VIEW: BUS_SERIES} if mode in WALL_CLOCK_MODES else views


@dataclass(frozen=True)
class RecordingPlan:
    """What the recorder process is told of a compare, as plain data: it never imports the kinds
    (their import is ~0.3 s of every recorder's start-up).

    ``views``: the series by view, as :func:`views_of` gives them; ``marks``: the kind's end-of-run marks;
    ``zoom``: the kind's guess from the scenario alone (its scores come at the compare's end), or None.
    """

    scenario_name: str
    control_period_s: float
    strategies: tuple[str, ...]
    views: dict[str, tuple[Series, ...]]
    marks: tuple[Mark, ...]
    zoom: Zoom | None = None

    @property
    def series(self) -> tuple[Series, ...]:
        """Every logged series, view after view."""
        return tuple(s for group in self.views.values() for s in group)
