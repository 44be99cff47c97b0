"""The bench's side of an ECU's own protocol, at run time: its frames out and in, through a mapping.

:class:`EcuLink` turns the plant side's quantities into the ECU's frames (each
feedback message at its cycle, the reference on change and at its cycle, with
the node id in the ids, rolling counters and checksums), and the ECU's frames
into the plant's command, its heartbeat state and its error. It sends and logs
through the plant side (:meth:`harness.loop.side.LoopSide.send`), so the frame
log and the bus load are the run's as on the bench's own protocol; frames it
does not expect are counted by the side's :class:`~harness.loop.checks.FrameChecks`.
"""

from __future__ import annotations

import copy
import math
import time
from operator import attrgetter
from collections.abc import Callable
from dataclasses import dataclass

import can

from harness.ecu.mapping import ENABLE_TIMEOUT_S, REPEAT_S, Binding, Checksum, EcuMapping, FrameSequence, Watch
from harness.ecu.quantities import EcuRoles
from harness.errors import BusError, ControllerError, FrameError, LockstepTimeout
from harness.loop.roles import modulus
from harness.loop.side import POLL_S, LoopSide
from harness.wire.codec import Frame
from harness.wire.e2e import Protection, crc8

#: Trace columns an ECU run adds: the heartbeat state and the error the ECU reported last (NaN before any).
ECU_COLUMNS = ("ecu_state", "ecu_error")


def _checksum_of(checksum: Checksum, frame: Frame) -> Callable[[bytearray], int]:
    """The function that computes a message's checksum byte from its payload (the byte itself left out)."""
    byte = frame.message.get_signal_by_name(checksum.signal).start // 8
    covered = [i for i in range(frame.length) if i != byte]
    if checksum.algorithm == "e2e_bench":
        return Protection.for_frame(frame.frame_id, frame.length, byte).crc
    head = bytes([checksum.data_id & 0xFF, checksum.data_id >> 8])
    if checksum.algorithm == "crc8_sae_j1850":
        return lambda data: crc8(head + bytes(data[i] for i in covered))
    if checksum.algorithm == "sum8":
        return lambda data: (sum(head) + sum(data[i] for i in covered)) & 0xFF
    return lambda data: _xor(head + bytes(data[i] for i in covered))


def _xor(data: bytes) -> int:
    value = 0
    for byte in data:
        value ^= byte
    return value


@dataclass
class _Outgoing:
    """One message the bench sends: its roles' signals, its constants, its counter and checksum."""

    frame: Frame
    signals: tuple[tuple[str, Callable[[LoopSide], float], Callable[[float], float]], ...]  # (signal, source, from SI)
    constants: dict[str, float]
    every_ticks: int
    counter: str | None
    counter_modulus: int
    checksum: tuple[int, Callable[[bytearray], int]] | None
    echoed: bool = False  # its counter is the one the command echoes
    count: int = 0


@dataclass
class _Incoming:
    """One message the ECU sends, and what each of its roles takes from it."""

    frame: Frame
    command: Binding | None = None
    heartbeat: Watch | None = None
    error: Watch | None = None
    counter: str | None = None
    counter_modulus: int = 0
    checksum: tuple[int, Callable[[bytearray], int]] | None = None
    last_count: int | None = None


class EcuLink:
    """Frames between the plant side and an ECU through its mapping.

    ``command`` and ``command_tick`` hold the newest command received (in the bench's units, what
    the side's :meth:`~harness.loop.side.LoopSide.ecu_command` made of it) and the tick during which it
    came; ``state`` and ``error`` the newest heartbeat state and error value; ``heard_s`` when the
    heartbeat was last heard (perf_counter).
    """

    def __init__(self, mapping: EcuMapping, roles: EcuRoles, side: LoopSide) -> None:
        self.mapping = mapping
        self.side = side
        side.bench_frames = False
        codec = mapping.codec
        self._frames: dict[str, Frame] = {}
        for name in {*(b.message for b in mapping.bindings), *mapping.ignore, *mapping.checksums,
                     *(w.message for w in (mapping.heartbeat, mapping.error) if w),
                     *(f.message for s in (mapping.enable, mapping.disable) if s for f in s.frames)}:
            definition = copy.deepcopy(codec.frame(name).message)
            definition.frame_id = mapping.frame_id(name)
            self._frames[name] = Frame(definition, protect=False)
        sources = {(table, name): role.source for table, offered in roles.tables().items()
                   for name, role in offered.items()}
        self._command_source = sources[("command", mapping.command.role)]
        self.feedback = self._outgoing(mapping.of("feedback"), sources)
        self.reference = self._outgoing(mapping.of("reference"), sources)
        self._incoming: dict[tuple[int, bool], _Incoming] = {}
        for binding in mapping.of("command"):
            self._in(binding.message).command = binding
            self._in(binding.message).counter = binding.counter
        for watch, role in ((mapping.heartbeat, "heartbeat"), (mapping.error, "error")):
            if watch is not None:
                incoming = self._in(watch.message)
                setattr(incoming, role, watch)
                incoming.counter = incoming.counter or watch.counter
        for incoming in self._incoming.values():
            if incoming.counter:
                incoming.counter_modulus = modulus(codec, incoming.frame.name, incoming.counter)
        echoed = mapping.echo_of
        for out in self.feedback:
            out.echoed = echoed is not None and out.frame.name == echoed.message
        self._ignored = {(f.frame_id, f.is_extended_id) for f in (self._frames[n] for n in mapping.ignore)}
        self.command = side.idle_command
        self.command_tick = -1
        self.command_echo = -1.0    # the newest command's echo of the feedback counter (a mapping with an echo)
        self.command_received_s = math.nan
        self.commands = 0
        self.state = math.nan
        self.error = math.nan
        self.heard_s = math.nan
        self.enabled = False
        self.disabled = False
        self._step_counts: dict[str, int] = {}  # a sequence frame's counter, by message
        self.sent_counter = -1  # the counter the echoed feedback carried last (lockstep through the mapping)
        side.describe = self.describe

    def _checksum(self, name: str) -> tuple[int, Callable[[bytearray], int]] | None:
        checksum = self.mapping.checksums.get(name)
        if checksum is None:
            return None
        frame = self._frames[name]
        return frame.message.get_signal_by_name(checksum.signal).start // 8, _checksum_of(checksum, frame)

    def _outgoing(self, bindings: tuple[Binding, ...], sources: dict[tuple[str, str], str]) -> list[_Outgoing]:
        by_message: dict[str, list[Binding]] = {}
        for binding in bindings:
            by_message.setdefault(binding.message, []).append(binding)
        period_s = self.side.period_s
        out = []
        for name, group in by_message.items():
            frame = self._frames[name]
            constants = {signal: 0 for signal in frame.signal_names}
            for binding in group:
                constants.update(binding.values)
            counter = next((b.counter for b in group if b.counter), None)
            out.append(_Outgoing(
                frame, tuple((b.signal, attrgetter(sources[(b.table, b.role)]), b.conversion.from_si) for b in group),
                constants,
                max(1, round(min(b.cycle_s for b in group) / period_s)), counter,
                modulus(self.mapping.codec, name, counter) if counter else 0, self._checksum(name)))
        return out

    def _in(self, name: str) -> _Incoming:
        frame = self._frames[name]
        key = (frame.frame_id, frame.is_extended_id)
        if key not in self._incoming:
            self._incoming[key] = _Incoming(frame, checksum=self._checksum(name))
        return self._incoming[key]

    # -- frames out -----------------------------------------------------------

    def _encode(self, out: _Outgoing) -> can.Message:
        side = self.side
        values = dict(out.constants)
        for signal, source, from_si in out.signals:
            values[signal] = from_si(source(side))
        if out.counter:
            values[out.counter] = out.count % out.counter_modulus
            if out.echoed:
                self.sent_counter = values[out.counter]
        out.count += 1
        msg = out.frame.encode(values)
        if out.checksum is not None:
            byte, compute = out.checksum
            msg.data[byte] = compute(msg.data)
        return msg

    def send_tick(self, k: int, reference_changed: bool) -> float:
        """Tick k's frames: a changed reference first, then each feedback message due at k, then a periodic
        reference; returns when the first feedback went out (perf_counter), NaN if none did."""
        side = self.side
        for out in self.reference:
            if reference_changed:
                side.send(self._encode(out))
        sent_s = math.nan
        for out in self.feedback:
            if k % out.every_ticks == 0:
                at = side.send(self._encode(out))
                if sent_s != sent_s:
                    sent_s = at
        for out in self.reference:
            if not reference_changed and k % out.every_ticks == 0:
                side.send(self._encode(out))
        side.log_frames()
        return sent_s

    def send_reference(self) -> None:
        for out in self.reference:
            self.side.send(self._encode(out))

    def _send_sequence(self, sequence: FrameSequence) -> None:
        bench_values = {"@control_period_us": self.side.scenario.control_period_us}
        for step in sequence.frames:
            frame = self._frames[step.message]
            values = {signal: 0 for signal in frame.signal_names}
            values.update({name: bench_values[v] if isinstance(v, str) else v for name, v in step.values.items()})
            if step.counter is not None:
                count = self._step_counts.get(step.message, 0)
                values[step.counter] = count % modulus(self.mapping.codec, step.message, step.counter)
                self._step_counts[step.message] = count + 1
            msg = frame.encode(values)
            checksum = self._checksum(step.message)
            if checksum is not None:
                msg.data[checksum[0]] = checksum[1](msg.data)
            self.side.send(msg)

    def enable(self) -> None:
        """The initial reference and the enable frames, repeated every ``repeat_s``, until the heartbeat shows a
        running state (and no error); then commands count. Without an [enable], the heartbeat is waited for all
        the same (``ENABLE_TIMEOUT_S``); without either, the run starts at once."""
        sequence, heartbeat = self.mapping.enable, self.mapping.heartbeat
        if sequence is None and heartbeat is None:
            self.send_reference()
            self.enabled = True
            return
        timeout_s = sequence.timeout_s if sequence is not None else ENABLE_TIMEOUT_S
        repeat_s = sequence.repeat_s if sequence is not None else REPEAT_S
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send_reference()
            if sequence is not None:
                self._send_sequence(sequence)
            self.side.log_frames()
            until = min(deadline, time.monotonic() + repeat_s)
            while (remaining := until - time.monotonic()) > 0:
                self.poll(min(remaining, POLL_S))
                if self._running():
                    self.side.log_frames()
                    self.enabled = True
                    self.command, self.command_tick = self.side.idle_command, -1
                    return
            self.side.liveness()
        self.disable()  # it may have enabled without the bench hearing it
        error = self.mapping.error
        seen = "never heard" if math.isnan(self.state) else f"last {self._state_text(self.state)}"
        if error is not None and not math.isnan(self.error) and self.error not in error.good:
            seen += f"; {error.message}.{error.signal} = {self._error_text()}"
        after = "of the enable frames" if sequence is not None else "(the mapping has no [enable])"
        raise LockstepTimeout(f"the ECU did not reach {self._good_text(heartbeat)} within {timeout_s:g} s {after} "
                              f"({heartbeat.message}.{heartbeat.signal} {seen}){self.side.seen()}")

    def disable_once(self) -> None:
        """The disable frames at a fault, once (they go again at the end of the run)."""
        if not self.disabled:
            self.disable()

    def disable(self) -> None:
        """The disable frames; best effort (the run may be failing)."""
        self.disabled = True
        if self.mapping.disable is None:
            return
        try:
            self._send_sequence(self.mapping.disable)
            self.side.log_frames()
        except (BusError, ControllerError, FrameError):
            pass

    # -- frames in ------------------------------------------------------------

    def poll(self, timeout_s: float) -> bool | None:
        """Read one frame (waiting up to ``timeout_s``): True if it was a command, False if another, None if
        none came."""
        side = self.side
        try:
            msg = side.bus.recv(timeout=timeout_s)
        except can.CanOperationError as err:
            side.checks.bad_frame("undecodable", side.tick, None, str(err))
            return False
        if msg is None:
            return None
        side.note_received(msg)
        key = (msg.arbitration_id, msg.is_extended_id)
        incoming = self._incoming.get(key)
        if incoming is None:
            if key not in self._ignored and not msg.is_error_frame:
                side.checks.ignore(msg, side.tick)
            return False
        return self._take(incoming, msg)

    def _take(self, incoming: _Incoming, msg: can.Message) -> bool:
        side = self.side
        try:
            values = incoming.frame.decode(msg)
        except FrameError as err:
            side.checks.bad_frame("malformed", side.tick, msg, str(err))
            return False
        if incoming.checksum is not None:
            byte, compute = incoming.checksum
            if msg.data[byte] != compute(msg.data):
                side.checks.bad_frame("crc", side.tick, msg, f"checksum {msg.data[byte]:#04x}, the payload's "
                                      f"{compute(msg.data):#04x}")
                return False
        if incoming.counter:
            count = int(values[incoming.counter])
            last, incoming.last_count = incoming.last_count, count
            if last is not None and count != (last + 1) % incoming.counter_modulus:
                side.checks.bad_frame("counter", side.tick, msg, f"{incoming.counter} {count} after {last}")
        if incoming.heartbeat is not None:
            self.state = values[incoming.heartbeat.signal]
            self.heard_s = time.perf_counter()
        if incoming.error is not None:
            self.error = values[incoming.error.signal]
        if incoming.command is None or not self.enabled:
            return False
        binding = incoming.command
        self.command = side.ecu_command(self._command_source, binding.conversion.to_si(values[binding.signal]))
        self.command_tick = side.tick
        self.command_received_s = time.perf_counter()
        if binding.echo is not None:
            self.command_echo = values[binding.echo]
        self.commands += 1
        side.checks.good()
        return True

    # -- the ECU's health -----------------------------------------------------

    def _running(self) -> bool:
        heartbeat, error = self.mapping.heartbeat, self.mapping.error
        return (heartbeat is None or self.state in heartbeat.good) and (error is None or math.isnan(self.error)
                                                                        or self.error in error.good)

    def health(self, now_s: float) -> tuple[str, str] | None:
        """What is wrong with the ECU now, as (the plant's fault code, why), or None."""
        heartbeat, error = self.mapping.heartbeat, self.mapping.error
        if error is not None and not math.isnan(self.error) and self.error not in error.good:
            return "CONTROLLER_FAULT", f"the ECU reports {error.message}.{error.signal} = {self._error_text()}"
        if heartbeat is not None:
            if self.state not in heartbeat.good:
                return "CONTROLLER_FAULT", (f"the ECU left {self._good_text(heartbeat)}: {heartbeat.message}."
                                            f"{heartbeat.signal} = {self._state_text(self.state)}")
            if now_s - self.heard_s > heartbeat.timeout_s:
                return "CONTROLLER_TIMEOUT", f"no {heartbeat.message} from the ECU for {heartbeat.timeout_s:g} s"
        return None

    def _choice_text(self, watch: Watch, value: float) -> str:
        choices = self._frames[watch.message].message.get_signal_by_name(watch.signal).choices or {}
        if math.isnan(value):
            return "never heard"
        name = choices.get(int(value))
        number = f"{int(value)}" if value == int(value) else f"{value!r}"
        return f"{name} ({number})" if name is not None else number

    def _state_text(self, value: float) -> str:
        return self._choice_text(self.mapping.heartbeat, value)

    def _error_text(self) -> str:
        return self._choice_text(self.mapping.error, self.error)

    def _good_text(self, heartbeat: Watch) -> str:
        return " or ".join(self._state_text(v) for v in sorted(heartbeat.good))

    def summary(self) -> dict[str, object]:
        """report.json's ``timing.ecu``: the commands received and what the ECU said of itself last."""
        heartbeat, error = self.mapping.heartbeat, self.mapping.error
        return {
            "commands": self.commands,
            "state": self._state_text(self.state) if heartbeat is not None and not math.isnan(self.state) else None,
            "error": self._error_text() if error is not None and not math.isnan(self.error) else None,
        }

    def describe(self, msg: can.Message) -> str:
        """One line for a frame, decoded with the ECU's DBC at its node's ids, else its id and bytes. Never raises."""
        frame = next((f for f in self._frames.values()
                      if (f.frame_id, f.is_extended_id) == (msg.arbitration_id, msg.is_extended_id)), None)
        if frame is not None:
            try:
                return f"{frame.name}({', '.join(f'{k}={v:g}' for k, v in frame.decode(msg).items())})"
            except FrameError:
                pass
        try:
            id_text = f"0x{msg.arbitration_id:08X}" if msg.is_extended_id else f"0x{msg.arbitration_id:03X}"
            return f"{id_text} [{bytes(msg.data).hex()}]"
        except Exception:  # not even a frame
            return repr(msg)
