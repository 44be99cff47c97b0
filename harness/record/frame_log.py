"""The complete frame log of a run, through python-can's own writer.

``can.Logger`` picks BLF/ASC/... by suffix, so the log replays with
``python -m can.player`` and converts with ``python -m can.logconvert`` for
``cantools decode``.
"""

from __future__ import annotations

from pathlib import Path

import can


class FrameLog:
    """Every frame the bench sent or received, through python-can's writer.

    BLF compresses each container with zlib when it fills, on the control
    path: 1.2-1.7 ms for python-can's default 128 KiB container, which makes
    a realtime tick late about once a second. The log uses 16 KiB containers:
    about 0.2 ms a flush. (A writer thread would take the flushes off the
    path, but in CPython a second thread holding the GIL stalls the loop
    worse.)

    Sent frames keep the wall-clock stamp the bench gave them as it sent them;
    received frames keep the interface's timestamp; either is raised if needed
    to keep the log in time order. The bench runs one bus, logged as the
    writer's default channel: BLF channels are small integers, and python-can
    names channels with strings (``virtual``'s ``hil-...``, a multicast group).
    """

    BLF_CONTAINER_BYTES = 16 * 1024

    def __init__(self, path: Path) -> None:
        self.path = path
        options = {"max_container_size": self.BLF_CONTAINER_BYTES} if path.suffix.lower() == ".blf" else {}
        self._writer = can.Logger(str(path), **options)
        self.frames = 0
        self._last_s = 0.0

    def sent(self, msg: can.Message) -> None:
        msg.timestamp = self._last_s = max(msg.timestamp, self._last_s)
        msg.is_rx = False
        msg.channel = None
        self._writer.on_message_received(msg)
        self.frames += 1

    def received(self, msg: can.Message) -> None:
        msg.timestamp = self._last_s = max(msg.timestamp, self._last_s)
        msg.channel = None
        self._writer.on_message_received(msg)
        self.frames += 1

    def close(self) -> None:
        self._writer.stop()
