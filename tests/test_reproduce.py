"""hil reproduce (harness.reproduce): every study's numbers on one page, each the bench's run's own and the
paper's from the scenario file; bad input is one line; a stop keeps the page, marked incomplete."""

from __future__ import annotations

import json
import signal
import sys
import tomllib
from html.parser import HTMLParser

import numpy as np
import pytest
from conftest import ROOT, run_hil, signal_mid_run

from harness.cli import EXIT_INTERRUPTED, EXIT_USAGE
from harness.reproduce import STUDIES
from harness.reproduce.items import ESPINA, Reproduction
from harness.reproduce.page import PAGE_HTML, PAGE_JSON, PAGE_MD, covers
from harness.reproduce.papers import ITEMS, results
from harness.reproduce.runner import reproduce
from harness.sweep.runner import RESULTS_CSV, read_table

#: Table II/III's rows: the paper's key in the scenario file, report.json's key and its scale to the paper's unit.
ROWS = {"t_r": ("rise_time_ms", "rise_time_s", 1e3), "t_p": ("peak_time_ms", "peak_time_s", 1e3),
        "M_p": ("overshoot_rad_s", "overshoot", 1.0), "t_s": ("settling_time_ms", "settling_time_s", 1e3)}


class Headings(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.h2: list[str] = []
        self.images = 0
        self._in_h2 = False

    def handle_starttag(self, tag, attrs):
        self._in_h2 = tag == "h2"
        self.images += tag == "img" and dict(attrs).get("src", "").startswith("data:image/png;base64,")

    def handle_data(self, data):
        if self._in_h2:
            self.h2.append(data)
            self._in_h2 = False


def test_the_tuning_study_against_the_roots_of_the_characteristic_polynomials(tmp_path):
    """eq (9)'s denominator J s^2 + (B + Kp) s + Ki (and the current loop's L s^2 + (R + Kp) s + Ki): the
    damping and natural frequency of its roots, by numpy, against the study's closed form."""
    (outcome,) = reproduce(tmp_path, studies=["espina_tuning"])
    (fig2,) = outcome.reproductions
    values = {c.quantity: c.bench for c in fig2.comparisons}
    for prefix, (storage, loss, kp, ki) in {"current loop": (8.6e-3, 2.5, 16.06, 20200.0),
                                             "speed loop": (0.8e-3, 0.05, 0.393, 123.0)}.items():
        root = np.roots([storage, loss + kp, ki])[0]
        zeta = next(v for q, v in values.items() if q.startswith(f"{prefix} damping"))
        assert zeta == pytest.approx(-root.real / abs(root), rel=1e-9)
        assert values[next(q for q in values if q.startswith(f"{prefix} wn"))] == pytest.approx(abs(root), rel=1e-9)
    assert values["eq (5)'s Kp from its printed 20200 (1 + 0.0081 s)/s"] == pytest.approx(163.62)


def test_the_index_matches_a_reproduction_to_its_item_and_its_variants_only():
    fig1 = next(item for item in ITEMS if item.paper == ESPINA and item.item == "Fig. 1")
    fig13 = next(item for item in ITEMS if item.paper == ESPINA and item.item == "Fig. 13")
    assert covers(fig13, Reproduction(ESPINA, "Fig. 13", "x"))
    assert covers(fig13, Reproduction(ESPINA, "Fig. 13, saturating", "x"))
    assert not covers(fig1, Reproduction(ESPINA, "Fig. 13", "x"))
    assert not covers(fig13, Reproduction("Ghoshal and John", "Fig. 13", "x"))
    assert {item.item for item in results() if item.paper == ESPINA} >= {"Table II", "Table III", "Fig. 17"}


def test_an_unknown_study_is_one_line_and_exit_2(tmp_path):
    result = run_hil("reproduce", "--out", str(tmp_path), "--study", "table9")
    assert result.returncode == EXIT_USAGE
    assert result.stderr.strip().splitlines() == [
        f"hil: error: unknown study 'table9'; the studies are: {', '.join(STUDIES)}"]


def test_a_stopped_reproduce_keeps_its_page_marked_incomplete(tmp_path):
    """SIGTERM while the first study runs (its start is logged before it begins): the page is written,
    INCOMPLETE, with the studies that had not finished named, and hil exits 130."""
    command = [sys.executable, "-m", "harness.cli", "reproduce", "--out", str(tmp_path), "--quick",
               "--study", "espina_tables", "--study", "ghoshal_figures"]
    status, stderr = signal_mid_run(command, signal.SIGTERM, "reproduce: espina_tables")
    assert status == EXIT_INTERRUPTED, stderr
    page = json.loads((tmp_path / PAGE_JSON).read_text())
    assert not page["complete"] and page["pending"] == ["espina_tables", "ghoshal_figures"]
    assert "INCOMPLETE: stopped before espina_tables, ghoshal_figures." in (tmp_path / PAGE_MD).read_text()
    assert "INCOMPLETE" in (tmp_path / PAGE_HTML).read_text()


@pytest.fixture(scope="module")
def quick_page(tmp_path_factory):
    """CI's run of hil reproduce (--quick), once for the tests of its page: (its folder, reproduce.json)."""
    out = tmp_path_factory.mktemp("reproduce")
    result = run_hil("-q", "reproduce", "--out", str(out), "--quick", timeout_s=1800)
    assert result.returncode == 0, result.stderr
    return out, json.loads((out / PAGE_JSON).read_text())


def test_the_quick_reproduction_runs_every_study_onto_one_page(quick_page):
    """Every study gives its reproductions, none fails, every result of both papers is on the page, and the
    page has a section and a picture for each figure drawn."""
    tmp_path, page = quick_page
    assert page["complete"] and page["quick"] and [s["name"] for s in page["studies"]] == list(STUDIES)
    for study in page["studies"]:
        assert study["error"] is None and study["reproductions"], study["name"]
    items = [r for s in page["studies"] for r in s["reproductions"]]
    headings = Headings()
    headings.feed((tmp_path / PAGE_HTML).read_text())
    assert headings.h2 == [f"{r['paper']}, {r['item']}: {r['title']}" for r in items]
    assert headings.images == sum(len(r["figures"]) for r in items)
    for item in results():  # every result of both papers is on the page
        assert any(covers(item, Reproduction(r["paper"], r["item"], r["title"])) for r in items), item


def test_the_tables_study_gives_each_runs_scores_beside_the_scenario_files_paper_values(quick_page):
    out, page = quick_page
    items = next(s for s in page["studies"] if s["name"] == "espina_tables")["reproductions"]
    assert [r["item"] for r in items] == ["Table II", "Table III"]
    for item, name in zip(items, ("espina_table2_no_load", "espina_table3_full_load")):
        paper = tomllib.loads((ROOT / "scenarios" / f"{name}.toml").read_text())["paper"]["results"]
        run, near_continuous, at_limit = item["runs"]
        results = json.loads((out / run / "report.json").read_text())["results"]
        continuous = json.loads((out / near_continuous / "report.json").read_text())
        limited = json.loads((out / at_limit / "report.json").read_text())
        near_scenario = continuous["scenario"]
        assert (near_scenario["control_period_s"], near_scenario["command_delay_periods"]) == (2e-5, 0)
        assert len(item["comparisons"]) == 4 * len(results)
        for c in item["comparisons"]:
            strategy, label = c["quantity"].split(" ")
            paper_key, key, scale = ROWS[label]
            ours = results[strategy][key]  # null: undefined (none's settling)
            assert c["bench"] == (None if ours is None else pytest.approx(ours * scale, rel=1e-12))
            printed = paper.get(strategy, {}).get(paper_key)
            assert c["paper"] == (None if printed is None else pytest.approx(printed, rel=1e-12))
            if c["paper"] is not None and c["bench"] is not None:
                assert c["difference"] == pytest.approx(c["bench"] - c["paper"], abs=1e-12)
                near = continuous["results"][strategy][key] * scale
                fitted = limited["results"][strategy][key] * scale
                limit_nm = limited["scenario"]["overrides"]["controller.torque_limit_nm"]
                rest = c["bench"] - c["paper"] - (c["bench"] - near) - (c["bench"] - fitted)
                assert c["cause"].startswith(
                    f"{c['bench'] - near:+.2f} from the sampling (at 20 us, no delay: {near:.2f}); "
                    f"{c['bench'] - fitted:+.2f} from the torque limit (at {limit_nm:g} N.m: {fitted:.2f}); "
                    f"{rest:+.2f} from ")
    markdown = (out / PAGE_MD).read_text()
    assert "## Espina et al., Table II: the 100 rad/s step at no load" in markdown
    assert "| conditioned M_p (rad/s) |" in markdown


def test_the_robustness_study_gives_sec_vi_the_spreads_of_its_sweep(quick_page):
    """Espina et al. Sec. VI, tracking "strongly depends on the plant parameters", the conditioned PI is "more
    parameter independent": the study's M_p spreads are max - min of the overshoot in its sweep's results.csv
    (read back here), the ratio is theirs, and the conditioned PI's spread is below the tracking one's."""
    out, page = quick_page
    (item,) = next(s for s in page["studies"] if s["name"] == "espina_robustness")["reproductions"]
    assert item["item"] == "Sec. VI" and len(item["figures"]) == 1
    (folder,) = item["runs"]
    rows = read_table(out / folder / RESULTS_CSV)
    assert rows and all(row["complete"] and not row["fault"] and not row["error"] for row in rows)
    spreads = {}
    for strategy in {row["strategy"] for row in rows}:
        overshoot = [row["overshoot"] for row in rows if row["strategy"] == strategy]
        spreads[strategy] = max(overshoot) - min(overshoot)
    bench = {c["quantity"]: c["bench"] for c in item["comparisons"]}
    for strategy, spread in spreads.items():
        assert bench[f"{strategy} M_p spread over the inertia"] == pytest.approx(spread, rel=1e-12)
    assert bench["tracking / conditioned M_p spread"] == pytest.approx(spreads["tracking"] / spreads["conditioned"])
    assert all(c["paper"] is None for c in item["comparisons"])
    assert spreads["conditioned"] < spreads["tracking"]
    assert "## Espina et al., Sec. VI: " in (out / PAGE_MD).read_text()
