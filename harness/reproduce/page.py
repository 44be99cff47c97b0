"""``reproduce.html`` and ``reproduce.md``: every study's tables and figures, the paper's number beside the
bench's, the difference and its cause; ``reproduce.json`` holds the same numbers."""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Sequence
from pathlib import Path

from harness.out_folder import write_whole
from harness.report_page import STYLE
from harness.reproduce.items import Comparison, Reproduction, StudyOutcome
from harness.reproduce.papers import ITEMS, PaperItem
from harness.sweep.files import PAGE_HTML as SWEEP_PAGE_HTML
from harness.sweep.files import PAGE_MD as SWEEP_PAGE_MD

PAGE_HTML, PAGE_MD, PAGE_JSON = "reproduce.html", "reproduce.md", "reproduce.json"


def write_pages(out: Path, outcomes: Sequence[StudyOutcome], *, quick: bool, pending: Sequence[str], wall_s: float,
                stopped: bool = False) -> None:
    """The three files into ``out`` (written whole each time: a reader never sees half a page)."""
    head = _status(outcomes, quick, pending, wall_s, stopped)
    write_whole(out / PAGE_JSON, json.dumps(_json(out, outcomes, quick, pending, wall_s, stopped), indent=2,
                                       allow_nan=False))
    write_whole(out / PAGE_MD, _markdown(out, outcomes, head))
    write_whole(out / PAGE_HTML, _html(out, outcomes, head))


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value


def _status(outcomes, quick: bool, pending: Sequence[str], wall_s: float, stopped: bool) -> list[str]:
    lines = [f"{'Shortened run (--quick, CI)' if quick else 'Full run'}: {wall_s:.0f} s of wall time; "
             + ", ".join(f"{o.name} {o.wall_s:.0f} s" for o in outcomes) + "."]
    failed = [o for o in outcomes if o.error]
    if stopped:
        lines.append("INCOMPLETE: stopped before " + (", ".join(pending) or "the end") + ".")
    elif pending:
        lines.append("Still to run: " + ", ".join(pending) + ".")
    lines += [f"FAILED: study {o.name}: {o.error}" for o in failed]
    return lines


def _json(out: Path, outcomes, quick: bool, pending, wall_s: float, stopped: bool) -> dict:
    def comparison(c: Comparison) -> dict:
        return {"quantity": c.quantity, "unit": c.unit, "bench": _finite(c.bench), "paper": _finite(c.paper),
                "difference": _finite(c.difference), "tolerance": c.tolerance, "within": c.within, "cause": c.cause}

    return {
        "quick": quick, "complete": not stopped and not pending, "wall_s": wall_s, "pending": list(pending),
        "studies": [{"name": o.name, "wall_s": o.wall_s, "error": o.error or None,
                     "reproductions": [{"paper": r.paper, "item": r.item, "title": r.title, "notes": r.notes,
                                        "runs": [_relative(out, p) for p in r.runs],
                                        "figures": [_relative(out, f.path) for f in r.figures],
                                        "comparisons": [comparison(c) for c in r.comparisons]}
                                       for r in o.reproductions]}
                    for o in outcomes],
    }


def _number(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "-" if value is None else "undefined"
    return f"{value:.4g}"


def _percent(c: Comparison) -> str:
    if c.paper is None or c.paper == 0 or not math.isfinite(c.bench):
        return ""
    return f"{100 * c.difference / abs(c.paper):+.1f} %"


def _verdict(c: Comparison) -> str:
    return {None: "", True: "within", False: "OUTSIDE"}[c.within] + (
        f" (±{c.tolerance:g})" if c.tolerance is not None and c.paper is not None else "")


def _reproductions(outcomes) -> list[Reproduction]:
    return [r for o in outcomes for r in o.reproductions]


def _relative(out: Path, path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(out.resolve()))
    except ValueError:
        return str(path)


HEADER = ("quantity", "bench", "paper", "bench - paper", "%", "", "cause of the difference")


def _rows(r: Reproduction) -> list[tuple[str, ...]]:
    return [(f"{c.quantity} ({c.unit})" if c.unit else c.quantity, _number(c.bench), _number(c.paper),
             _number(c.difference) if c.paper is not None else "", _percent(c), _verdict(c), c.cause)
            for c in r.comparisons]


def covers(item: PaperItem, r: Reproduction) -> bool:
    """``r`` reproduces ``item`` (its item, or a variant of it: "Fig. 13, saturating")."""
    return r.paper == item.paper and (r.item == item.item or r.item.startswith((item.item + " ", item.item + ",")))


def index(reproductions: Sequence[Reproduction]) -> list[tuple[PaperItem, list[int]]]:
    """Every item of both papers with the positions of the reproductions of it."""
    return [(item, [i for i, r in enumerate(reproductions) if covers(item, r)]) for item in ITEMS]


def _beyond(reproductions: Sequence[Reproduction]) -> list[int]:
    """The reproductions of no item of the papers (the bench's own studies of them)."""
    return [i for i, r in enumerate(reproductions) if not any(covers(item, r) for item in ITEMS)]


def _where(item: PaperItem, found: list[int], reproductions, link) -> str:
    if found:
        return ", ".join(link(i, reproductions[i]) for i in found)
    return item.not_run or "NOT REPRODUCED"


def _markdown(out: Path, outcomes, head: list[str]) -> str:
    lines = ["# Both papers on the bench (hil reproduce)", "", *head, ""]
    items = _reproductions(outcomes)
    lines += ["| paper | item | what | on this page |", "|---|---|---|---|"]
    for item, found in index(items):
        where = _where(item, found, items, lambda i, r: f"{r.item}: {r.title}")
        lines.append(f"| {item.paper} | {item.item} | {item.what} | {where} |")
    lines += [f"| {items[i].paper} | | | {items[i].item}: {items[i].title} (the bench's own study) |"
              for i in _beyond(items)]
    lines.append("")
    for r in _reproductions(outcomes):
        lines += [f"## {r.paper}, {r.item}: {r.title}", ""]
        if r.notes:
            lines += [r.notes, ""]
        if r.comparisons:
            lines += ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
            lines += ["| " + " | ".join(cell.replace("|", "/") for cell in row) + " |" for row in _rows(r)]
            lines.append("")
        lines += [f"![{f.caption}]({_relative(out, f.path)})" for f in r.figures]
        if r.runs:
            lines += ["", "Runs: " + ", ".join(f"[{_relative(out, p)}]({_relative(out, _report(p, markdown=True))})"
                                             for p in r.runs)]
        lines.append("")
    return "\n".join(lines)


def _report(folder: Path, markdown: bool = False) -> Path:
    """A run folder's report.html, or its report.md where the page was not drawn (``markdown``: its report.md);
    a sweep's folder (``hil sweep``'s): its sweep.html (sweep.md)."""
    folder = Path(folder)
    if (folder / SWEEP_PAGE_HTML).exists():
        return folder / (SWEEP_PAGE_MD if markdown else SWEEP_PAGE_HTML)
    page = folder / "report.html"
    return page if page.exists() and not markdown else folder / "report.md"


def _e(text: str) -> str:
    return html.escape(str(text))


def _html(out: Path, outcomes, head: list[str]) -> str:
    body = ["<h1>Both papers on the bench</h1>"]
    body += [f'<p class="banner">{_e(h)}</p>' if h.startswith(("INCOMPLETE", "FAILED")) else f"<p>{_e(h)}</p>"
             for h in head]
    items = _reproductions(outcomes)

    def link(i: int, r: Reproduction) -> str:
        return f'<a href="#r{i}">{_e(r.item)}: {_e(r.title)}</a>'

    rows = [f"<tr><td>{_e(item.paper)}</td><td>{_e(item.item)}</td><td>{_e(item.what)}</td>"
            f'<td{" class=fail" if not found and not item.not_run else ""}>'
            f"{_where(item, found, items, link) if found else _e(_where(item, found, items, link))}</td></tr>"
            for item, found in index(items)]
    rows += [f"<tr><td>{_e(items[i].paper)}</td><td></td><td></td><td>{link(i, items[i])} (the bench's own "
             f"study)</td></tr>" for i in _beyond(items)]
    body.append("<table><tr><th>paper</th><th>item</th><th>what</th><th>on this page</th></tr>"
                + "".join(rows) + "</table>")
    for i, r in enumerate(items):
        body.append(f'<h2 id="r{i}">{_e(r.paper)}, {_e(r.item)}: {_e(r.title)}</h2>')
        if r.notes:
            body.append(f"<p>{_e(r.notes)}</p>")
        if r.comparisons:
            cells = "".join(f"<th>{_e(h)}</th>" for h in HEADER)
            rows = "".join("<tr>" + "".join(f'<td{" class=fail" if cell.startswith("OUTSIDE") else ""}>{_e(cell)}</td>'
                                            for cell in row) + "</tr>" for row in _rows(r))
            body.append(f"<table><tr>{cells}</tr>{rows}</table>")
        for f in r.figures:
            data = base64.b64encode(Path(f.path).read_bytes()).decode("ascii")
            body.append(f'<figure><img src="data:image/png;base64,{data}" alt="{_e(f.caption)}">'
                        f"<figcaption>{_e(f.caption)}</figcaption></figure>")
        if r.runs:
            links = (f'<a href="{_e(_relative(out, _report(p)))}">{_e(_relative(out, p))}</a>' for p in r.runs)
            body.append("<p>Runs: " + ", ".join(links) + "</p>")
    return (f"<!DOCTYPE html><html><head><meta charset=utf-8><title>hil reproduce</title><style>{STYLE}</style>"
            f"</head><body>{''.join(body)}</body></html>")
