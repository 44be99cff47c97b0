"""report.html (and report.md's tables) from real runs of the bench, read back.

The independent references: the scenario files' own [paper.results] (read with tomllib), report.json's
numbers, the trace files read with the csv module, and the page parsed with the standard library's
html.parser (never the module that wrote it).
"""

from __future__ import annotations

import base64
import csv
import json
import math
import subprocess
import sys
import tomllib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, run_hil
from harness import resources
from harness.api import Bench
from harness.bench import run_scenario
from harness.controllers.speed import STRATEGIES
from harness.kinds import kind_of, load_scenario
from harness.kinds.speed_loop.views import zoom
from harness.plotting import envelope
from harness.report_page import write_page
from harness.wire.bus import BusOptions

pytestmark = pytest.mark.bus

#: Table II's step shortened to 0.12 s: past every anti-windup strategy's settling (~59 ms) and none's first
#: peak (~95 ms), which never settles.
SHORT = {"scenario.duration_s": 0.12}
#: The paper's keys (the scenario file's [paper.results]) and the scores they are, with the factor from the
#: paper's unit to the page's (times: ms both).
PAPER_KEYS = {"rise_time_ms": ("rise_time_s", "rise_time (ms)"), "peak_time_ms": ("peak_time_s", "peak_time (ms)"),
              "overshoot_rad_s": ("overshoot", "overshoot (rad/s)"),
              "settling_time_ms": ("settling_time_s", "settling_time (ms)")}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def quiet(_line: str) -> None:
    pass


class Page(HTMLParser):
    """What a test reads of a page: its title, its tables by id (rows of cell texts), its images, captions,
    status banner and links, and whether anything would be fetched (a script, a remote source)."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.title = ""
        self.tables: dict[str, list[list[str]]] = {}
        self.images: list[str] = []
        self.captions: list[str] = []
        self.status = ""
        self.links: list[str] = []
        self.remote: list[str] = []
        self._stack: list[str] = []
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._in_status = 0
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self._stack.append(tag)
        if tag == "script":
            self.remote.append("<script>")
        for key in ("src", "href"):
            value = attrs.get(key) or ""
            if value.startswith(("http:", "https:", "//")):
                self.remote.append(value)
        if tag == "table":
            self._table = attrs.get("id") or attrs.get("class") or f"table{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "img":
            self.images.append(attrs.get("src", ""))
        elif tag == "a":
            self.links.append(attrs.get("href", ""))
        if attrs.get("id") == "status" or self._in_status:
            self._in_status += 1

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None
        if self._in_status:
            self._in_status -= 1
        if self._stack:
            self._stack.pop()

    def handle_data(self, data):
        if self._stack and self._stack[-1] == "title":
            self.title += data
        if self._cell is not None:
            self._cell.append(data)
        if self._stack and self._stack[-1] == "figcaption":
            self.captions.append(data)
        if self._in_status:
            self.status += data


def read_page(folder: Path) -> Page:
    return Page((folder / "report.html").read_text())


def md_table(markdown: str, header_first: str) -> list[list[str]]:
    """The markdown table whose header row's first cell is ``header_first``: its rows of cells (header first)."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {header_first} |"))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        if not line.startswith("|---"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def close(text: str, expected: float, digits: int) -> bool:
    """``text`` is ``expected`` shown with ``digits`` significant digits (or ``-`` for none)."""
    if expected is None:
        return text == "-"
    return math.isclose(float(text), expected, rel_tol=10.0 ** (1 - digits), abs_tol=1e-12)


@pytest.fixture(scope="module")
def table2(tmp_path_factory):
    """Every strategy on Table II's step, 0.12 s, with its page."""
    out = tmp_path_factory.mktemp("table2_page")
    scenario = load_scenario("espina_table2_no_load", SHORT)
    report = run_scenario(scenario, list(STRATEGIES), out, BusOptions(), "auto", progress=quiet)
    return scenario, report, out


def paper_values() -> dict[str, dict[str, float]]:
    """Table II as the bundled scenario file prints it, read with tomllib."""
    with open(resources.scenario_path("espina_table2_no_load"), "rb") as file:
        return tomllib.load(file)["paper"]["results"]


def test_the_table2_page_holds_its_figures_and_fetches_nothing(table2):
    _, report, out = table2
    page = read_page(out)
    assert page.title.startswith("espina_table2_no_load") and "FAULT" not in page.title
    assert "INCOMPLETE" not in page.title and page.status == ""
    assert len(page.images) == 2
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == PNG_MAGIC
    assert page.remote == []
    assert any("Fig. 13" in caption or "settle" in caption for caption in page.captions)
    assert {"report.md", "report.json", "trace_conditioned.csv"} <= set(page.links)
    # the kind's table, as report.md's: the paper in brackets
    kind_table = page.tables["kind"]
    assert kind_table[0] == ["", *STRATEGIES]
    assert kind_table[1][0] == "t_r (ms)" and kind_table[1][4].endswith("(50.9)")


def test_the_pages_deviations_are_report_json_against_the_paper(table2):
    _, report, out = table2
    rows = read_page(out).tables["against"]
    assert rows[0] == ["score", "strategy", "ours", "paper", "ours - paper", "ours - paper (%)", "criteria"]
    found = {(row[0], row[1]): row[2:] for row in rows[1:]}
    paper = paper_values()
    expected = {(label, strategy) for strategy, values in paper.items()
                for key, (_, label) in PAPER_KEYS.items() if key in values}
    assert set(found) == expected  # a row for each of the paper's values, and none else (no criteria here)
    for strategy, values in paper.items():
        for paper_key, (score, label) in PAPER_KEYS.items():
            scale = 1e3 if paper_key.endswith("_ms") else 1.0
            ours = report["results"][strategy][score] * scale
            theirs = values[paper_key]
            shown_ours, shown_paper, deviation, deviation_pct, verdict = found[(label, strategy)]
            assert close(shown_ours, ours, 4) and close(shown_paper, theirs, 4)
            assert close(deviation, ours - theirs, 3)
            assert close(deviation_pct, 100 * (ours - theirs) / theirs, 2) or abs(
                float(deviation_pct) - 100 * (ours - theirs) / theirs) <= 0.05
            assert verdict == "-"


def test_the_pages_and_the_mds_score_tables_are_report_json(table2):
    _, report, out = table2
    results, units = report["results"], report["units"]
    page_rows = read_page(out).tables["scores"]
    md_rows = md_table((out / "report.md").read_text(), "score")
    for rows in (page_rows, md_rows):
        assert rows[0] == ["score", *STRATEGIES]
        scored = {key: unit for key, unit in units.items() if any(r[key] is not None for r in results.values())}
        assert len(rows) - 1 == len(scored) >= 14  # a row for each score some strategy has
        for row, (key, unit) in zip(rows[1:], scored.items()):
            scale = 1e3 if unit == "s" else 1.0
            label = f"{key[:-2]} (ms)" if unit == "s" else f"{key} ({unit})"
            assert row[0] == label
            for text, strategy in zip(row[1:], STRATEGIES):
                value = results[strategy][key]
                assert close(text, None if value is None else value * scale, 4), (key, strategy, text, value)
    markdown = (out / "report.md").read_text()
    assert "- plots: [`report.html`](report.html)" in markdown
    # one unit a row: no score in seconds with its unit beside it any more
    assert "rise_time_s:" not in markdown and " s\n" not in markdown.split("## All scores")[1].split("###")[0]
    # lockstep: the bus load and the periods, no wall-clock latency
    assert "loop latency" not in markdown and "- bus: " in markdown and "periods in" in markdown
    against = md_table(markdown, "score | strategy")
    assert len(against) - 1 == sum(len(v) for v in paper_values().values())


def test_the_zoom_is_set_by_the_strategies_that_settle(table2):
    """Fig. 13's window (the rerun compare's too, harness.kinds.speed_loop.views.zoom) of a real Table II
    run: the speed axis holds every settling strategy's peak and its settling band, and not none's windup
    (it peaks at ~190 rad/s at ~95 ms); the time axis runs from before the earliest rise to past the
    slowest settling; the page's caption names what set the scale and what is off it."""
    scenario, report, out = table2
    results = {name: {k: math.nan if v is None else v for k, v in result.items()}
               for name, result in report["results"].items()}
    with open(scenario.path, "rb") as file:
        band = tomllib.load(file)["scoring"]["settling_band"] * 100.0  # of the 100 rad/s step
    window = zoom(scenario, results)
    (t_from_s, t_to_s), (low, high) = window.time_s, window.value
    settling = [name for name in STRATEGIES if math.isfinite(results[name]["settling_time_s"])]
    assert settling == [name for name in STRATEGIES if name != "none"]
    for name in settling:
        assert low <= results[name]["peak_value"] <= high
        assert low <= 100.0 - band and 100.0 + band <= high
    assert results["none"]["peak_value"] > 180.0 > high
    highest = max(results[name]["peak_value"] for name in settling)
    assert high < highest + 0.1 * highest  # a margin of a few % of the step, no more
    assert 0.0 < t_from_s < min(results[name]["rise_time_s"] for name in settling)  # Table II's rise from the step
    assert t_to_s > max(results[name]["settling_time_s"] for name in settling)
    caption = read_page(out).captions[0]
    assert f"{t_from_s * 1e3:.1f} to {t_to_s * 1e3:.1f} ms" in caption
    assert f"({', '.join(settling)}); off scale: none." in caption


def test_the_envelope_keeps_every_bins_extremes():
    """Min/max decimation against a plain loop over the bins; a spike of one sample survives it."""
    rng = np.random.default_rng(7)
    t = np.arange(300_000) * 1e-4
    y = np.sin(t) + 0.01 * rng.standard_normal(len(t))
    y[123_457] = 50.0
    y[200_000] = np.nan
    bins = 1000
    t_env, y_env = envelope(t, y, 0.0, t[-1], bins)
    assert len(y_env) == 2 * bins and np.nanmax(y_env) == 50.0
    width = t[-1] / bins
    index = np.minimum((t / width).astype(int), bins - 1)
    for b in (0, 411, 412, 999):
        inside = y[(index == b) & np.isfinite(y)]
        assert y_env[2 * b] == inside.min() and y_env[2 * b + 1] == inside.max()
    short_t, short_y = envelope(t[:1000], y[:1000], 0.0, 1.0, bins)
    assert np.array_equal(short_y, y[:1000])  # a window of fewer samples than 2 bins: every sample


def test_a_faulted_run_is_marked_in_the_title_the_tables_and_the_md(tmp_path):
    """The controller falls silent for 20 ms: the plant trips CONTROLLER_TIMEOUT (a fault, the run goes on
    at zero torque)."""
    overrides = {"scenario.duration_s": 0.15, "scenario.answer_timeout_s": 0.5,
                 "faults": [{"kind": "silence", "node": "controller", "start_s": 0.1, "duration_s": 0.02}]}
    result = Bench(tmp_path, rrd=False).run("espina_table2_1khz", "conditioned", overrides=overrides)
    assert result.fault is not None
    folder = result.files["folder"]
    page = read_page(folder)
    assert page.title.endswith("(FAULT)") and "conditioned (FAULT): the plant faulted at t = " in page.status
    assert page.tables["kind"][0] == ["", "conditioned (FAULT)"]
    assert page.tables["scores"][0] == ["score", "conditioned (FAULT)"]
    markdown = (folder / "report.md").read_text()
    assert "|  | conditioned (FAULT) |" in markdown
    assert "- conditioned (FAULT): the plant faulted at t = " in markdown


def test_an_incomplete_compare_pages_the_traces_it_has(tmp_path):
    """A law that raises after 50 ticks: its run is incomplete, its trace so far on the page with the
    complete run's."""

    class DiesAtTick:
        name = "dies"

        def reset(self, speed_ref_rad_s):
            self.answered = 0

        def update(self, speed_ref_rad_s, speed_rad_s):
            self.answered += 1
            if self.answered > 50:
                raise ZeroDivisionError("the law's own bug")
            return 1.0

    report = Bench(tmp_path, rrd=False).compare("espina_table2_no_load", ["conditioned", DiesAtTick()],
                                                overrides={"scenario.duration_s": 0.03})
    assert not report.complete
    page = read_page(report.folder)
    assert page.title.endswith("(INCOMPLETE)") and "dies (INCOMPLETE)" in page.status
    assert page.tables["scores"][0] == ["score", "conditioned", "dies (INCOMPLETE)"]
    assert len(page.images) == 2


def test_the_start_of_run_page_says_the_runs_have_not_finished_and_draws_nothing(tmp_path):
    """What run_scenario writes before its first run (and what a killed bench leaves): no figure, and no
    matplotlib (checked in a fresh process)."""
    probe = f"""
import sys
from pathlib import Path
from harness.bench import UNFINISHED
from harness.kinds import kind_of, load_scenario
from harness.report import build_report
from harness.report_page import write_page
scenario = load_scenario("espina_table2_no_load")
kind = kind_of(scenario)
report = build_report(kind, scenario, [], mode="lockstep", bus={{"interface": "virtual", "channel": "x"}},
                      controller="inline", stopped=UNFINISHED)
write_page(kind, scenario, report, Path({str(tmp_path)!r}))
print("matplotlib" in sys.modules)
"""
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
    page = read_page(tmp_path)
    assert page.title.endswith("(runs not finished)") and "The runs have not finished" in page.status
    assert page.images == [] and "scores" not in page.tables


def test_an_interrupted_run_leaves_a_page_of_what_it_has(tmp_path):
    """The report of a compare stopped after its first run (build_report with ``stopped``) pages that run."""
    scenario = load_scenario("espina_table2_no_load", {"scenario.duration_s": 0.03})
    kind = kind_of(scenario)
    report = run_scenario(scenario, ["conditioned"], tmp_path, BusOptions(), "auto", progress=quiet, page=False)
    assert not (tmp_path / "report.html").exists() and "report.html" not in (tmp_path / "report.md").read_text()
    stopped = dict(report, complete=False, stopped="interrupted by the user")
    write_page(kind, scenario, stopped, tmp_path)
    page = read_page(tmp_path)
    assert page.title.endswith("(INCOMPLETE)") and "stopped: interrupted by the user" in page.status
    assert len(page.images) == 2


def test_the_rollover_of_fig2_is_marked_where_the_trace_wraps(tmp_path):
    """Fig. 2: the 16-bit PI's y rolls over at 341.6 ms; the page's marks are the trace's jumps of more than
    half the word's span (read with the csv module), and its caption counts them."""
    from harness.kinds.phase_current.page import rollover_instants
    from harness.plotting import PageTraces

    scenario = load_scenario("ghoshal_fig2_pi_rollover", {"scenario.duration_s": 0.4})
    report = run_scenario(scenario, kind_of(scenario).default_strategies(scenario), tmp_path, BusOptions(), "auto",
                          progress=quiet)
    fixed = next(name for name in report["results"] if name.endswith("_fixed"))
    with open(tmp_path / report["results"][fixed]["files"]["trace"], newline="") as file:
        rows = [(float(r["t_s"]), float(r["ya_v"])) for r in csv.DictReader(file) if r["ya_v"] != "nan"]
    fmt = scenario.controller.fixed_point
    span_v = (1 << fmt.word_bits) * fmt.lsb_v
    wraps = [rows[i][0] for i in range(1, len(rows)) if abs(rows[i][1] - rows[i - 1][1]) > span_v / 2]
    assert len(wraps) == report["results"][fixed]["rollovers"] >= 1
    assert wraps[0] == pytest.approx(0.3416, abs=1e-3)
    times, _ = rollover_instants(PageTraces(tmp_path, report["results"], scenario.control_period_s), fixed, span_v)
    assert list(times) == wraps
    page = read_page(tmp_path)
    assert len(page.images) == 1
    assert any(f"{fixed} {len(wraps)} (first at" in caption for caption in page.captions)


def test_a_realtime_run_pages_its_timing_and_lockstep_does_not(tmp_path, table2):
    result = Bench(tmp_path, mode="realtime", rrd=False).run("espina_table2_1khz", "conditioned",
                                                              overrides={"scenario.duration_s": 0.1})
    folder = result.files["folder"]
    page = read_page(folder)
    assert len(page.images) == 3  # the kind's two, and the timing
    assert any("loop latency" in caption for caption in page.captions)
    assert "- loop latency" in (folder / "report.md").read_text()
    assert not any("loop latency" in caption for caption in read_page(table2[2]).captions)


def test_no_page_when_asked(tmp_path):
    result = run_hil("run", "espina_table2_no_load", "--strategy", "conditioned", "--set", "scenario.duration_s=0.02",
                     "--out", str(tmp_path / "cli"), "--no-rrd", "--no-page")
    assert result.returncode == 0, result.stderr
    assert not (tmp_path / "cli" / "report.html").exists() and (tmp_path / "cli" / "report.md").exists()
    assert "report.html" not in (tmp_path / "cli" / "report.md").read_text()
    bench = Bench(tmp_path / "api", rrd=False, page=False).run("espina_table2_no_load", "conditioned",
                                                                overrides={"scenario.duration_s": 0.02})
    assert not (bench.files["folder"] / "report.html").exists()
    assert json.loads((bench.files["folder"] / "report.json").read_text())["complete"]


def test_criteria_show_their_verdict_beside_the_paper(tmp_path):
    """A band the run misses (overshoot <= 0.5 %; Table II's conditioned overshoots 0.8 rad/s, ours ~0.9) and
    one it meets (t_r within 10 % of the paper's 50.9 ms): FAIL and pass, in the page and in report.md."""
    overrides = {**SHORT, "criteria": {"conditioned": {"overshoot_pct": {"max": 0.5},
                                                       "rise_time_s": {"paper": True, "tolerance_pct": 10}}}}
    result = Bench(tmp_path, rrd=False).run("espina_table2_no_load", "conditioned", overrides=overrides)
    assert result.passed is False
    ours = json.loads((result.files["folder"] / "report.json").read_text())["results"]["conditioned"]
    assert ours["overshoot_pct"] > 0.5 and abs(ours["rise_time_s"] * 1e3 - 50.9) < 5.09  # the independent verdicts
    page = read_page(result.files["folder"])
    against = {(row[0], row[1]): row[-1] for row in page.tables["against"][1:]}
    assert against[("overshoot_pct (%)", "conditioned")] == "FAIL"
    assert against[("rise_time (ms)", "conditioned")] == "pass"
    assert against[("settling_time (ms)", "conditioned")] == "-"  # the paper's value, no criterion
    assert page.tables["kind"][-1] == ["criteria", "FAIL 1/2"]
    markdown = (result.files["folder"] / "report.md").read_text()
    rows = {(row[0], row[1]): row[-1] for row in md_table(markdown, "score | strategy")[1:]}
    assert rows[("overshoot_pct (%)", "conditioned")] == "**FAIL**"
    assert rows[("rise_time (ms)", "conditioned")] == "pass"
    assert md_table(markdown, "score")[-1] == ["criteria", "FAIL 1/2"]
