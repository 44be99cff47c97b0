"""The C firmware's own unit tests (examples/firmware: ``make test``), on the host: its control law
against vectors from the Python reference (bit for bit), its protocol node frame by frame. Its run on a
real bus is in the vcan lane (tests/test_vcan.py)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from conftest import ROOT

FIRMWARE_DIR = ROOT / "examples" / "firmware"


def test_firmware_unit_tests_pass():
    for tool in ("make", "cc"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is not installed: the C firmware cannot be built")
    result = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), "test"], capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "4800 of 4800 values bit-exact" in result.stdout
    assert "test_node: " in result.stdout and " 0 failed" in result.stdout
