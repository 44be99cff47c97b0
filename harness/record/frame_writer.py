"""The frame log's writer process: frames from a ring in shared memory, through python-can's writer.

The loop (:class:`harness.record.frame_log.FrameLog`) copies each frame's
fields into the next slot of a ring (one :data:`RECORD` a slot, in a
``multiprocessing.shared_memory`` block) and posts the ``used`` semaphore;
this process takes the posted slots, releases them through the ``free``
semaphore, makes a ``can.Message`` of each and hands it to ``can.Logger``,
as the loop used to. The semaphores carry the count and order the memory: a
slot is read only after the post that follows its write.

It wakes every ``drain_interval_s``, on a command, or when its parent dies:
``open``/``close`` a log (each answered), ``drain`` (the loop found the ring
full), ``exit``. Whatever ends it (``exit``, its parent gone, SIGTERM), it
first writes what is in the ring and closes the log properly (the BLF
footer); a parent gone without a word (killed) leaves it the ring and the
semaphores to unlink too. It runs in a process group of its own
(:mod:`harness.lifeline`), so a signal meant for the bench's group never
reaches it; Ctrl-C and SIGHUP are ignored all the same: the bench decides
what happens next. SIGTERM is a deadline (multiprocessing sends it to a
daemon left running at exit, systemd to a whole cgroup): ``TERM_GRACE_S``
later, whatever the bench is doing, this process writes what it has and
ends.

python-can is imported once the process has said it is ready (~0.3 s of its
start-up, while the bench goes on starting its rerun recorder).
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import signal
import struct
import time
from multiprocessing import shared_memory
from multiprocessing.connection import Connection, wait

from harness.lifeline import forget_shared_memory, leave_process_group

_new_message = object.__new__  # a can.Message whose slots the writer fills

#: One frame in the ring: timestamp_s, arbitration_id, dlc, data length, is_rx, is_extended_id,
#: is_remote_frame, is_error_frame, is_fd, bitrate_switch, error_state_indicator, data (zero-padded).
RECORD = struct.Struct("<dIBB7?64s")

TERM_GRACE_S = 30.0  # after SIGTERM: for the bench to close the log (stopping a controller takes up to 10 s)


class _Log:
    """One open ``can.Logger``; a writer that fails stops writing and says why at the end."""

    def __init__(self, path: str, options: dict) -> None:
        import can

        self.writer = can.Logger(path, **options)
        self.message_type = can.Message
        self.frames = 0
        self.error: str | None = None

    def write(self, fields: tuple) -> None:
        (timestamp_s, arbitration_id, dlc, length, is_rx, is_extended_id, is_remote_frame, is_error_frame,
         is_fd, bitrate_switch, error_state_indicator, data) = fields
        if self.error is not None:
            return
        # The message can.Message(timestamp=..., ..., channel=None, dlc=dlc, data=data[:length]) would be, its
        # slots filled directly: 1.4 us instead of 3.9 (harness.wire.codec builds frames the same way).
        msg = _new_message(self.message_type)
        msg.timestamp = timestamp_s
        msg.arbitration_id = arbitration_id
        msg.is_extended_id = is_extended_id
        msg.is_remote_frame = is_remote_frame
        msg.is_error_frame = is_error_frame
        msg.channel = None
        msg.dlc = dlc
        msg.data = bytearray(data[:length])
        msg.is_fd = is_fd
        msg.is_rx = is_rx
        msg.bitrate_switch = bitrate_switch
        msg.error_state_indicator = error_state_indicator
        try:
            self.writer.on_message_received(msg)
        except Exception as err:  # a full disk, a writer's bug: the bench hears it at close, the ring keeps moving
            self.error = f"{type(err).__name__}: {err}"
            return
        self.frames += 1

    def close(self) -> str | None:
        """Close the file (BLF: the last container and the header); why it is incomplete, or None."""
        try:
            self.writer.stop()
        except Exception as err:
            self.error = self.error or f"{type(err).__name__}: {err}"
        return self.error


class _Writer:
    """The process's state: the ring, the connection to the bench, the log open now."""

    def __init__(self, conn: Connection, ring_name: str, ring_frames: int, free, used,
                 drain_interval_s: float) -> None:
        self.conn = conn
        self.ring_name = ring_name
        self.shm = shared_memory.SharedMemory(name=ring_name)
        self.ring_bytes = RECORD.size * ring_frames
        self.free, self.used = free, used
        self.drain_interval_s = drain_interval_s
        self.offset = 0
        self.log: _Log | None = None
        self.stop_at_s: float | None = None  # monotonic; set by SIGTERM
        self.bench_group = os.getpgid(0)  # the bench's: serve() leaves it once this is made

    def on_sigterm(self, signum, frame) -> None:
        if self.stop_at_s is None:
            self.stop_at_s = time.monotonic() + TERM_GRACE_S

    def run(self) -> None:
        parent = multiprocessing.parent_process()
        sources = [self.conn, parent.sentinel]  # the sentinel is readable once the parent is gone
        self.conn.send(("ready",))
        try:
            importlib.import_module("can")
            while self.stop_at_s is None or time.monotonic() < self.stop_at_s:
                timeout_s = self.drain_interval_s
                if self.stop_at_s is not None:
                    timeout_s = min(timeout_s, max(0.0, self.stop_at_s - time.monotonic()))
                ready = wait(sources, timeout_s)
                self.drain()
                if parent.sentinel in ready:
                    return
                if self.conn in ready and not self.obey():
                    return
        finally:
            self.drain()
            if self.log is not None:
                self.log.close()
            self.shm.close()
            if not parent.is_alive():  # killed: the bench cannot unlink them any more
                # (multiprocessing has no public name for a semaphore: its _semlock has it)
                forget_shared_memory(self.bench_group, blocks=(self.ring_name,),
                                     semaphores=(self.free._semlock.name, self.used._semlock.name))

    def obey(self) -> bool:
        """Carry out the bench's next command; False once the process should end."""
        try:
            command = self.conn.recv()
        except EOFError:  # the bench closed its end without saying "exit": it is going
            return False
        if command[0] == "open":
            _, path, options = command
            self.offset = 0  # the bench's log starts at slot 0 too: the ring is empty between logs
            try:
                self.log = _Log(path, options)
            except Exception as err:  # a path that cannot be written, a suffix python-can has no writer for
                self.conn.send(("failed", f"{type(err).__name__}: {err}"))
            else:
                self.conn.send(("opened",))
        elif command[0] == "close":
            log, self.log = self.log, None
            self.conn.send(("closed", log.frames, log.close()) if log else ("closed", 0, "no log was open"))
        elif command[0] == "exit":
            return False
        return True  # "drain": done on every wake

    def drain(self) -> None:
        """Write every slot the loop has posted (the log open now has them all)."""
        if self.log is None:
            return
        buffer, take, give_back, unpack = self.shm.buf, self.used.acquire, self.free.release, RECORD.unpack_from
        while take(False):
            fields = unpack(buffer, self.offset)
            give_back()
            self.offset = (self.offset + RECORD.size) % self.ring_bytes
            self.log.write(fields)


def serve(conn: Connection, ring_name: str, ring_frames: int, free, used, drain_interval_s: float) -> None:
    """The writer process's entry point (spawned by :class:`harness.record.frame_log.FrameLogWriter`)."""
    writer = _Writer(conn, ring_name, ring_frames, free, used, drain_interval_s)
    leave_process_group({signal.SIGINT: signal.SIG_IGN, signal.SIGHUP: signal.SIG_IGN,
                         signal.SIGTERM: writer.on_sigterm})
    writer.run()
