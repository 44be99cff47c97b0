"""The fault layer: the bus as the bench's node sees it, with the scenario's frame and sensor faults applied.

:class:`FaultLayer` stands between the plant's side (:class:`harness.loop.side.LoopSide`) and its
python-can bus, and offers the side what a bus does (``send``, ``recv``). Each frame the side sends
goes through the faults that target it on its way to the bus (``to_controller``); each frame the bus
delivers goes through the faults that target it on its way to the side (``to_bench``). Being on the
bench's side of the bus, the layer works the same against a reference controller, the C firmware or a
real ECU: whatever answers, its frames and the frames it is sent are what the faults act on.

Frames another node would send (``babble``, ``forge``) go onto the bus, where the controller meets them,
and to the side as the bus would deliver them: on an interface that returns a node's own frames
(udp_multicast) the bus does that itself, elsewhere the layer does. The frame log records the side's
view (what the side sent, what it was delivered); ``faults_<strategy>.csv`` records each injection with
the frame as it went on (:mod:`harness.faults.record`).

Every random draw comes from the fault's own generator (``numpy.random.default_rng(seed)``), one draw a
targeted frame in the fault's window (more for the kinds that need them): in lockstep, where the frames
of a run are the same each time, a run's injections are too. Delays are on the wall clock (a delayed
frame is released by the next ``send`` or ``recv`` after it is due; ``recv`` waits no longer than that).
"""

from __future__ import annotations

import copy
import heapq
import itertools
import math
import time
from collections import deque
from collections.abc import Callable

import can
import numpy as np

from harness.errors import FrameError
from harness.faults.record import ON_BUS, TO_BENCH, TO_CONTROLLER, FaultRecord
from harness.faults.spec import FaultSpec, counter_signal
from harness.loop.roles import FrameRoles
from harness.wire.e2e import CRC_SIGNAL
from harness.wire.codec import Codec, Frame

EXTENDED_KEY = 1 << 29
#: the kinds that lose the exchange of a tick when they hit its feedback or its answer (and freeze_counter,
#: once the counter it holds is not the frame's own)
LOSING = frozenset({"drop", "silence", "corrupt"})
#: at most this many echoes awaited (a datagram lost on the way must not grow the list)
ECHOES_AWAITED = 1024
#: the most ticks a forged frame waits for the genuine frame it follows (a second node answers after the first;
#: ticks, not seconds: a lockstep run's injections must not depend on the machine's speed)
FORGE_HOLD_TICKS = 10


def frame_key(frame_id: int, is_extended_id: bool) -> int:
    return frame_id | EXTENDED_KEY if is_extended_id else frame_id


def _nothing() -> None:
    pass


class _Fault:
    """A frame or sensor fault at work: its spec, its window in ticks, its generator and its state."""

    def __init__(self, spec: FaultSpec, period_s: float) -> None:
        self.spec = spec
        self.kind = spec.kind
        self.params = spec.params
        self.first, self.end = spec.ticks(period_s)
        self.rng = np.random.default_rng(spec.seed)
        self.frozen: dict[int, float] = {}  # freeze_counter: the counter each frame id stays at

    def active(self, tick: int) -> bool:
        return self.first <= tick < self.end

    def hits(self) -> bool:
        """One draw: whether this frame is hit (the fault's ``probability``)."""
        probability = self.spec.probability
        return probability >= 1.0 or self.rng.random() < probability


class FaultLayer:
    """A bus with the frame and sensor faults of ``specs`` between it and the bench's side.

    ``echoes_own``: the bus returns the frames sent on it (udp_multicast), so the layer does not deliver
    another node's frames itself. ``pump``: runs an inline controller after a frame the layer sends of
    its own accord (a delayed one, a babble). :meth:`follow` gives it the run's tick.
    """

    def __init__(self, bus: can.BusABC, specs: tuple[FaultSpec, ...], codec: Codec, roles: FrameRoles,
                 period_s: float, record: FaultRecord, *, echoes_own: bool, pump: Callable[[], None] = _nothing) -> None:
        self.wrapped = bus
        self.codec = codec
        self.roles = roles
        self.record = record
        self.echoes_own = echoes_own
        self.pump = pump
        self._tick: Callable[[], int] = lambda: -1
        self._clock = time.perf_counter
        self._plant_sends = plant_sends = {frame_key(codec.frame(n).frame_id, False) for n in roles.plant_sends()}
        self._outgoing: dict[int, list[_Fault]] = {}
        self._incoming: dict[int, list[_Fault]] = {}
        self._babble: list[_Fault] = []
        for spec in specs:
            if spec.family == "plant":
                continue
            fault = _Fault(spec, period_s)
            if spec.kind == "babble":
                self._babble.append(fault)
                continue
            for name in spec.frames:
                key = frame_key(codec.frame(name).frame_id, False)
                (self._outgoing if key in plant_sends else self._incoming).setdefault(key, []).append(fault)
        self._exchange = {frame_key(codec.frame(n).frame_id, False) for n in (roles.feedback, roles.answer)}
        self._lost_tick = -1       # the newest tick whose feedback or answer a fault dropped or spoiled
        self._cut_short = False    # an answer was just lost: recv returns rather than wait on
        self._babbled_tick = -1
        self._ready: deque[can.Message] = deque()  # delivered to the side next
        #: (due, order, message): frames delayed on their way out, and on their way in
        self._delayed_out: list[tuple[float, int, can.Message]] = []
        self._delayed_in: list[tuple[float, int, can.Message]] = []
        self._order = itertools.count()
        #: reorder: the frame held each way, with the time it goes at the latest
        self._held: dict[str, tuple[float, can.Message]] = {}
        #: forge: (the tick it goes at the latest, its key, the frame): each goes on the bus right after the
        #: next genuine frame of its id
        self._forged_due: list[tuple[int, int, can.Message]] = []
        #: (key, payload) of the frames sent for another node whose echo (udp_multicast) has not come back yet
        self._echoes_awaited: deque[tuple[int, bytes]] = deque(maxlen=ECHOES_AWAITED)

    def lost(self, tick: int) -> bool:
        """Whether a fault dropped or spoiled (corrupted, froze) tick ``tick``'s feedback or its answer: no
        answer may come, and lockstep does not wait for one (:mod:`harness.loop.lockstep`)."""
        return self._lost_tick == tick

    def follow(self, tick: Callable[[], int]) -> None:
        """Take the run's tick from ``tick()``: -1 before the run and once it is over (no fault is active then,
        and what the layer still holds goes out before the bench's STOP)."""
        self._tick = tick

    # -- the bus's interface --------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._service()
        key = frame_key(msg.arbitration_id, msg.is_extended_id)
        faults = self._outgoing.get(key)
        if not faults:
            self.wrapped.send(msg, timeout)
            self._release_held(TO_CONTROLLER)
        else:
            self._emit(TO_CONTROLLER, self._through(faults, msg, TO_CONTROLLER))
        if self._forged_due:
            self._release_forged(key)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        clock = self._clock
        end = None if timeout is None else clock() + timeout
        ready = self._ready
        while True:
            self._service()
            if ready:
                return ready.popleft()
            if self._cut_short:  # the answer awaited was lost (and what it became, if anything, delivered)
                self._cut_short = False
                return None
            now = clock()
            wait = math.inf if end is None else end - now
            due = self._next_due()
            if due is not None:
                wait = min(wait, due - now)
            msg = self.wrapped.recv(timeout=None if math.isinf(wait) else max(wait, 0.0))
            if msg is not None:
                self._arrived(msg)
            elif end is not None and clock() >= end:
                self._service()
                return ready.popleft() if ready else None

    def shutdown(self) -> None:
        self.wrapped.shutdown()

    # -- the mechanism --------------------------------------------------------

    def _arrived(self, msg: can.Message) -> None:
        key = frame_key(msg.arbitration_id, msg.is_extended_id)
        if self._echoes_awaited and (key, bytes(msg.data)) in self._echoes_awaited:
            # another node's frame the layer sent, back from the bus: delivered as the layer delivers it
            # elsewhere (no fault acts on it, and it is no genuine frame a forged one waits for)
            self._echoes_awaited.remove((key, bytes(msg.data)))
            self._ready.append(msg)
            return
        faults = self._incoming.get(key)
        if not faults:
            self._ready.append(msg)
            self._release_held(TO_BENCH)
        else:
            self._emit(TO_BENCH, self._through(faults, msg, TO_BENCH))
        if self._forged_due:
            self._release_forged(key)

    def _release_forged(self, key: int | None) -> None:
        """The forged frames of id ``key`` (a genuine one has just passed), and those overdue (all of them once
        the run is over)."""
        tick, kept = self._tick(), []
        for due, forged_key, forged in self._forged_due:
            if forged_key == key or due <= tick or tick < 0:
                self._from_another_node(forged)
            else:
                kept.append((due, forged_key, forged))
        self._forged_due = kept

    def _through(self, faults: list[_Fault], msg: can.Message, direction: str) -> list[tuple[float, can.Message]]:
        """The frames (each with its delay) that ``msg`` becomes through the faults active now."""
        tick = self._tick()
        items = [(0.0, msg)]
        for fault in faults:
            if fault.active(tick):
                items = [out for delay, m in items for out in self._apply(fault, tick, delay, m, direction)]
        return items

    def _emit(self, direction: str, items: list[tuple[float, can.Message]]) -> None:
        now = self._clock()
        for delay, msg in items:
            if delay > 0:
                heap = self._delayed_out if direction == TO_CONTROLLER else self._delayed_in
                heapq.heappush(heap, (now + delay, next(self._order), msg))
            elif direction == TO_CONTROLLER:
                self.wrapped.send(msg)
            else:
                self._ready.append(msg)
        if items:
            self._release_held(direction)

    def _release_held(self, direction: str) -> None:
        """A frame has just passed this way: the frame held by a reorder goes after it."""
        if self._held and direction in self._held:
            _, msg = self._held.pop(direction)
            self._emit(direction, [(0.0, msg)])

    def _service(self) -> None:
        """Release what is due (delayed, held and forged frames; all of them once the run is over, before its
        STOP) and babble once a tick."""
        now = math.inf if self._tick() < 0 else self._clock()
        sent = False
        delayed_out, delayed_in = self._delayed_out, self._delayed_in
        while delayed_out and delayed_out[0][0] <= now:
            msg = heapq.heappop(delayed_out)[2]
            msg.timestamp = time.time()
            self.wrapped.send(msg)
            sent = True
        while delayed_in and delayed_in[0][0] <= now:
            msg = heapq.heappop(delayed_in)[2]
            msg.timestamp = time.time()
            self._ready.append(msg)
        for direction, (due, msg) in list(self._held.items()):
            if due <= now:
                del self._held[direction]
                if direction == TO_CONTROLLER:
                    self.wrapped.send(msg)
                    sent = True
                else:
                    self._ready.append(msg)
        if self._forged_due and (self._forged_due[0][0] <= self._tick() or self._tick() < 0):
            self._release_forged(None)
            sent = True
        if self._babble:
            tick = self._tick()
            if tick > self._babbled_tick:
                self._babbled_tick = tick
                for fault in self._babble:
                    if fault.active(tick):
                        self._babble_once(fault, tick)
                        sent = True
        if sent:
            self.pump()

    def _next_due(self) -> float | None:
        dues = [heap[0][0] for heap in (self._delayed_out, self._delayed_in) if heap]
        dues += [due for due, _ in self._held.values()]
        return min(dues) if dues else None

    def _from_another_node(self, msg: can.Message) -> None:
        """A frame another node puts on the bus: the controller's side meets it there, the bench's as the
        bus delivers it."""
        msg.timestamp = time.time()
        self.wrapped.send(msg)
        if self.echoes_own:
            key = frame_key(msg.arbitration_id, msg.is_extended_id)
            if key not in self._plant_sends:  # the bench's own ids: the kernel drops their echo (udp_filter)
                self._echoes_awaited.append((key, bytes(msg.data)))
        else:
            self._ready.append(copy.deepcopy(msg))

    # -- the kinds ------------------------------------------------------------

    def _apply(self, fault: _Fault, tick: int, delay: float, msg: can.Message,
               direction: str) -> list[tuple[float, can.Message]]:
        """What one fault makes of one frame (already ``delay`` late)."""
        if not fault.hits():
            return [(delay, msg)]
        kind, params, record = fault.kind, fault.params, self.record
        spec = fault.spec
        name = self._name(msg)
        if kind in LOSING:
            self._lose(tick, msg, direction)
        if kind in ("drop", "silence"):
            record.injected(spec, tick, direction, name, "dropped")
            return []
        if kind in ("delay", "jitter"):
            extra_s = params["delay_s"] if kind == "delay" else float(fault.rng.uniform(0.0, params["jitter_s"]))
            record.injected(spec, tick, direction, name, f"delayed {extra_s * 1e3:.3f} ms", msg.data)
            return [(delay + extra_s, msg)]
        if kind == "duplicate":
            record.injected(spec, tick, direction, name, "duplicated", msg.data)
            return [(delay, msg), (delay, copy.deepcopy(msg))]
        if kind == "reorder":
            held = self._held.pop(direction, None)
            if held is not None:  # two hit in a row: this one goes first
                record.injected(spec, tick, direction, name, "sent before the frame held", msg.data)
                return [(delay, msg), (0.0, held[1])]
            record.injected(spec, tick, direction, name, "held for the next frame", msg.data)
            self._held[direction] = (self._clock() + delay + params["hold_s"], msg)
            return []
        if kind == "corrupt":
            corrupted = copy.deepcopy(msg)
            bits = fault.rng.choice(8 * len(corrupted.data), size=min(params["bits"], 8 * len(corrupted.data)),
                                    replace=False) if len(corrupted.data) else []
            for bit in bits:
                corrupted.data[bit // 8] ^= 1 << (bit % 8)
            record.injected(spec, tick, direction, name, "flipped bits " + " ".join(str(int(b)) for b in sorted(bits)),
                            corrupted.data)
            return [(delay, corrupted)]
        if kind == "forge":
            forged = self._forged(fault, msg)
            key = frame_key(forged.arbitration_id, forged.is_extended_id)
            self._forged_due.append((tick + FORGE_HOLD_TICKS, key, forged))
            record.injected(spec, tick, ON_BUS, params["message"], f"forged after {name}", forged.data)
            return [(delay, msg)]
        changed = self._changed(fault, msg)
        if changed is None:  # a frame that does not decode: left as it is
            return [(delay, msg)]
        new, action = changed
        if kind == "freeze_counter" and new.data != msg.data:  # a repeated counter: refused by its receiver
            self._lose(tick, msg, direction)
        record.injected(spec, tick, direction, name, action, new.data)
        return [(delay, new)]

    def _lose(self, tick: int, msg: can.Message, direction: str) -> None:
        """``msg`` will not be applied: if it is tick ``tick``'s feedback or answer, that exchange is lost."""
        if frame_key(msg.arbitration_id, msg.is_extended_id) in self._exchange:
            self._lost_tick = tick
            self._cut_short = direction == TO_BENCH

    def _changed(self, fault: _Fault, msg: can.Message) -> tuple[can.Message, str] | None:
        """freeze_counter, out_of_range and the sensor faults: the frame with one signal changed, its CRC
        recomputed (the sender's fault, not the wire's)."""
        frame = self.codec.frame_for(msg)
        if frame is None:
            return None
        try:
            values = frame.decode(msg)
        except FrameError:
            return None
        values.pop(CRC_SIGNAL, None)
        kind, params = fault.kind, fault.params
        if kind == "freeze_counter":
            signal = _counter_of(frame)
            value = fault.frozen.setdefault(msg.arbitration_id, values[signal])
        else:
            signal = params["signal"]
            read = values[signal]
            if kind == "out_of_range":
                value = params["value"]
            elif kind == "sensor_offset":
                value = read + params["offset"]
            elif kind == "sensor_noise":
                value = read + float(fault.rng.normal(0.0, params["std"]))
            else:  # sensor_quantisation
                value = round(read / params["step"]) * params["step"]
        before = values[signal]
        if not math.isfinite(value):  # a reading beyond any number (a noise draw of a huge std): left as it was
            return None
        values[signal] = value
        new = frame.encode(values)
        new.timestamp = msg.timestamp
        return new, f"{signal} {before:.6g} -> {frame.decode(new)[signal]:.6g}"

    def _forged(self, fault: _Fault, trigger: can.Message) -> can.Message:
        """``forge``: the second node's frame answering ``trigger``: the fault's signals, the others 0 (the
        answer's state RUNNING), its counter the trigger's."""
        forged = self.codec.frame(fault.params["message"])
        values = {name: 0.0 for name in forged.signal_names if name != CRC_SIGNAL}
        if self.roles.state in values:
            values[self.roles.state] = forged.choice(self.roles.state, "RUNNING")
        trigger_frame = self.codec.frame_for(trigger)
        counter = _counter_of(forged)
        if trigger_frame is not None and counter is not None and (source := _counter_of(trigger_frame)):
            try:
                values[counter] = trigger_frame.decode(trigger)[source]
            except FrameError:
                pass
        values.update(fault.params["signals"])
        return forged.encode(values)

    def _babble_once(self, fault: _Fault, tick: int) -> None:
        params = fault.params
        for _ in range(params["frames_per_period"]):
            if not fault.hits():
                continue
            data = bytearray(fault.rng.integers(0, 256, size=params["dlc"], dtype=np.uint8).tobytes())
            msg = can.Message(arbitration_id=params["frame_id"], is_extended_id=params["extended"], data=data)
            self._from_another_node(msg)
            self.record.injected(fault.spec, tick, ON_BUS, f"0x{params['frame_id']:X}", "babbled", data)

    def _name(self, msg: can.Message) -> str:
        frame = self.codec.frame_for(msg)
        return frame.name if frame is not None else f"0x{msg.arbitration_id:X}"


def _counter_of(frame: Frame) -> str | None:
    return counter_signal(frame.signal_names)
