"""What a run leaves behind: the trace arrays and the complete frame log.

The trace holds one row per control tick (t = k * Ts), one column per signal
with its unit in the name. Controller telemetry arrives asynchronously and is
filed under the tick whose feedback counter it echoes. The frame log is
python-can's own writer (``can.Logger`` picks BLF/ASC/... by suffix), so it
replays with ``python -m can.player`` and converts with ``python -m
can.logconvert`` for ``cantools decode``.
"""

from __future__ import annotations

from multiprocessing import shared_memory
from pathlib import Path

import can
import numpy as np

#: Trace columns, in file order. Sample k is the state at tick k, with the
#: controller's answer to it: ``torque_command_nm`` and the telemetry columns.
#: ``torque_applied_nm`` (the command in force, ``command_delay_periods``
#: older), ``iq_ref_a``, ``torque_limited``, ``voltage_limited_s`` (time at the
#: converter limit) and ``load_torque_nm`` describe the period [k, k+1) that
#: starts there (NaN at the last tick).
COLUMNS = (
    "t_s",
    "speed_ref_rad_s",
    "speed_rad_s",
    "torque_command_nm",
    "torque_applied_nm",
    "iq_ref_a",
    "iq_a",
    "id_a",
    "vd_v",
    "vq_v",
    "voltage_limit_v",
    "torque_nm",
    "load_torque_nm",
    "torque_limited",
    "voltage_limited_s",
    "integrator_nm",
    "unsaturated_output_nm",
    "saturated",
)
#: The phase-current loop's columns (Ghoshal & John), per phase a, b, c.
#: ``i*_ref_a`` is the reference the bench sent (in open loop, the stimulus
#: in amperes), ``i*_a`` the measured current (zero in open loop),
#: ``e*_v`` the error in the controller's unit that those two frames give,
#: ``v*_command_v`` the controller's answer, ``y*_v`` and ``saturated_*`` its
#: telemetry (the output before saturation, in its own unit);
#: ``v*_applied_v`` and ``voltage_limited_*`` (the bus clipped the command)
#: describe the period [k, k+1).
PHASES = "abc"
PHASE_COLUMNS = ("t_s",) + tuple(
    f"{name}{phase}{unit}" for name, unit in (
        ("i", "_ref_a"), ("i", "_a"), ("e", "_v"), ("v", "_command_v"), ("v", "_applied_v"), ("y", "_v"),
    ) for phase in PHASES
) + tuple(f"{flag}_{phase}" for flag in ("saturated", "voltage_limited") for phase in PHASES)
#: Measured on the wall clock, so kept out of the (deterministic) trace file:
#: Feedback k to the Command echoing it, and how late tick k ran in realtime.
#: They ride in the same block for the rerun recorder; realtime runs write
#: them to ``timing_<strategy>.csv``.
TIMING_COLUMNS = ("loop_latency_s", "tick_lateness_s")


class Trace:
    """Preallocated columns for ``ticks`` samples; ``length`` ticks are valid.

    The columns (and ``length``) live in one float64 block: by default a plain
    array, or a ``multiprocessing.shared_memory`` block that another process
    (the rerun recorder) reads while the loop fills it, with no lock and no
    copy on the loop's side. A row is final once the loop has moved past it.
    """

    def __init__(self, ticks: int, shared: bool = False, columns: tuple[str, ...] = COLUMNS) -> None:
        size = len(columns + TIMING_COLUMNS) * ticks + 1
        shm = shared_memory.SharedMemory(create=True, size=8 * size) if shared else None
        self._map(ticks, shm, columns)
        self._block[:] = np.nan
        self._block[-1] = 0

    def _map(self, ticks: int, shm: shared_memory.SharedMemory | None, columns: tuple[str, ...]) -> None:
        self.ticks = ticks
        self.shm = shm
        self.data_columns = columns
        names = columns + TIMING_COLUMNS
        self._block = np.ndarray((len(names) * ticks + 1,), dtype=np.float64, buffer=shm.buf if shm else None)
        self.columns = {n: self._block[i * ticks:(i + 1) * ticks] for i, n in enumerate(names)}

    @classmethod
    def attach(cls, name: str, ticks: int, columns: tuple[str, ...] = COLUMNS) -> Trace:
        """The same trace in another process (read it, never write it)."""
        trace = cls.__new__(cls)
        trace._map(ticks, shared_memory.SharedMemory(name=name), columns)
        return trace

    @property
    def length(self) -> int:
        return int(self._block[-1])

    @length.setter
    def length(self, value: int) -> None:
        self._block[-1] = value

    def release(self, unlink: bool = False) -> None:
        """Let go of the shared block (``unlink`` by its creator, once nobody reads it)."""
        if self.shm is not None:
            self.columns = {}
            self._block = None
            try:
                self.shm.close()
            except BufferError:  # a view of it is still alive somewhere: the mapping goes with the process
                pass
            if unlink:
                self.shm.unlink()
            self.shm = None

    def file_telemetry(self, tick: int, integrator_nm: float, unsaturated_nm: float, saturated: float) -> None:
        self.columns["integrator_nm"][tick] = integrator_nm
        self.columns["unsaturated_output_nm"][tick] = unsaturated_nm
        self.columns["saturated"][tick] = saturated

    def valid(self) -> dict[str, np.ndarray]:
        return {name: column[: self.length] for name, column in self.columns.items()}

    def write_csv(self, path: Path) -> None:
        data = np.column_stack([self.columns[name][: self.length] for name in self.data_columns])
        np.savetxt(path, data, delimiter=",", header=",".join(self.data_columns), comments="", fmt="%.17g")


def read_trace_csv(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}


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
