"""sweep.html, sweep.md and the summary of a sweep (harness.sweep.page), from results tables built by hand.

The independent references: scores that are closed forms of the axes' values (a score linear in each axis,
so its spread over an axis is |slope| x the axis's span and its relative spread that over the value at the
base, exactly), a least-squares slope computed here from its definition, and the page parsed with the
standard library's html.parser (never the module that wrote it).
"""

from __future__ import annotations

import base64
import json
import math
from html.parser import HTMLParser
from pathlib import Path

import pytest

from harness.sweep.page import ranking, ranking_text, write_page
from harness.sweep.spec import load_sweep

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
INERTIA = "plant.motor.inertia_kg_m2"
FRICTION = "plant.motor.friction_nm_s_rad"
LIMIT = "controller.torque_limit_nm"
BASE_VALUES = {INERTIA: 1.07e-3, FRICTION: 1.2e-3, LIMIT: 1.6}
SCORES = ["overshoot", "overshoot_pct", "settling_time_s"]
UNITS = {"overshoot": "rad/s", "overshoot_pct": "%", "settling_time_s": "s"}
#: Per strategy, each score = a * inertia factor + c * friction + e * torque limit + b: (a, c, e, b) per
#: score; the spread over the inertia axis is |a| x its span. conditioned's |a| is below tracking's in
#: overshoot and settling time, above it in overshoot_pct.
SLOPES = {
    "clamp": {"overshoot": (2.0, 100.0, 0.5, 10.0), "overshoot_pct": (1.0, 50.0, 0.1, 5.0),
              "settling_time_s": (0.010, 1.0, 0.002, 0.05)},
    "conditioned": {"overshoot": (-0.5, 300.0, 0.2, 8.0), "overshoot_pct": (3.0, 20.0, 0.3, 4.0),
                    "settling_time_s": (0.002, 2.0, 0.001, 0.04)},
    "tracking": {"overshoot": (4.0, 200.0, 1.0, 6.0), "overshoot_pct": (-2.0, 10.0, 0.2, 9.0),
                 "settling_time_s": (-0.020, 3.0, 0.004, 0.06)},
}
STRATEGIES = list(SLOPES)


class Page(HTMLParser):
    """What a test reads of a page: its title, its images' sources, its links, its tables by id (rows of
    cell texts), and anything that would fetch (a script, a remote reference)."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.title = ""
        self.sources: list[str] = []
        self.links: list[str] = []
        self.scripts = 0
        self.tables: dict[str, list[list[str]]] = {}
        self._in_title = False
        self._table: str | None = None
        self._cell: list[str] | None = None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "title":
            self._in_title = True
        elif tag == "img":
            self.sources.append(attrs.get("src", ""))
        elif tag == "a":
            self.links.append(attrs.get("href", ""))
        elif tag == "script":
            self.scripts += 1
        elif tag == "table" and attrs.get("id"):
            self._table = attrs["id"]
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table:
            self._cell = []

    def handle_endtag(self, tag):
        if tag == "title":
            self._in_title = False
        elif tag == "table":
            self._table = None
        elif tag in ("td", "th") and self._table and self._cell is not None:
            self.tables[self._table][-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._in_title:
            self.title += data
        if self._cell is not None:
            self._cell.append(data)


def sweep_file(tmp_path: Path, axes: list[str], sample: str = "grid", points: int = 0) -> Path:
    head = (f'[sweep]\nname = "mismatch"\ndescription = "Table II\'s step, the plant away from the tuning"\n'
            f'scenario = "espina_table2_no_load"\nstrategies = {json.dumps(STRATEGIES)}\nsample = "{sample}"\n')
    if sample == "random":
        head += f"points = {points}\nseed = 7\n"
    path = tmp_path / "sweep.toml"
    path.write_text(head + "".join(axes))
    return path


INERTIA_AXIS = f'[[axes]]\npath = "{INERTIA}"\nrelative = true\nvalues = [0.5, 0.75, 1.0, 1.25, 1.5]\n'
FRICTION_AXIS = f'[[axes]]\npath = "{FRICTION}"\nvalues = [0.0, 0.001, 0.004]\n'
LIMIT_AXIS = f'[[axes]]\npath = "{LIMIT}"\nvalues = [1.2, 1.6]\n'


def closed_form(strategy: str, score: str, values: dict[str, float]) -> float:
    a, c, e, b = SLOPES[strategy][score]
    return a * values[INERTIA] + c * values.get(FRICTION, 0.0) + e * values.get(LIMIT, 0.0) + b


def make_rows(spec, broken=None) -> list[dict]:
    """A row per point and strategy in the table's order, the scores the closed form; ``broken(row)`` may
    change a row (a failure, a fault, a NaN)."""
    rows = []
    for point in spec.points():
        values = dict(point.values)
        for strategy in STRATEGIES:
            row = {"point": point.index, "strategy": strategy, **values, "complete": True, "fault": "",
                   "error": "", "attempts": 1, **{s: closed_form(strategy, s, values) for s in SCORES}}
            rows.append(broken(row) if broken else row)
    return rows


def status_of(spec, rows, complete=True, scores=SCORES) -> dict:
    return {"complete": complete, "executor": "process pool, 2 workers", "points": len(spec.points()),
            "runs_total": len(spec.points()) * len(STRATEGIES), "runs_done": len(rows),
            "runs_failed": sum(bool(row["error"]) for row in rows), "seconds": 12.5, "base_values": BASE_VALUES,
            "scores": list(scores), "units": UNITS, "scenario": "espina_table2_no_load", "seed": spec.seed}


def written(tmp_path, axes, rows_of=make_rows, complete=True, scores=SCORES, **sweep):
    """The page and summary of a sweep file of ``axes``, its rows ``rows_of(spec)``, plotting ``scores``."""
    spec = load_sweep(sweep_file(tmp_path, axes, **sweep))
    rows = rows_of(spec)
    out = tmp_path / "out"
    summary = write_page(spec, rows, out, status_of(spec, rows, complete, scores))
    json.dumps(summary, allow_nan=False)  # sweep.json takes it as it is
    return spec, rows, summary, Page((out / "sweep.html").read_text()), (out / "sweep.md").read_text()


def assert_self_contained(page: Page, text_of_page: str) -> None:
    assert page.scripts == 0
    assert "http://" not in text_of_page and "https://" not in text_of_page
    for source in page.sources:
        assert source.startswith("data:image/png;base64,")
        assert base64.b64decode(source.split(",", 1)[1]).startswith(PNG_MAGIC)
    assert set(page.links) == {"results.csv", "sweep.json", "sweep.md"}


def test_one_axis_spreads_relative_spreads_and_ranking_are_the_closed_forms(tmp_path):
    _, _, summary, page, markdown = written(tmp_path, [INERTIA_AXIS])
    over = summary["axes"][INERTIA]
    for strategy in STRATEGIES:
        for score in SCORES:
            a, _, _, b = SLOPES[strategy][score]
            cell = over["strategies"][strategy][score]
            assert cell["spread"] == pytest.approx(abs(a) * 1.0, rel=1e-12)
            assert cell["min"] == pytest.approx(min(a * 0.5 + b, a * 1.5 + b), rel=1e-12)
            assert cell["relative_spread"] == pytest.approx(abs(a) / abs(a + b), rel=1e-12)
            assert (cell["n"], cell["missing"]) == (5, 0)
    for score in SCORES:
        assert over["ranking"][score] == sorted(STRATEGIES, key=lambda s: abs(SLOPES[s][score][0]))
    assert summary["bases"][INERTIA]["nearest"] == 1.0
    # the claim: conditioned's spread is the smaller in overshoot (0.5 vs 4) and settling (2 vs 20 ms)
    assert "smaller than that of tracking in 2 of 3 scores" in over["claim"]
    assert "overshoot 0.5 vs 4 rad/s" in over["claim"] and "settling_time 2 vs 20 ms" in over["claim"]
    assert "conditioned ranks 1, 3, 1 against tracking's 3, 2, 3" in over["claim"]
    # the headline table: a row per strategy, the spread in the score's display unit and its rank
    table = page.tables["dependence-1"]
    assert table[0] == ["strategy", "overshoot (rad/s)", "overshoot_pct (%)", "settling_time (ms)"]
    assert [row[0] for row in table[1:]] == [*STRATEGIES, "ranking"]
    assert table[3][3].startswith("20 (") and table[3][3].endswith("#3")   # tracking's settling: 20 ms
    assert "INCOMPLETE" not in page.title and page.title.startswith("Sweep mismatch")
    assert len(page.sources) == 1                                          # one axis, no heat map
    assert "## Parameter dependence" in markdown and over["claim"] in markdown


@pytest.fixture(scope="module")
def two_axes(tmp_path_factory):
    """A complete 3 x 5 grid over inertia and friction: (summary, page, the page's text)."""
    folder = tmp_path_factory.mktemp("two_axes")
    _, _, summary, page, _ = written(folder, [INERTIA_AXIS, FRICTION_AXIS])
    return summary, page, (folder / "out" / "sweep.html").read_text()


def test_two_axis_grid_holds_the_other_axis_at_its_base_and_draws_heat_maps(two_axes):
    summary, page, _ = two_axes
    friction_base = 0.001                                                  # the value nearest 1.2e-3
    assert summary["axes"][INERTIA]["held"] == {FRICTION: friction_base}
    assert summary["axes"][FRICTION]["held"] == {INERTIA: 1.0}
    for strategy in STRATEGIES:
        a, c, _, b = SLOPES[strategy]["overshoot"]
        at_base = a * 1.0 + c * friction_base + b
        inertia = summary["axes"][INERTIA]["strategies"][strategy]["overshoot"]
        friction = summary["axes"][FRICTION]["strategies"][strategy]["overshoot"]
        whole = summary["whole_sample"]["strategies"][strategy]["overshoot"]
        assert inertia["spread"] == pytest.approx(abs(a), rel=1e-12)
        assert inertia["relative_spread"] == pytest.approx(abs(a) / abs(at_base), rel=1e-12)
        assert friction["spread"] == pytest.approx(abs(c) * 0.004, rel=1e-12)
        assert whole["spread"] == pytest.approx(abs(a) + abs(c) * 0.004, rel=1e-12)
        assert (inertia["points"], friction["points"], whole["points"]) == (5, 3, 15)
    assert summary["whole_sample"]["ranking"]["overshoot"] == ["conditioned", "clamp", "tracking"]
    # a figure per axis, a heat map per score (a panel per strategy)
    assert len(page.sources) == 2 + len(SCORES)
    assert {"dependence-1", "dependence-2", "dependence-all"} <= set(page.tables)


def test_three_axis_grid_holds_two_axes_and_maps_the_first_two(tmp_path):
    _, _, summary, page, _ = written(tmp_path, [INERTIA_AXIS, FRICTION_AXIS, LIMIT_AXIS], scores=["settling_time_s"])
    assert summary["axes"][LIMIT]["held"] == {INERTIA: 1.0, FRICTION: 0.001}
    for strategy in STRATEGIES:
        e = SLOPES[strategy]["settling_time_s"][2]
        assert summary["axes"][LIMIT]["strategies"][strategy]["settling_time_s"]["spread"] == \
            pytest.approx(abs(e) * 0.4, rel=1e-9)
    assert summary["reference_point"]["values"] == {INERTIA: 1.0, FRICTION: 0.001, LIMIT: 1.6}
    assert len(page.sources) == 3 + 1


def test_a_random_sample_is_over_every_point_with_the_least_squares_slope(tmp_path):
    spec, rows, summary, page, _ = written(tmp_path, [INERTIA_AXIS.replace("values = [0.5, 0.75, 1.0, 1.25, 1.5]",
                                                                            "linear = { start = 0.5, stop = 1.5, "
                                                                            "count = 3 }"), FRICTION_AXIS],
                                           sample="random", points=25)
    for strategy in STRATEGIES:
        mine = [row for row in rows if row["strategy"] == strategy]
        for axis in (INERTIA, FRICTION):
            x = [row[axis] for row in mine]
            y = [row["overshoot"] for row in mine]
            mx, my = sum(x) / len(x), sum(y) / len(y)
            slope = sum((xi - mx) * (yi - my) for xi, yi in zip(x, y)) / sum((xi - mx) ** 2 for xi in x)
            cell = summary["axes"][axis]["strategies"][strategy]["overshoot"]
            assert cell["slope"] == pytest.approx(slope, rel=1e-9)
            assert cell["spread"] == pytest.approx(max(y) - min(y), rel=1e-12)
            assert cell["points"] == 25
    assert "every point of the random sample" in summary["axes"][INERTIA]["over"]
    assert len(page.sources) == 2                                          # scatters, no heat map


def test_failed_faulted_and_unsettled_runs_are_counted_and_left_out(tmp_path):
    def broken(row):
        if row["strategy"] == "clamp":                                     # every run of one strategy fails
            return {**row, "error": "the controller did not start", **{s: math.nan for s in SCORES}}
        if row["strategy"] == "conditioned" and row[INERTIA] == 1.5:       # a fault, its scores far off
            return {**row, "fault": "overcurrent", "overshoot": 1e6}
        if row["strategy"] == "tracking" and row[INERTIA] == 0.5:          # never settled
            return {**row, "settling_time_s": math.nan}
        return row

    _, rows, summary, page, markdown = written(tmp_path, [INERTIA_AXIS], rows_of=lambda spec: make_rows(spec, broken))
    over = summary["axes"][INERTIA]
    assert summary["runs"]["failed"] == 5 and summary["runs"]["faulted"] == 1
    assert all(over["strategies"]["clamp"][s]["spread"] is None for s in SCORES)
    assert all("clamp" not in over["ranking"][s] for s in SCORES)
    conditioned = over["strategies"]["conditioned"]["overshoot"]
    assert conditioned["spread"] == pytest.approx(0.5 * 0.75, rel=1e-12)  # 0.5 to 1.25, the fault left out
    assert conditioned["missing"] == 1
    settling = over["strategies"]["tracking"]["settling_time_s"]
    assert settling["spread"] == pytest.approx(0.020 * 0.75, rel=1e-12) and settling["missing"] == 1
    # missing a value ranks after every strategy that has them all: conditioned after tracking in overshoot
    assert over["ranking"]["overshoot"] == ["tracking", "conditioned"]
    header = {row[0]: row[1] for row in page.tables["header"]}
    assert header["runs"].startswith("15 of 15 done, 5 failed; in the table: 5 failed, 1 faulted, 0 incomplete")
    assert "5 failed, 1 faulted" in markdown
    listed = page.tables["runs"][1:]
    assert len(listed) == 6 and {row[1] for row in listed} == {"clamp", "conditioned"}


def test_an_incomplete_sweep_says_so_and_draws_what_it_has(tmp_path):
    _, _, summary, page, markdown = written(tmp_path, [INERTIA_AXIS, FRICTION_AXIS], complete=False,
                                            rows_of=lambda spec: make_rows(spec)[:4 * len(STRATEGIES)],
                                            scores=["overshoot"])
    assert page.title.endswith("(INCOMPLETE)") and markdown.startswith("# Sweep mismatch")
    assert "(INCOMPLETE)" in markdown.splitlines()[0]
    # the first four points: inertia 0.5 at every friction, then 0.75 at friction 0; over inertia (friction
    # at 0.001) only 0.5 is there
    cell = summary["axes"][INERTIA]["strategies"]["tracking"]["overshoot"]
    assert (cell["n"], cell["missing"], cell["spread"]) == (1, 4, 0.0)
    assert cell["relative_spread"] is None                                  # the base point is not run yet
    assert len(page.sources) == 2 + 1


def test_a_page_before_any_run(tmp_path):
    _, _, summary, page, _ = written(tmp_path, [INERTIA_AXIS], rows_of=lambda spec: [], complete=False)
    assert page.sources == [] and "INCOMPLETE" in page.title
    assert summary["axes"][INERTIA]["ranking"] == {s: [] for s in SCORES}
    assert summary["runs"]["rows"] == 0
    assert_self_contained(page, (tmp_path / "out" / "sweep.html").read_text())


def test_the_page_is_self_contained(two_axes):
    _, page, text = two_axes
    assert len(page.sources) == 2 + len(SCORES)
    assert_self_contained(page, text)


def test_equal_spreads_share_a_rank_and_a_missing_value_ranks_last():
    cells = {"a": {"spread": 2.0, "missing": 0}, "b": {"spread": 1.0, "missing": 0},
             "c": {"spread": 2.0, "missing": 0}, "d": {"spread": 0.1, "missing": 3},
             "e": {"spread": None, "missing": 5}}
    ranked, ranks = ranking(cells)
    assert ranked == ["b", "a", "c", "d"]
    assert ranks == {"b": 1, "a": 2, "c": 2, "d": 4}
    assert ranking_text(ranked, cells) == "b < a = c < d"
