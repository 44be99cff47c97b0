"""The plug-in interface of a kind of loop.

The shared mechanism (:mod:`harness.loop`: the START/STOP handshake, the
counters, the lockstep and realtime clocks, the timing accounting, the fault
latch, the controller node's state machine) knows no kind. A kind (one folder
under ``harness/kinds/``) declares, as a :class:`LoopKind`:

* its scenario schema (:meth:`LoopKind.parse`),
* its frames: which DBC message plays each role of the protocol
  (:class:`~harness.loop.roles.FrameRoles`, ``docs/protocol.md``),
* its plant side (a :class:`~harness.loop.side.LoopSide`) and its controller
  node (a :class:`~harness.loop.node.NodeBase`) with its reference strategies,
* its trace columns, its scores, its report rows, its figures on report.html and its rerun views.

The bench, the CLI, the report and the recorder ask the kind; none of them
branches on a kind's name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from harness.ecu.quantities import EcuRoles, Motor
from harness.loop.roles import FrameRoles
from harness.view.series import Mark, Series, Zoom

if TYPE_CHECKING:  # annotations only: the mechanism's modules import this one
    import can

    from harness.loop.node import NodeBase
    from harness.loop.side import LoopSide
    from harness.plotting import PageFigure, PageTraces
    from harness.record.frame_log import FrameLog
    from harness.record.trace import Trace
    from harness.schema import ScenarioHead
    from harness.wire.codec import Codec


class LoopKind(ABC):
    """A kind of loop, as the bench, the CLI, the report and the recorder see it.

    ========================  ===================================================
    attribute                 what
    ========================  ===================================================
    name                      the scenario file's ``[scenario] kind``
    frames                    its FrameRoles
    columns                   its trace columns, in file order
    strategies                every reference strategy its node can run
    law_interface             what your own controller implements
    metric_units              every score a result has, and its unit
    series_views, end_marks   what :meth:`views` and :meth:`marks` give
    ========================  ===================================================
    """

    name: ClassVar[str]
    frames: ClassVar[FrameRoles]
    columns: ClassVar[tuple[str, ...]]
    strategies: ClassVar[tuple[str, ...]]
    metric_units: ClassVar[Mapping[str, str]]
    #: the interface your own controller keeps (harness.controllers.interface)
    law_interface: ClassVar[type]
    #: what an ECU on its own protocol may exchange with this loop (None: no ECU can be mapped onto it)
    ecu_roles: ClassVar[EcuRoles | None] = None
    series_views: ClassVar[Mapping[str, Sequence[Series]]] = {}
    end_marks: ClassVar[Sequence[Mark]] = ()

    # -- the scenario ---------------------------------------------------------

    @abstractmethod
    def parse(self, path: Path, raw: dict[str, Any], sha256: str) -> ScenarioHead:
        """The scenario of a file whose ``[scenario] kind`` is this kind; ScenarioError (one line) if wrong."""

    def default_strategies(self, scenario: ScenarioHead) -> list[str]:
        """What ``hil compare`` runs."""
        return list(self.strategies)

    # -- the two sides of the bus ---------------------------------------------

    @abstractmethod
    def make_side(self, scenario: ScenarioHead, bus: can.BusABC, codec: Codec, frame_log: FrameLog,
                  trace: Trace, **hooks: Any) -> LoopSide:
        """The plant's side of the bus (``hooks``: LoopSide's ``liveness``, ``on_start``, ``pump``)."""

    @abstractmethod
    def make_node(self, bus: can.BusABC, codec: Codec, scenario: ScenarioHead, strategy: str,
                  **options: Any) -> NodeBase:
        """The reference controller node of ``strategy`` on ``bus`` (``options``: NodeBase's)."""

    @abstractmethod
    def make_law_node(self, bus: can.BusABC, codec: Codec, scenario: ScenarioHead, law: Any,
                      **options: Any) -> NodeBase:
        """The node that runs your own controller ``law`` (:mod:`harness.controllers.interface`) on ``bus``."""

    def ecu_motor(self, scenario: ScenarioHead) -> Motor:
        """The pole pairs and torque constant an ECU's units may need (erpm, a current command)."""
        raise NotImplementedError

    # -- scores and reports ---------------------------------------------------

    @abstractmethod
    def score(self, scenario: ScenarioHead, strategy: str, columns: Mapping[str, np.ndarray],
              codec: Codec) -> dict[str, Any]:
        """The run's scores from its trace: every key of ``metric_units`` (NaN where undefined)."""

    @abstractmethod
    def paper(self, scenario: ScenarioHead) -> dict[str, Any]:
        """What the paper says of this scenario (report.json's ``paper``)."""

    def paper_scores(self, scenario: ScenarioHead, strategy: str) -> dict[str, float]:
        """The paper's values of ``strategy``'s scores, in the scores' units (a key left out: none given)."""
        return {}

    @abstractmethod
    def table_rows(self, results: Mapping[str, Mapping[str, Any]], paper: Mapping[str, Any]) -> list[list[str]]:
        """The comparison table: a row per score (its label first), a column per strategy."""

    @abstractmethod
    def summary_lines(self, report: Mapping[str, Any], table: str) -> list[str]:
        """report.md's section around the comparison ``table`` (markdown)."""

    def result_lines(self, result: Mapping[str, Any]) -> list[str]:
        """Extra report.md lines of one strategy's result (after its scores)."""
        return []

    def event_tables(self, report: Mapping[str, Any]) -> list[tuple[str, list[list[str]]]]:
        """The scored events of a scenario that has several (report.json's content in ``report``): a table
        each, its title and its rows (a label first, a column per strategy), shown by report.md, report.html
        and under hil's table; none by default."""
        return []

    @abstractmethod
    def headline(self, scenario: ScenarioHead, mode: str) -> str:
        """The line ``hil run``/``hil compare`` prints above the table."""

    def page_figures(self, scenario: ScenarioHead, report: Mapping[str, Any],
                     traces: PageTraces) -> list[PageFigure]:
        """report.html's figures of the runs in ``report`` (report.json's content) from their ``traces``
        (:mod:`harness.plotting`: read back from the run's folder, decimated); none by default. Called only
        once some run has a trace; matplotlib is imported then, by :mod:`harness.plotting`."""
        return []

    # -- rerun ----------------------------------------------------------------

    def views(self, scenario: ScenarioHead) -> Mapping[str, Sequence[Series]]:
        """What the recorder logs from the trace, grouped as a single run's blueprint stacks them."""
        return self.series_views

    def marks(self, scenario: ScenarioHead) -> Sequence[Mark]:
        """What is logged once a run ends (limits, score markers), and in which view."""
        return self.end_marks

    def mark_values(self, scenario: ScenarioHead, metrics: Mapping[str, Any],
                    t_end_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each mark's (times in s, values), by path; a mark without values is left out."""
        return {}

    def event_log(self, scenario: ScenarioHead, strategy: str,
                  metrics: Mapping[str, Any]) -> list[tuple[float, str, str]]:
        """Lines of the recording's ``/events`` log from a run's scores (time in s, ``INFO``/``WARN``/``ERROR``,
        text): each scored event's; none by default."""
        return []

    def zoom(self, scenario: ScenarioHead, results: Mapping[str, Mapping[str, Any]] | None) -> Zoom | None:
        """The compare view's panel zoomed on what the comparison is about, from the scores of each strategy
        (``results``: its metrics, by strategy) once the compare has ended, or guessed from the scenario
        alone (None) as it starts; None: nothing is zoomed."""
        return None
