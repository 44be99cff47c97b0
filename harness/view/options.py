"""Where a run's rerun recording goes (no rerun import: the loop's process reads this).

Every strategy's run is logged under ``/<strategy>/...``, with entity paths
that read like the block diagram (``/conditioned/plant/speed``,
``/conditioned/controller/integrator``, ``/conditioned/bus/latency``; a
phase-current run's ``/pr_fixed/controller/output/a``,
``/pr_fixed/plant/current/b``). Time is
the ``scenario_time`` timeline in int64 nanoseconds (tick k at k times the
control period, exactly); realtime rows add a ``wall_time`` timeline (tick
time plus the tick's measured lateness).

Logging is kept off the control path, and out of the loop's process
(:mod:`harness.view.live` starts the recorder process,
:mod:`harness.view.recording` is that process). With a viewer on the
recording, the recorder sends the final rows every ``FLUSH_S``; to a file
alone, a batch of rows at a time (each send costs the same whatever its
length, so a lockstep run's 50 ms of rows cost twenty times more a row).

Sinks: an .rrd file (``--rrd``, ``DIR/trace.rrd`` by default), a spawned
viewer (``--view``), an already running viewer (``--connect URL``), and a web
viewer served by the ``rerun`` binary (``--serve-web [ADDRESS]``); the bench's
servers bind 127.0.0.1 unless told otherwise. A viewer that cannot start or
answer is one warning; the run and its .rrd go on. A viewer the bench starts
closes with it: after the runs the bench waits until the user closes the
viewer or presses Ctrl-C (:meth:`harness.view.live.RerunLog.wait_for_viewers`).
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

FLUSH_S = 0.05
GRPC_PORT = 9876            # a viewer spawned with --view
SERVE_WEB_GRPC_PORT = 9877  # the --serve-web server's gRPC side
WEB_VIEWER_PORT = 9090


def warn(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def viewer_url(text: str) -> str:
    """--connect: a running viewer's gRPC URL as rerun 0.41 takes it (its scheme ``rerun://``,
    ``rerun+http://`` or ``rerun+https://``, a host, the path ``/proxy``); ValueError otherwise, before
    a recorder that could not connect stops, its .rrd with it."""
    parts = urlsplit(text)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.netloc or parts.path != "/proxy":
        raise ValueError(f"{text!r} is not a viewer URL (rerun+http://HOST:PORT/proxy)")
    return text


def rerun_binary() -> str:
    """The viewer binary itself (not the ``rerun`` console script, whose pid is not the server's);
    ``$HIL_RERUN_BINARY`` if set (a viewer of another version, or none at all)."""
    if os.environ.get("HIL_RERUN_BINARY"):
        return os.environ["HIL_RERUN_BINARY"]
    try:
        import rerun_cli
    except ImportError:
        return shutil.which("rerun") or "rerun"
    return str(Path(rerun_cli.__file__).parent / "rerun")


@dataclass(frozen=True)
class ViewerOptions:
    rrd_path: Path | None = None
    spawn: bool = False
    connect_url: str | None = None
    serve_web_bind: str | None = None

    @property
    def enabled(self) -> bool:
        return bool(self.rrd_path or self.spawn or self.connect_url or self.serve_web_bind)

    @property
    def live(self) -> bool:
        """A viewer follows the run as it goes (spawned, connected to, or served on the web), not only a file."""
        return bool(self.spawn or self.connect_url or self.serve_web_bind)


