"""Regenerate the README's pictures: run the scenarios, then photograph their rerun view and report.html (and a
sweep's sweep.html).

    .venv/bin/python scripts/screenshots.py                  # every picture, into docs/
    .venv/bin/python scripts/screenshots.py --only table2_report --wait 90

Each picture is a bundled scenario's ``hil compare`` (into ``--out``, ``out/screenshots`` by default), then
either its ``trace.rrd`` in rerun's web viewer or its ``report.html``, rendered by Debian's ``chromium``
(``apt-get install chromium``) headless.

* The recording is served by the ``rerun`` binary (``--serve-web``) on loopback only; the web viewer needs
  about 25 s of real time before the data show, longer for a whole compare (``--wait``, 75 s), and says
  nothing when it is done, so the picture is taken after ``--wait`` seconds.
* report.html is a file: the picture is taken once the page has loaded (its plots are embedded), at the
  page's full height up to ``--max-height``.

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: JSON messages
separated by NUL bytes on file descriptors 3 and 4), which needs no websocket library. The browser and
the server are stopped at the end by process group.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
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
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from harness.view.options import rerun_binary

ROOT = Path(__file__).resolve().parent.parent
GRPC_PORT = 9878  # not the bench's own 9876/9877/9090, which a run may still be serving
WEB_PORT = 9092
READ_TIMEOUT_S = 60.0
PAGE_LOAD_TIMEOUT_S = 30.0
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--remote-debugging-pipe",
)


@dataclass(frozen=True)
class Picture:
    """One README picture: ``scenario``'s compare, photographed as ``what`` (``rerun`` or ``page``); or, ``what``
    ``sweep``, ``scenario`` a sweep file whose sweep.html is photographed."""

    name: str
    scenario: str
    what: str

    @property
    def png(self) -> Path:
        return ROOT / "docs" / f"{self.name}.png"


PICTURES = (
    Picture("table2_report", "espina_table2_no_load", "page"),
    Picture("table2_compare", "espina_table2_no_load", "rerun"),
    Picture("ghoshal_fig2_compare", "ghoshal_fig2_pi_rollover", "rerun"),
    Picture("sweep_inertia", "examples/sweeps/espina_inertia_mismatch.toml", "sweep"),
)


class DevTools:
    """The DevTools protocol over Chromium's debugging pipe (events are read and dropped)."""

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


class Tab:
    """One page in the headless browser, of a given size."""

    def __init__(self, devtools: DevTools, width: int, height: int) -> None:
        self.devtools = devtools
        self.width = width
        target = devtools.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = devtools.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        self.resize(height)

    def resize(self, height: int) -> None:
        self.devtools.call("Emulation.setDeviceMetricsOverride", self.session, width=self.width, height=height,
                           deviceScaleFactor=1, mobile=False)

    def open(self, url: str) -> None:
        self.devtools.call("Page.navigate", self.session, url=url)

    def loaded(self) -> bool:
        state = self.devtools.call("Runtime.evaluate", self.session, expression="document.readyState")
        return state.get("result", {}).get("value") == "complete"

    def content_height(self) -> int:
        metrics = self.devtools.call("Page.getLayoutMetrics", self.session)
        return int(metrics["cssContentSize"]["height"])

    def save(self, png: Path) -> None:
        shot = self.devtools.call("Page.captureScreenshot", self.session, format="png")
        png.parent.mkdir(parents=True, exist_ok=True)
        png.write_bytes(base64.b64decode(shot["data"]))


@contextlib.contextmanager
def browser(chromium: str, width: int, height: int) -> Iterator[Tab]:
    """A headless Chromium with one tab, stopped at the end."""
    to_chrome_r, to_chrome_w = os.pipe()
    from_chrome_r, from_chrome_w = os.pipe()
    with tempfile.TemporaryDirectory() as profile:
        process = subprocess.Popen(
            [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
             "about:blank"],
            pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            preexec_fn=lambda: (os.dup2(to_chrome_r, 3), os.dup2(from_chrome_w, 4)))
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        try:
            yield Tab(DevTools(to_chrome_w, from_chrome_r), width, height)
        finally:
            _stop(process)


@contextlib.contextmanager
def web_viewer(recording: Path) -> Iterator[str]:
    """rerun's web viewer serving ``recording`` on loopback; yields the page's URL."""
    server = subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port", str(GRPC_PORT),
                               "--web-viewer-port", str(WEB_PORT), str(recording)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_for_http(f"http://127.0.0.1:{WEB_PORT}/", timeout_s=30)
        if server.poll() is not None:
            raise SystemExit(f"screenshots: the rerun server exited ({server.returncode})")
        grpc = urllib.parse.quote(f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy", safe="")
        yield f"http://127.0.0.1:{WEB_PORT}/?url={grpc}"
    finally:
        _stop(server)


def photograph_recording(chromium: str, recording: Path, png: Path, size: tuple[int, int], wait_s: float) -> None:
    with web_viewer(recording) as url, browser(chromium, *size) as tab:
        tab.open(url)
        time.sleep(wait_s)  # the web viewer's wasm loads and streams the recording in; it signals nothing
        tab.save(png)


def photograph_page(chromium: str, page: Path, png: Path, width: int, max_height: int) -> None:
    with browser(chromium, width, 800) as tab:
        tab.open(page.resolve().as_uri())
        deadline = time.monotonic() + PAGE_LOAD_TIMEOUT_S
        while not tab.loaded():
            if time.monotonic() > deadline:
                raise SystemExit(f"screenshots: {page} did not load within {PAGE_LOAD_TIMEOUT_S:g} s")
            time.sleep(0.1)  # polling the page's state
        tab.resize(min(tab.content_height(), max_height))
        tab.save(png)


def _wait_for_http(url: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise SystemExit(f"screenshots: {url} did not answer within {timeout_s:g} s") from None
            time.sleep(0.2)  # polling a server that is starting


def _stop(process: subprocess.Popen) -> None:
    """Stop a process started in a session of its own, and everything it started (by process group)."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not WIDTHxHEIGHT: {text!r}") from None
    return width, height


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", action="append", choices=[p.name for p in PICTURES],
                        help="this picture only (repeatable)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "screenshots", help="the runs' folders")
    parser.add_argument("--wait", type=float, default=75.0, help="seconds for the web viewer to show the data")
    parser.add_argument("--size", type=_size, default=(1600, 1400), help="rerun's window, WIDTHxHEIGHT")
    parser.add_argument("--page-width", type=int, default=1280, help="report.html's width in pixels")
    parser.add_argument("--max-height", type=int, default=2400, help="report.html's picture at most this tall")
    parser.add_argument("--sweep-height", type=int, default=1950, help="sweep.html's picture: its top, this tall")
    args = parser.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("screenshots: chromium is not installed (apt-get install chromium)", file=sys.stderr)
        return 2
    pictures = [p for p in PICTURES if not args.only or p.name in args.only]
    hil = Path(sys.executable).with_name("hil")
    for scenario in dict.fromkeys(p.scenario for p in pictures if p.what != "sweep"):
        subprocess.run([str(hil), "-q", "compare", scenario, "--out", str(args.out / scenario), "--force"],
                       check=True, stdout=subprocess.DEVNULL)
    for picture in pictures:
        folder = args.out / picture.scenario
        if picture.what == "sweep":
            folder = args.out / picture.name
            subprocess.run([str(hil), "-q", "sweep", picture.scenario, "--out", str(folder.resolve()), "--force"],
                           check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
            photograph_page(chromium, folder / "sweep.html", picture.png, args.page_width, args.sweep_height)
        elif picture.what == "page":
            photograph_page(chromium, folder / "report.html", picture.png, args.page_width, args.max_height)
        else:
            photograph_recording(chromium, folder / "trace.rrd", picture.png, args.size, args.wait)
        print(f"screenshots: {picture.png.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
