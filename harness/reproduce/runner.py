"""Run the studies of ``hil reproduce`` and write the page after each (a run stopped half way keeps what was
done, marked incomplete)."""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path

from harness.errors import HilError, InputError, RunInterrupted
from harness.reproduce import STUDIES
from harness.reproduce.items import StudyContext, StudyOutcome
from harness.reproduce.page import write_pages

log = logging.getLogger(__name__)


def check_studies(names: Sequence[str]) -> list[str]:
    """``names`` (all of :data:`STUDIES` if empty), each checked to be one."""
    unknown = [name for name in names if name not in STUDIES]
    if unknown:
        raise InputError(f"unknown study {unknown[0]!r}; the studies are: {', '.join(STUDIES)}")
    return list(names) or list(STUDIES)


def make_bench(folder: Path, **options):
    """A :class:`harness.api.Bench` writing into ``folder``: no rerun file and no per-run report.html unless
    ``options`` ask (a study draws its own figures; each run keeps its report.md)."""
    from harness.api import Bench

    return Bench(**{"out": folder, "rrd": False, "page": False, **options})


def reproduce(out: Path, *, quick: bool = False, studies: Sequence[str] = ()) -> list[StudyOutcome]:
    """Run ``studies`` (every one by default) into ``out``; the page is rewritten after each study and
    once more, marked incomplete, if a stop (Ctrl-C, SIGTERM) ends the run."""
    names = check_studies(studies)
    out.mkdir(parents=True, exist_ok=True)
    outcomes: list[StudyOutcome] = []
    started = time.monotonic()
    finished = False
    try:
        for name in names:
            log.info("reproduce: %s", name)
            begun = time.monotonic()
            module = importlib.import_module(f"harness.reproduce.{name}")
            try:
                found = tuple(module.study(StudyContext(out=out / name, quick=quick, make_bench=make_bench)))
                outcomes.append(StudyOutcome(name, found, time.monotonic() - begun))
            except RunInterrupted:
                raise
            except HilError as err:
                log.warning("reproduce: %s failed: %s", name, err)
                outcomes.append(StudyOutcome(name, (), time.monotonic() - begun, error=str(err)))
            write_pages(out, outcomes, quick=quick, pending=names[len(outcomes):], wall_s=time.monotonic() - started)
        finished = True
    finally:
        if not finished:
            write_pages(out, outcomes, quick=quick, pending=names[len(outcomes):],
                        wall_s=time.monotonic() - started, stopped=True)
    return outcomes
