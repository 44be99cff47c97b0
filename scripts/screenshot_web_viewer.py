"""Render the rerun web viewer for a recording in headless Chromium and save a PNG.

    .venv/bin/python scripts/screenshot_web_viewer.py out/espina_table2_no_load/trace.rrd docs/table2.png

The recording is served by the ``rerun`` binary (``--serve-web``) on loopback
only; Debian's ``chromium`` (``apt-get install chromium``) opens the web viewer
and is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``:
JSON messages separated by NUL bytes on file descriptors 3 and 4), which needs
no websocket library. The page needs about 25 s of real time before the data
shows, longer for a whole compare (``--wait``, 75 s); ``--screenshot`` on the
command line would fire too early.
Both are stopped at the end by process group.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

from harness.view.options import rerun_binary

GRPC_PORT = 9878  # not the bench's own 9876/9877/9090, which a run may still be serving
WEB_PORT = 9092
READ_TIMEOUT_S = 60.0
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--remote-debugging-pipe",
)


class DevTools:
    """The DevTools protocol over Chromium's debugging pipe."""

    def __init__(self, to_browser: int, from_browser: int) -> None:
        self._out = os.fdopen(to_browser, "wb", buffering=0)
        self._in = os.fdopen(from_browser, "rb", buffering=0)
        self._next_id = 0
        self._buffer = b""

    def call(self, method: str, session: str | None = None, **params) -> dict:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        self._out.write(json.dumps(message).encode() + b"\0")
        while True:
            reply = self._read()
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def _read(self) -> dict:
        while b"\0" not in self._buffer:
            ready, _, _ = select.select([self._in], [], [], READ_TIMEOUT_S)
            if not ready:
                raise RuntimeError(f"chromium did not answer within {READ_TIMEOUT_S:g} s")
            chunk = self._in.read(1 << 16)
            if not chunk:
                raise RuntimeError("chromium closed the debugging pipe")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)


def _wait_for_http(url: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit(f"screenshot: {url} did not answer within {timeout_s:g} s") from None
            time.sleep(0.2)  # polling a server that is starting, not synchronising a test


def _stop(process: subprocess.Popen) -> None:
    """Stop a process started in a session of its own, and everything it started (by process group)."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recording", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--wait", type=float, default=75.0, help="seconds for the page to show all the data (75)")
    parser.add_argument("--size", default="1600x1400", help="window size WIDTHxHEIGHT")
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    rerun = rerun_binary()
    if chromium is None:
        raise SystemExit("screenshot: chromium is not installed (apt-get install chromium)")
    if not args.recording.is_file():
        raise SystemExit(f"screenshot: no recording {args.recording}")
    width, height = (int(v) for v in args.size.split("x"))

    server = subprocess.Popen([rerun, "--serve-web", "--bind", "127.0.0.1", "--port", str(GRPC_PORT),
                               "--web-viewer-port", str(WEB_PORT), str(args.recording)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    to_chrome_r, to_chrome_w = os.pipe()
    from_chrome_r, from_chrome_w = os.pipe()
    try:
        _wait_for_http(f"http://127.0.0.1:{WEB_PORT}/", timeout_s=30)
        if server.poll() is not None:
            raise SystemExit(f"screenshot: the rerun server exited ({server.returncode})")
        grpc = urllib.parse.quote(f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy", safe="")
        url = f"http://127.0.0.1:{WEB_PORT}/?url={grpc}"
        with tempfile.TemporaryDirectory() as profile:
            browser = subprocess.Popen(
                [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
                 "about:blank"],
                pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                preexec_fn=lambda: (os.dup2(to_chrome_r, 3), os.dup2(from_chrome_w, 4)))
            os.close(to_chrome_r)
            os.close(from_chrome_w)
            try:
                devtools = DevTools(to_chrome_w, from_chrome_r)
                target = devtools.call("Target.createTarget", url="about:blank")["targetId"]
                session = devtools.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
                devtools.call("Emulation.setDeviceMetricsOverride", session, width=width, height=height,
                              deviceScaleFactor=1, mobile=False)
                devtools.call("Page.navigate", session, url=url)
                time.sleep(args.wait)  # the web viewer's wasm loads and streams the recording in
                shot = devtools.call("Page.captureScreenshot", session, format="png")
                args.png.parent.mkdir(parents=True, exist_ok=True)
                args.png.write_bytes(base64.b64decode(shot["data"]))
            finally:
                _stop(browser)
    finally:
        _stop(server)
    print(f"screenshot: {args.png} ({url})")


if __name__ == "__main__":
    main()
