"""Shared fixtures: paths from this file (never the working directory), scenario
variants written to tmp_path, and a runner of the ``hil`` command."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
NETNS_RUN = ROOT / "scripts" / "netns-run"


@pytest.fixture
def scenario_variant(tmp_path):
    """Write a copy of a bundled scenario with some ``key = value`` lines replaced.

    ``scenario_variant("espina_table2_no_load", duration_s="0.08")`` replaces the
    first line that assigns ``duration_s``.
    """

    def make(bundled: str, filename: str | None = None, **replacements: str) -> Path:
        text = (SCENARIOS / f"{bundled}.toml").read_text()
        for key, value in replacements.items():
            text, count = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text, count=1)
            assert count == 1, f"{key} not found in {bundled}.toml"
        path = tmp_path / (filename or f"{bundled}.toml")
        path.write_text(text)
        return path

    return make


def run_hil(*args: str, timeout_s: float = 300, wrapper: list[str] | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m harness.cli ARGS`` in a child process and return its result.

    ``subprocess.run`` kills the child by pid if the timeout expires.
    """
    command = [*(wrapper or []), sys.executable, "-m", "harness.cli", *args]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout_s, env=env, cwd=ROOT)


def netns_available() -> str | None:
    """None if a private network namespace with loopback multicast can be made, else why not."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    probe = subprocess.run([str(NETNS_RUN), "true"], capture_output=True, text=True, timeout=30)
    if probe.returncode != 0:
        return f"scripts/netns-run failed: {probe.stderr.strip()}"
    return None
