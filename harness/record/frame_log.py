"""The complete frame log of a run, through python-can's own writer, in a process of its own.

``can.Logger`` picks BLF/ASC/... by suffix, so the log replays with
``python -m can.player`` and converts with ``python -m can.logconvert`` for
``cantools decode``.

Writing each frame through python-can cost a lockstep loop 11 us a frame on
average (16 us across processes), 15 % and 8 % of its time, and BLF
compresses each container with zlib when it fills (about 0.2 ms for a 16 KiB
container), a late realtime tick now and then. (A writer thread would take
the flushes off the path, but in CPython a second thread holding the GIL
stalls the loop worse.) So the loop only copies each frame's fields into a
ring in shared memory, 6 us (9.5 us) in the same runs, and a writer process
(:mod:`harness.record.frame_writer`, spawned, with a GIL of its own, on the
CPUs the plant's loop does not use) writes them, at 7-12 us of its own CPU
a frame. A :class:`FrameLogWriter` is meant to serve a whole bench invocation
(a spawned Python takes about half a second to start): one :class:`FrameLog`
after another, each opened with :meth:`FrameLogWriter.open`.

Usage::

    with FrameLogWriter() as writer:
        for strategy in strategies:
            frame_log = writer.open(out_dir / f"frames_{strategy}.blf")
            try:
                ...  # the loop calls frame_log.sent(msg) and frame_log.received(msg)
            finally:
                frame_log.close()  # returns once every frame is in the file and the file is closed

``FrameLog(path)`` alone starts a writer of its own, and stops it at close.
"""

from __future__ import annotations

import multiprocessing
import os
from dataclasses import dataclass
from multiprocessing import shared_memory
from multiprocessing.connection import wait
from pathlib import Path

import can

from harness.affinity import plan_cpus
from harness.errors import HilError
from harness.lifeline import stop_signals_held
from harness.record.frame_writer import RECORD, serve


class FrameLogError(HilError):
    """The frame log could not be written, or may be incomplete (names the file and why)."""


@dataclass(frozen=True)
class FrameLogSettings:
    """The ring between the loop and the writer process.

    ``ring_frames``: 65536 frames (5.6 MB) is 4 s of a lockstep run at full
    speed (15 000-17 000 frames/s here). The writer, woken every
    ``drain_interval_s``, let at most 800-2200 frames wait in it in 10 s
    lockstep runs on this 2-core build machine at a load average of 3-4
    (in process on ``virtual`` and across processes on ``udp_multicast``):
    the loop never waited. Draining 50 ms at a time rather than 10 costs the
    writer less CPU a frame (its code stays warm), which the loop's
    processes share its two cores with.
    """

    ring_frames: int = 1 << 16
    drain_interval_s: float = 0.05

    def __post_init__(self) -> None:
        if self.ring_frames < 1 or not self.drain_interval_s > 0:
            raise ValueError(f"a ring needs at least one frame and a positive drain interval: {self}")


class FrameLogWriter:
    """The writer process and its ring: one per bench invocation, a :class:`FrameLog` at a time.

    A context manager; :meth:`close` ends the process (and closes a log still
    open). The process runs in a process group of its own, ignores Ctrl-C
    and SIGHUP and finishes what the bench tells it; if the bench dies (even
    by SIGKILL), it writes what is in the ring, closes the log, unlinks the
    ring and its semaphores and exits.
    """

    START_TIMEOUT_S = 60.0   # a spawned Python with python-can, on a loaded machine
    REPLY_TIMEOUT_S = 60.0   # to open a file, or to write out a full ring and close it
    EXIT_TIMEOUT_S = 10.0
    STALL_POLL_S = 0.25      # a loop waiting for room looks this often whether the writer is alive

    def __init__(self, settings: FrameLogSettings = FrameLogSettings()) -> None:
        self.settings = settings
        context = multiprocessing.get_context("spawn")
        self._shm = shared_memory.SharedMemory(create=True, size=RECORD.size * settings.ring_frames)
        self._free = context.Semaphore(settings.ring_frames)
        self._used = context.Semaphore(0)
        self._conn, child_conn = context.Pipe()
        self._process = context.Process(
            target=serve, name="hil-frame-log", daemon=True,
            args=(child_conn, self._shm.name, settings.ring_frames, self._free, self._used,
                  settings.drain_interval_s))
        self._open: FrameLog | None = None
        self._broken: str | None = None  # why the process cannot be used any more
        self._closed = False
        # The writer leaves the bench's process group as it starts (harness.lifeline): a signal to the
        # group (Ctrl-C, a kill of the group) reaches the bench alone, which closes the log first.
        ready = False
        try:
            try:
                with stop_signals_held():
                    self._process.start()
            finally:
                child_conn.close()
            cpus = plan_cpus()
            if cpus:  # never on the CPU a realtime plant's loop will have to itself
                os.sched_setaffinity(self._process.pid, cpus.controller)
            try:
                self._reply("start", self.START_TIMEOUT_S)
            except FrameLogError as err:
                if self._process.exitcode is None:
                    raise
                raise FrameLogError(f"{err}: its error is above; a script that runs the bench must guard its top "
                                    "level with if __name__ == '__main__' (the writer is a process spawned by "
                                    "multiprocessing, which imports the script again: docs/api.md)") from None
            ready = True
        finally:  # whatever stops the start (Ctrl-C included), the process ends and the ring is released
            if not ready:
                self._stop()

    @property
    def pid(self) -> int:
        """The writer process's pid."""
        return self._process.pid

    def open(self, path: Path) -> FrameLog:
        """Start the frame log ``path`` (its suffix picks the format); FrameLogError if it cannot be written."""
        return FrameLog(path, self)

    def close(self) -> None:
        """Close the log still open (if any), end the process and free the ring; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._open is not None:
                self._open.close()
        finally:
            self._stop()

    def __enter__(self) -> FrameLogWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # -- for FrameLog -----------------------------------------------------------------

    def _begin(self, log: FrameLog) -> None:
        if self._closed or self._broken:
            raise FrameLogError(f"cannot open the frame log {log.path}: "
                                f"{self._broken or 'its writer process was closed'}")
        if self._open is not None:
            raise RuntimeError(f"{self._open.path} is still open: a writer serves one frame log at a time")
        options = {"max_container_size": FrameLog.BLF_CONTAINER_BYTES} if log.path.suffix.lower() == ".blf" else {}
        self._send(("open", str(log.path), options), log.path)
        answer = self._reply("open the frame log", self.REPLY_TIMEOUT_S, log.path)
        if answer[0] != "opened":
            raise FrameLogError(f"cannot open the frame log {log.path}: {answer[1]}")
        self._open = log

    def _end(self, log: FrameLog) -> int:
        """Close ``log``; once this returns, its every frame is in the file: how many."""
        self._open = None
        self._send(("close",), log.path)
        _, written, error = self._reply("write out and close the frame log", self.REPLY_TIMEOUT_S, log.path)
        if error is not None:
            raise FrameLogError(f"the frame log {log.path} is incomplete: {error}")
        if written < log.frames:
            raise FrameLogError(f"the frame log {log.path} has {written} of the {log.frames} frames logged")
        return written

    def _ask_to_drain(self, path: Path) -> None:
        self._send(("drain",), path)

    def _check_alive(self, path: Path) -> None:
        if not self._process.is_alive():
            self._broken = f"its writer process exited (exit code {self._process.exitcode})"
            raise FrameLogError(f"cannot log frames to {path}: {self._broken}")

    # -- the process ------------------------------------------------------------------

    def _send(self, command: tuple, path: Path) -> None:
        if self._broken:
            raise FrameLogError(f"the frame log {path} may be incomplete: {self._broken}")
        try:
            self._conn.send(command)
        except OSError as err:  # the process is gone and its end of the pipe with it
            self._process.join(self.EXIT_TIMEOUT_S)
            self._broken = f"its writer process exited (exit code {self._process.exitcode})"
            raise FrameLogError(f"the frame log {path} may be incomplete: {self._broken}") from err

    def _reply(self, doing: str, timeout_s: float, path: Path | None = None) -> tuple:
        """The process's answer; FrameLogError if it dies or does not answer in time (it is stopped)."""
        try:
            ready = wait([self._conn, self._process.sentinel], timeout_s)
            if self._conn in ready:
                return self._conn.recv()
        except EOFError:
            pass
        except KeyboardInterrupt:  # its answer may still come, and would answer the next question
            self._broken = f"it was interrupted while its writer process was to {doing}"
            raise
        if ready:
            self._process.join(self.EXIT_TIMEOUT_S)
            self._broken = f"its writer process exited (exit code {self._process.exitcode})"
        else:
            self._broken = f"its writer process did not {doing} within {timeout_s:g} s; it was stopped"
            self._process.kill()
            self._process.join()
        where = f" ({path})" if path is not None else ""
        raise FrameLogError(f"frame log{where}: {self._broken}")

    def _stop(self) -> None:
        """End the process (every log is closed by now: a kill loses nothing) and free the ring."""
        try:
            if self._process.is_alive():
                try:
                    self._conn.send(("exit",))
                except OSError:
                    pass
                self._process.join(self.EXIT_TIMEOUT_S)
                if self._process.is_alive():
                    self._process.kill()
                    self._process.join()
        finally:
            self._release()

    def _release(self) -> None:
        self._conn.close()
        self._shm.close()
        self._shm.unlink()


class FrameLog:
    """Every frame the bench sent or received, through python-can's writer, in the writer process.

    Sent frames keep the wall-clock stamp the bench gave them as it sent them;
    received frames keep the interface's timestamp; either is raised if needed
    to keep the log in time order. The bench runs one bus, logged as the
    writer's default channel: BLF channels are small integers, and python-can
    names channels with strings (``virtual``'s ``hil-...``, a multicast group).
    The frames given are not changed.

    If the ring is full, the loop waits for the writer (``stalls`` counts the
    waits; a Ctrl-C meanwhile is raised once the frame is in): no frame is
    ever dropped. ``frames`` counts the frames logged; after :meth:`close`,
    the frames in the file.
    """

    BLF_CONTAINER_BYTES = 16 * 1024  # python-can's default 128 KiB takes 1.2-1.7 ms to compress

    def __init__(self, path: Path, writer: FrameLogWriter | None = None) -> None:
        """Start the log ``path`` in ``writer``'s process, or in a process of its own if none is given."""
        self.path = Path(path)
        self.frames = 0
        self.stalls = 0
        self._last_s = 0.0
        self._closed = False
        self._private = writer is None
        self._writer = FrameLogWriter() if writer is None else writer
        begun = False
        try:
            self._writer._begin(self)
            begun = True
        finally:
            if not begun and self._private:
                self._writer.close()
        self._buffer = self._writer._shm.buf
        self._ring_bytes = RECORD.size * self._writer.settings.ring_frames
        self._offset = 0  # the writer reads from slot 0 of each log too
        self._claim = self._writer._free.acquire
        self._post = self._writer._used.release
        self._pack = RECORD.pack_into

    def sent(self, msg: can.Message) -> None:
        """A frame the bench sent (logged as transmitted)."""
        self._log(msg, False)

    def received(self, msg: can.Message) -> None:
        """A frame the bench received (``is_rx`` as the interface gave it)."""
        self._log(msg, msg.is_rx)

    def _log(self, msg: can.Message, is_rx: bool) -> None:
        timestamp_s = msg.timestamp
        if timestamp_s < self._last_s:
            timestamp_s = self._last_s
        self._last_s = timestamp_s
        interrupt = None if self._claim(False) else self._wait_for_room()
        data = msg.data
        offset = self._offset
        self._pack(self._buffer, offset, timestamp_s, msg.arbitration_id, msg.dlc, len(data), is_rx,
                   msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd, msg.bitrate_switch,
                   msg.error_state_indicator, data)
        try:
            self._post()
        finally:
            # A Ctrl-C is raised as a call returns: once the post has returned, the writer reads this slot,
            # so the next frame must go to the next one (a Ctrl-C before it: this slot is written again).
            self._offset = (offset + RECORD.size) % self._ring_bytes
            self.frames += 1
        if interrupt is not None:
            raise interrupt

    def _wait_for_room(self) -> KeyboardInterrupt | None:
        """The ring is full: count a stall, have the writer drain now, wait for a slot.

        Returns a Ctrl-C that came meanwhile, for the caller to raise once the frame is in.
        """
        self.stalls += 1
        self._writer._ask_to_drain(self.path)
        interrupt = None
        while True:
            try:
                if self._claim(True, self._writer.STALL_POLL_S):
                    return interrupt
            except KeyboardInterrupt as err:
                interrupt = err
            self._writer._check_alive(self.path)

    def close(self) -> None:
        """Return once every frame logged is in the file and the file is closed; idempotent.

        FrameLogError if the log may be incomplete (the writer failed or died).
        """
        if self._closed:
            return
        self._closed = True
        try:
            self.frames = self._writer._end(self)
        finally:
            if self._private:
                self._writer.close()

    def __enter__(self) -> FrameLog:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class UnkeptFrameLog:
    """The frame log of a run whose frames are not kept: a sweep's point (:mod:`harness.sweep`), fully
    determined by its settings, keeps its scores, and ``hil run`` with the same settings gives its frame log
    bit for bit. It counts the frames, as :class:`FrameLog` does, and writes nothing (no writer process
    either)."""

    path = None
    stalls = 0

    def __init__(self) -> None:
        self.frames = 0

    def sent(self, msg: can.Message) -> None:
        self.frames += 1

    def received(self, msg: can.Message) -> None:
        self.frames += 1

    def close(self) -> None:
        pass
