"""hil's progress bar (harness.view.progress): on a terminal, a bar with the periods done, their rate and the
time left for a run longer than a second; nothing off a terminal, nothing with -q."""

from __future__ import annotations

import fcntl
import io
import os
import struct
import subprocess
import sys
import termios

from conftest import ROOT, run_hil

from harness.cli import EXIT_FAULT
from harness.view.progress import progress_bar

RAN = (0, EXIT_FAULT)  # a run that went to its end: all well, or its plant faulted (a realtime deadline missed)


def test_off_a_terminal_the_bar_writes_nothing():
    stream = io.StringIO()
    with progress_bar("x", lambda: 5, 10, stream):
        pass
    assert stream.getvalue() == ""


def on_a_terminal(*args: str) -> str:
    """``hil ARGS`` with its stderr on a pseudo-terminal of 120 columns: what it wrote there."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))
    process = subprocess.Popen([sys.executable, "-m", "harness.cli", *args], stdout=subprocess.DEVNULL, stderr=slave,
                               stdin=subprocess.DEVNULL, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the other end closed (the process has exited)
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    assert process.wait(timeout=300) in RAN
    return b"".join(chunks).decode(errors="replace")


def test_a_long_run_on_a_terminal_shows_periods_rate_and_time_left(tmp_path):
    """2.5 s of the 1 kHz Table II step in realtime: 2,501 ticks on the wall clock, so at least 2.5 s on any
    machine; the bar shows after its first second, with the periods done of 2501, the rate and the time left.

    The exit status may be 4: on a loaded machine the inline controller can miss its deadlines in realtime
    and the plant faults (zero torque), but the run still takes its 2,501 ticks, which is what is tested."""
    run = ["run", "espina_table2_1khz", "--strategy", "conditioned", "--mode", "realtime",
           "--set", "scenario.duration_s=2.5", "--no-rrd"]
    shown = on_a_terminal(*run, "--out", str(tmp_path / "tty"))
    bars = [line for line in shown.replace("\r", "\n").splitlines() if "periods/s" in line]
    assert bars, shown
    assert "espina_table2_1khz / conditioned:" in bars[-1] and "/2501 [" in bars[-1] and "<" in bars[-1]
    assert "periods/s" not in on_a_terminal("-q", *run, "--out", str(tmp_path / "quiet"))
    piped = run_hil(*run, "--out", str(tmp_path / "piped"))
    assert piped.returncode in RAN and "periods/s" not in piped.stderr
