"""A run's output folder (``--out``): checked, and cleared of an earlier run's files, before the run starts.

A run writes files under the bench's own names only (:data:`RUN_FILES`: harness/bench.py and
harness/report.py write them, the rerun recorder ``trace.rrd``). A folder that already holds one
is another run's: a new run would leave its traces, frame logs and recordings of other strategies
beside a report that does not list them. :func:`prepare` refuses such a folder unless ``force``,
which deletes those files and nothing else (the user's own files stay).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from harness.errors import InputError
from harness.limits import DISK_RESERVE_BYTES

#: What a run writes into its folder, as glob patterns (``*`` is a strategy's name).
RUN_FILES = ("report.json", "report.md", "report.html", "trace.rrd", "trace_*.csv", "frames_*.blf", "timing_*.csv", "faults_*.csv",
             "controller_*.log", "controller_*.account.json", "controller_*.account.json.partial", "error_*.txt")
#: A trace's spill folder (harness/bench.py): deleted at the end of its run, left only by a run killed outright.
SPILL_FOLDERS = ".trace_*"


def run_files(folder: Path) -> list[Path]:
    """The files (and spill folders) of earlier runs in ``folder``, sorted by name."""
    found = {path for pattern in RUN_FILES for path in folder.glob(pattern) if not path.is_dir()}
    found |= {path for path in folder.glob(SPILL_FOLDERS) if path.is_dir()}
    return sorted(found)


def prepare(folder: Path, force: bool = False, needed_bytes: int = 0) -> None:
    """Make ``folder`` (and its parents) ready for a run that writes ``needed_bytes``; InputError (one line)
    if it is a file, lies under one, cannot be written, holds another run's files (unless ``force``: they
    are deleted), or its disk has not that much room."""
    where = f"--out {folder}"
    try:
        existing = next(path for path in (folder, *folder.parents) if path.exists())
        if not existing.is_dir():
            raise InputError(f"{where}: {existing} is a file, not a folder" if existing != folder
                             else f"{where}: a file, not a folder")
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise InputError(f"{where}: cannot write there: {err.strerror or err}") from err
    earlier = run_files(folder)
    if earlier and not force:
        names = ", ".join(path.name for path in earlier[:4]) + (", ..." if len(earlier) > 4 else "")
        raise InputError(f"{where}: holds another run's files ({names}); give a new folder, or --force to "
                         "delete them")
    for path in earlier:
        try:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        except OSError as err:
            raise InputError(f"{where}: cannot delete {path.name}: {err.strerror or err}") from err
    free = shutil.disk_usage(folder).free
    if needed_bytes + DISK_RESERVE_BYTES > free:
        raise InputError(f"{where}: the run's traces need up to {needed_bytes / 1e9:.3g} GB and "
                         f"{DISK_RESERVE_BYTES / 1e9:.3g} GB are kept free (harness/limits.py), but the disk has "
                         f"{free / 1e9:.3g} GB free")


def write_whole(path: Path, text: str) -> None:
    """``text`` into ``path``, whole or not at all: written beside it (``.partial``) and synced, then renamed over
    it, so that a reader, or a bench killed meanwhile, never sees half a file."""
    partial = path.with_name(path.name + ".partial")
    with partial.open("w") as file:
        file.write(text)
        file.flush()
        os.fsync(file.fileno())  # on the disk before the rename: a power cut leaves the old file or the new
    partial.replace(path)
