"""The frame log, written by a process of its own from a ring in shared memory: whatever stops the run,
every frame logged is in a properly closed file, field for field (for BLF byte for byte) what python-can's
writer gave when the loop called it itself (:class:`InLoopFrameLog`, the reference), and no writer
process outlives the bench."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from harness.record.frame_log import FrameLog, FrameLogError, FrameLogSettings, FrameLogWriter

from conftest import ROOT

TESTS = Path(__file__).resolve().parent
EXIT_TIMEOUT_S = 120.0  # a guard against a hang on a loaded machine, never a synchronisation


class InLoopFrameLog:
    """The reference: the bench's FrameLog before the writer process, python-can's writer called in the loop."""

    BLF_CONTAINER_BYTES = 16 * 1024

    def __init__(self, path: Path) -> None:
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


def sample_frames(repeat: int = 1) -> list[tuple[str, can.Message]]:
    """Frames of every kind, each with how the loop logs it ("sent" or "received"); new objects each call.

    Stamps about a wall clock's, 0.1 ms apart, one going back in time (the log raises it); ``repeat``
    times over, later each time.
    """
    frames = []
    for r in range(repeat):
        t0_s = 1_700_000_000.0 + r * 0.01
        kinds = [
            ("sent", can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(range(8)))),
            ("received", can.Message(arbitration_id=0x18FF50E5, is_extended_id=True, data=b"\x01\x02\x03")),
            ("sent", can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=True, bitrate_switch=True,
                                 data=bytes(range(64)))),
            ("received", can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, is_fd=True,
                                     error_state_indicator=True, data=bytes(range(100, 112)))),
            ("received", can.Message(arbitration_id=0x7FF, is_extended_id=False, is_remote_frame=True, dlc=4)),
            ("received", can.Message(arbitration_id=0x080, is_error_frame=True, dlc=8, data=bytes(8))),
            ("sent", can.Message(arbitration_id=0x010, is_extended_id=False, data=b"")),
            ("received", can.Message(arbitration_id=0x101, is_extended_id=False, is_rx=False, channel="hil-x",
                                     data=b"\xff" * 8)),
        ]
        for i, (how, msg) in enumerate(kinds):
            msg.timestamp = t0_s + i * 1e-4
            if how == "sent":
                msg.channel = "hil-virtual"
            frames.append((how, msg))
        frames[-3][1].timestamp = t0_s  # before the frame logged before it
    return frames


def log_all(log, frames: list[tuple[str, can.Message]]) -> None:
    for how, msg in frames:
        getattr(log, how)(msg)


def fields(msg: can.Message) -> tuple:
    return (msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
            msg.channel, msg.dlc, bytes(msg.data), msg.is_fd, msg.is_rx, msg.bitrate_switch,
            msg.error_state_indicator)


def read_back(path: Path) -> list[tuple]:
    with can.LogReader(str(path)) as reader:
        return [fields(msg) for msg in reader]


def reference(path: Path, frames: list[tuple[str, can.Message]]) -> list[tuple]:
    """What the in-loop writer wrote for ``frames``, read back."""
    log = InLoopFrameLog(path)
    log_all(log, frames)
    log.close()
    return read_back(path)


def blf_object_count(path: Path) -> int:
    """The object count of the BLF header, which python-can writes when the file is closed (0 until then)."""
    with can.BLFReader(str(path)) as reader:
        return reader.object_count


def assert_same_log(path: Path, reference_path: Path, expected: list[tuple]) -> None:
    assert read_back(path) == expected
    if path.suffix == ".blf":
        assert path.read_bytes() == reference_path.read_bytes()  # the same 16 KiB containers
        assert blf_object_count(path) == len(expected)


def gone(pid: int) -> bool:
    """The process ``pid`` has exited and been reaped."""
    try:
        os.close(os.pidfd_open(pid))
    except ProcessLookupError:
        return True
    return False


@contextmanager
def watched(pids: list[int]):
    """pidfds of ``pids`` (taken now, so that a pid reused later cannot fool the test); any still running at
    the end is killed."""
    fds = [os.pidfd_open(pid) for pid in pids]
    try:
        yield fds
    finally:
        for fd in fds:
            if not select.select([fd], [], [], 0)[0]:
                signal.pidfd_send_signal(fd, signal.SIGKILL)
            os.close(fd)


def wait_all_exit(fds: list[int]) -> None:
    """Wait for every process behind ``fds`` to exit (a pidfd is readable once its process has)."""
    pending = list(fds)
    while pending:
        ready, _, _ = select.select(pending, [], [], EXIT_TIMEOUT_S)
        assert ready, f"{len(pending)} process(es) still running {EXIT_TIMEOUT_S:g} s after the bench ended"
        pending = [fd for fd in pending if fd not in ready]


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` now (every thread's)."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(child) for child in (task / "children").read_text().split()]
    return found


# -- the frames, as the in-loop writer wrote them ------------------------------------


def test_the_reference_has_every_kind_of_frame(tmp_path):
    """The comparisons below are not vacuous: the reference holds every kind the bench can meet."""
    frames = reference(tmp_path / "reference.blf", sample_frames())
    by_id = {f[1]: f for f in frames}
    assert len(frames) == 8
    assert by_id[0x123][8:11] == (True, False, True) and len(by_id[0x123][7]) == 64   # FD, tx, BRS
    assert by_id[0x1ABCDE][2] and by_id[0x1ABCDE][11]                               # extended, ESI
    assert by_id[0x7FF][3] and by_id[0x7FF][6] == 4                                 # remote, dlc 4
    assert by_id[0x080][4]                                                          # error frame
    assert by_id[0x101][9] is False                                                 # received, not rx
    stamps = [f[0] for f in frames]
    assert stamps == sorted(stamps) and len(set(stamps)) == 7                       # one stamp raised


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_every_kind_of_frame_comes_back_as_the_in_loop_writer_wrote_it(tmp_path, suffix):
    expected = reference(tmp_path / f"reference{suffix}", sample_frames())
    given = sample_frames()
    before = [fields(msg) for _, msg in given]
    with FrameLog(tmp_path / f"frames{suffix}") as log:
        log_all(log, given)
    assert log.frames == len(expected) and log.stalls == 0
    assert_same_log(tmp_path / f"frames{suffix}", tmp_path / f"reference{suffix}", expected)
    assert [fields(msg) for _, msg in given] == before  # the loop's frames are left as they were


def test_one_writer_serves_one_log_after_another(tmp_path):
    with FrameLogWriter() as writer:
        for run in range(3):
            log = writer.open(tmp_path / f"frames_{run}.blf")
            log_all(log, sample_frames(repeat=run + 1))
            log.close()
            assert log.frames == 8 * (run + 1)
    for run in range(3):
        expected = reference(tmp_path / f"reference_{run}.blf", sample_frames(repeat=run + 1))
        assert_same_log(tmp_path / f"frames_{run}.blf", tmp_path / f"reference_{run}.blf", expected)


def test_a_ring_smaller_than_the_log_loses_nothing_and_counts_stalls(tmp_path):
    # The writer drains only when asked (the interval is an hour): the fifth frame must wait for it.
    settings = FrameLogSettings(ring_frames=4, drain_interval_s=3600.0)
    with FrameLogWriter(settings) as writer:
        log = writer.open(tmp_path / "frames.blf")
        log_all(log, sample_frames(repeat=300))
        log.close()
    assert log.frames == 2400 and log.stalls >= 1
    expected = reference(tmp_path / "reference.blf", sample_frames(repeat=300))
    assert_same_log(tmp_path / "frames.blf", tmp_path / "reference.blf", expected)


def test_a_ctrl_c_while_the_ring_is_full_comes_once_the_frame_is_in(tmp_path):
    frames = sample_frames()
    with FrameLogWriter() as writer:
        log = writer.open(tmp_path / "frames.blf")
        log_all(log, frames[:3])
        claim = log._claim
        calls = []

        def full_then_interrupted(blocking=True, timeout=None):
            calls.append(blocking)
            if len(calls) == 1:
                return False              # the ring is full
            if len(calls) == 2:
                raise KeyboardInterrupt   # Ctrl-C while the loop waits for room
            return claim(blocking, timeout)

        log._claim = full_then_interrupted
        with pytest.raises(KeyboardInterrupt):
            log_all(log, frames[3:4])
        log._claim = claim
        log_all(log, frames[4:])
        log.close()
    assert calls == [False, True, True] and log.stalls == 1
    expected = reference(tmp_path / "reference.blf", sample_frames())
    assert_same_log(tmp_path / "frames.blf", tmp_path / "reference.blf", expected)


@pytest.mark.parametrize("after", ["_pack", "_post"])
def test_a_ctrl_c_as_a_frame_goes_in_leaves_the_ring_in_step(tmp_path, after):
    """Ctrl-C is raised as a call returns: after the copy into the slot, the frame is not in (and the next
    frame takes its slot); after the post, it is (and the next frame takes the next slot)."""
    frames = sample_frames(repeat=2)
    with FrameLogWriter() as writer:
        log = writer.open(tmp_path / "frames.blf")
        log_all(log, frames[:5])
        call = getattr(log, after)

        def then_interrupted(*args):
            call(*args)
            raise KeyboardInterrupt

        setattr(log, after, then_interrupted)
        with pytest.raises(KeyboardInterrupt):
            log_all(log, frames[5:6])
        setattr(log, after, call)
        log_all(log, frames[6:])
        log.close()
    kept = sample_frames(repeat=2)
    if after == "_pack":
        del kept[5]
    expected = reference(tmp_path / "reference.blf", kept)
    assert log.frames == len(kept)
    assert_same_log(tmp_path / "frames.blf", tmp_path / "reference.blf", expected)


# -- the writer process: gone after close, an error (not a hang) when it fails ----------------


def test_the_writer_process_is_gone_after_close(tmp_path):
    writer = FrameLogWriter()
    writer.open(tmp_path / "a.blf").close()
    assert not gone(writer.pid)  # serves the next log
    writer.close()
    assert gone(writer.pid)

    log = FrameLog(tmp_path / "b.blf")  # a writer of its own
    pid = log._writer.pid
    log.close()
    assert gone(pid)


def test_a_file_that_cannot_be_written_is_a_frame_log_error_and_stops_its_writer(tmp_path):
    with pytest.raises(FrameLogError, match="cannot open the frame log .*no_such_folder"):
        FrameLog(tmp_path / "no_such_folder" / "frames.blf")
    with FrameLogWriter() as writer:
        with pytest.raises(FrameLogError, match="cannot open the frame log .*frames.nonsense"):
            writer.open(tmp_path / "frames.nonsense")
        with writer.open(tmp_path / "frames.blf") as log:  # the writer still serves
            log_all(log, sample_frames())
    assert gone(writer.pid)
    assert len(read_back(tmp_path / "frames.blf")) == 8


def test_a_writer_that_dies_is_an_error_not_a_hang(tmp_path):
    writer = FrameLogWriter(FrameLogSettings(ring_frames=4))
    try:
        log = writer.open(tmp_path / "frames.blf")
        with watched([writer.pid]) as fds:
            os.kill(writer.pid, signal.SIGKILL)
            wait_all_exit(fds)
        with pytest.raises(FrameLogError, match="writer process exited"):
            log_all(log, sample_frames())  # the fifth frame finds the ring full and nobody to drain it
        with pytest.raises(FrameLogError, match="may be incomplete"):
            log.close()
    finally:
        writer.close()
    assert gone(writer.pid)


# -- whatever stops the bench ------------------------------------------------------------

#: A bench in miniature: a writer, one log, every sample frame logged; then its pid, and it waits to be killed.
DRIVER = """
import sys
from pathlib import Path
from harness.record.frame_log import FrameLogWriter
from test_frame_log import log_all, sample_frames

writer = FrameLogWriter()
log_all(writer.open(Path(sys.argv[1])), sample_frames(repeat=int(sys.argv[2])))
print(writer.pid, flush=True)
sys.stdin.read()
"""


@pytest.mark.parametrize(("how", "sig"), [("the bench", signal.SIGKILL), ("its process group", signal.SIGTERM)])
def test_a_bench_killed_outright_leaves_a_complete_log_and_no_process(tmp_path, how, sig):
    path = tmp_path / "frames.blf"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])}
    bench = subprocess.Popen([sys.executable, "-c", DRIVER, str(path), "50"], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env,
                             start_new_session=True)
    try:
        line = bench.stdout.readline()  # every frame is in the ring (most not yet in the file)
        assert line.strip().isdigit(), bench.communicate(timeout=EXIT_TIMEOUT_S)[1]
        with watched(children(bench.pid)) as fds:  # the writer and multiprocessing's resource tracker
            assert int(line) in children(bench.pid) and len(fds) >= 2
            if sig == signal.SIGKILL:
                bench.kill()
            else:
                os.killpg(bench.pid, sig)
            bench.communicate(timeout=EXIT_TIMEOUT_S)
            assert bench.returncode == -sig
            wait_all_exit(fds)
    finally:
        bench.kill()
        bench.communicate()
    expected = reference(tmp_path / "reference.blf", sample_frames(repeat=50))
    assert_same_log(path, tmp_path / "reference.blf", expected)


@pytest.mark.bus
@pytest.mark.parametrize(("sig", "error"), [(signal.SIGINT, "interrupted by the user"),
                                            (signal.SIGTERM, "interrupted (signal SIGTERM)")])
def test_an_interrupted_bench_run_leaves_a_complete_log_and_no_process(tmp_path, sig, error):
    """Ctrl-C at a terminal, or a kill of the process group: the writer gets the signal too, and still waits
    for the bench to close the log."""
    out = tmp_path / "out"
    bench = subprocess.Popen(  # 3 s, 30000 ticks: the signal lands mid-run
        [sys.executable, "-m", "harness.cli", "compare", "espina_table2_no_load", "--set", "scenario.duration_s=3.0",
         "--out", str(out), "--no-rrd"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True,
    )
    try:
        for line in bench.stderr:  # wait for the event, not for a time
            if line.startswith("espina_table2_no_load / none: running"):
                break
        with watched(children(bench.pid)) as fds:  # the frame log's writer among them
            os.killpg(bench.pid, sig)              # the whole group
            _, stderr = bench.communicate(timeout=EXIT_TIMEOUT_S)
            wait_all_exit(fds)
    finally:
        bench.kill()
        bench.communicate()
    assert bench.returncode == 130, stderr
    assert len(fds) >= 1
    report = json.loads((out / "report.json").read_text())
    result = report["results"]["none"]
    assert result["error"] == error
    frames = list(can.LogReader(str(out / "frames_none.blf")))
    assert len(frames) == result["timing"]["frames_logged"] == blf_object_count(out / "frames_none.blf")
    ticks = len((out / "trace_none.csv").read_text().splitlines()) - 1
    feedback = sum(f.arbitration_id == 0x100 for f in frames)
    assert ticks < 30001 and feedback in (ticks, ticks + 1)  # stopped early, every tick's frame logged
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps)
