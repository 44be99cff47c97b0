"""The ``[[faults]]`` of a scenario file: what to inject, into which frames, when, and from which seed.

Every kind of scenario may declare faults (``scenarios/README.md``,
``docs/faults.md``)::

    [[faults]]
    kind = "drop"              # one of KINDS
    frames = ["Feedback"]      # DBC messages of the loop (frame kinds only)
    start_s = 0.12             # default 0
    duration_s = 0.05          # default: to the end of the run
    probability = 0.5          # the fraction of the targeted frames hit (default 1)
    seed = 7                   # default 0; the report records it

A fault is active over the ticks ``[start, end)`` of the run's control periods
(``start_s`` and ``start_s + duration_s`` rounded up to a tick, as a reference
step's time is), never during the START handshake. Three families:

* frame faults (:data:`FRAME_KINDS`), applied by :mod:`harness.faults.layer` to
  the frames between the bus and the bench's node, in both directions;
* sensor faults (:data:`SENSOR_KINDS`) on one signal of the loop's feedback
  frame, as the controller reads it (the trace keeps the true value);
* plant faults (:data:`PLANT_KINDS`), applied by the kind's plant side to the
  emulated plant itself.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from harness.loop.roles import FrameRoles
from harness.wire.codec import Codec
from harness.wire.e2e import CRC_SIGNAL

FRAME_KINDS = {
    "drop": "the targeted frames vanish",
    "delay": "each targeted frame arrives delay_s late",
    "jitter": "each targeted frame arrives late by a uniform draw in [0, jitter_s]",
    "duplicate": "each targeted frame arrives twice",
    "reorder": "a targeted frame is held until the next frame the same way has passed (at most hold_s)",
    "corrupt": "bits of the payload (bits of them, default 1) are flipped; the CRC is not recomputed",
    "freeze_counter": "the frame's counter (Counter, CounterEcho or Sequence) stays at its first value; CRC recomputed",
    "silence": "every frame of one node (node = controller or plant) vanishes: bus-off",
    "babble": "a node sends frames_per_period frames a period on a foreign id (frame_id), random payload",
    "out_of_range": "the targeted frames carry value in signal (as far as the frame carries it); CRC recomputed",
    "forge": "a second node answers each targeted frame, after the genuine answer, with a message (signals) of its own",
}
SENSOR_KINDS = {
    "sensor_offset": "the feedback's signal reads offset more than the plant's value",
    "sensor_noise": "the feedback's signal reads with Gaussian noise of standard deviation std",
    "sensor_quantisation": "the feedback's signal reads rounded to a multiple of step",
}
PLANT_KINDS = {
    "inertia_step": "the plant's inertia is factor times its own",
    "load_step": "load_nm more load torque",
    "dc_bus_dip": "the converter's supply (DC bus, or input line voltage) is factor times its own",
}
KINDS = {**FRAME_KINDS, **SENSOR_KINDS, **PLANT_KINDS}
NODES = ("controller", "plant")
#: the signals a frame's counter may be called, in the order they are looked for
COUNTER_SIGNALS = ("Counter", "CounterEcho", "Sequence")


def counter_signal(signal_names: tuple[str, ...]) -> str | None:
    """The counter among a message's signals (:data:`COUNTER_SIGNALS`), if it has one."""
    return next((name for name in COUNTER_SIGNALS if name in signal_names), None)

_COMMON = ("kind", "start_s", "duration_s", "seed", "probability")
#: the keys of each kind besides the common ones, each True if required
KIND_KEYS: dict[str, dict[str, bool]] = {
    "drop": {"frames": True},
    "delay": {"frames": True, "delay_s": True},
    "jitter": {"frames": True, "jitter_s": True},
    "duplicate": {"frames": True},
    "reorder": {"frames": True, "hold_s": False},
    "corrupt": {"frames": True, "bits": False},
    "freeze_counter": {"frames": True},
    "silence": {"node": False},
    "babble": {"frame_id": True, "extended": False, "frames_per_period": False, "dlc": False},
    "out_of_range": {"frames": True, "signal": True, "value": True},
    "forge": {"frames": False, "message": True, "signals": False},
    "sensor_offset": {"signal": True, "offset": True},
    "sensor_noise": {"signal": True, "std": True},
    "sensor_quantisation": {"signal": True, "step": True},
    "inertia_step": {"factor": True},
    "load_step": {"load_nm": True},
    "dc_bus_dip": {"factor": True},
}


@dataclass(frozen=True)
class FaultSpec:
    """One ``[[faults]]`` entry, checked. ``params`` holds its kind's own keys (numbers, names)."""

    index: int                  # its place in the file, from 0
    kind: str
    frames: tuple[str, ...]     # the DBC messages it targets (frame and sensor kinds)
    start_s: float
    duration_s: float           # math.inf: to the end of the run
    seed: int
    probability: float
    params: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def family(self) -> str:
        return "frame" if self.kind in FRAME_KINDS else "sensor" if self.kind in SENSOR_KINDS else "plant"

    def ticks(self, period_s: float) -> tuple[int, int | float]:
        """The ticks [first, end) it is active over (end math.inf: to the end)."""
        first = math.ceil(self.start_s / period_s - 1e-9)
        if math.isinf(self.duration_s):
            return first, math.inf
        return first, math.ceil((self.start_s + self.duration_s) / period_s - 1e-9)

    def describe(self) -> dict[str, Any]:
        """For the report: the entry as it was read."""
        return {"index": self.index, "kind": self.kind, "frames": list(self.frames), "start_s": self.start_s,
                "duration_s": None if math.isinf(self.duration_s) else self.duration_s, "seed": self.seed,
                "probability": self.probability, **self.params}


class FaultParser:
    """Checks ``[[faults]]`` against the kind's frames (``roles``), the DBC and the plant faults the kind
    supports; ``fail(where, message)`` makes the scenario's one-line error."""

    def __init__(self, codec: Codec, roles: FrameRoles, plant_kinds: frozenset[str], duration_s: float,
                 fail) -> None:
        self.codec, self.roles, self.plant_kinds, self.duration_s, self.fail = (
            codec, roles, plant_kinds, duration_s, fail)
        # BenchControl goes only before and after the run, when no fault acts
        self.loop_frames = (*(n for n in roles.plant_sends() if n != roles.control), *roles.controller_sends())

    def parse(self, raw: Any) -> tuple[FaultSpec, ...]:
        if raw is None:
            return ()
        if not isinstance(raw, list) or not all(isinstance(entry, dict) for entry in raw):
            raise self.fail("[[faults]]", "expected an array of tables ([[faults]] entries)")
        return tuple(self.entry(i, entry) for i, entry in enumerate(raw))

    def entry(self, index: int, entry: dict[str, Any]) -> FaultSpec:
        where = f"[[faults]] #{index + 1}"
        kind = entry.get("kind")
        if not isinstance(kind, str) or kind not in KINDS:
            raise self.fail(f"{where} kind", f"expected one of {', '.join(KINDS)}, got {kind!r}")
        if kind in PLANT_KINDS and kind not in self.plant_kinds:
            allowed = ", ".join(sorted(self.plant_kinds)) or "none"
            raise self.fail(f"{where} kind", f"{kind!r} is not a fault of this kind of plant; its plant faults: {allowed}")
        keys = KIND_KEYS[kind]
        for key in entry:
            if key not in _COMMON and key not in keys:
                raise self.fail(f"{where} {key}", f"unknown key for a {kind} fault; allowed: "
                                f"{', '.join([*_COMMON[1:], *keys])}")
        for key, required in keys.items():
            if required and key not in entry:
                raise self.fail(f"{where} {key}", f"missing (a {kind} fault needs it)")
        start_s = self.number(where, entry, "start_s", 0.0, low=0.0, high=self.duration_s)
        duration_s = (self.number(where, entry, "duration_s", low=0.0, low_open=True) if "duration_s" in entry
                      else math.inf)
        if start_s + duration_s >= self.duration_s:
            duration_s = math.inf  # to the end of the run
        probability = self.number(where, entry, "probability", 1.0, low=0.0, high=1.0)
        seed = entry.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
            raise self.fail(f"{where} seed", f"expected an integer from 0 to 2**63 - 1, got {seed!r}")
        frames, params = self.kind_keys(where, kind, entry)
        return FaultSpec(index, kind, frames, start_s, duration_s, seed, probability, MappingProxyType(params))

    def kind_keys(self, where: str, kind: str, entry: dict[str, Any]) -> tuple[tuple[str, ...], dict[str, Any]]:
        """The frames targeted and the kind's own keys, checked."""
        roles, number = self.roles, self.number
        params: dict[str, Any] = {}
        frames: tuple[str, ...] = ()
        if "frames" in KIND_KEYS[kind]:
            frames = self.frames(where, entry.get("frames", [roles.feedback]))
        if kind == "delay":
            params["delay_s"] = number(where, entry, "delay_s", low=0.0, low_open=True, high=60.0)
        elif kind == "jitter":
            params["jitter_s"] = number(where, entry, "jitter_s", low=0.0, low_open=True, high=60.0)
        elif kind == "reorder":
            params["hold_s"] = number(where, entry, "hold_s", 0.1, low=0.0, low_open=True, high=60.0)
        elif kind == "corrupt":
            params["bits"] = self.integer(where, entry, "bits", 1, 1, 64)
        elif kind == "freeze_counter":
            for name in frames:
                if self.counter_of(name) is None:
                    raise self.fail(f"{where} frames", f"{name} has no counter ({', '.join(COUNTER_SIGNALS)})")
        elif kind == "silence":
            node = entry.get("node", "controller")
            if node not in NODES:
                raise self.fail(f"{where} node", f"expected one of {', '.join(NODES)}, got {node!r}")
            params["node"] = node
            frames = tuple(n for n in roles.plant_sends() if n != roles.control) if node == "plant" \
                else roles.controller_sends()
        elif kind == "babble":
            extended = entry.get("extended", False)
            if not isinstance(extended, bool):
                raise self.fail(f"{where} extended", f"expected true or false, got {extended!r}")
            params["extended"] = extended
            params["frame_id"] = self.integer(where, entry, "frame_id", None, 0, 0x1FFFFFFF if extended else 0x7FF)
            params["frames_per_period"] = self.integer(where, entry, "frames_per_period", 1, 1, 1000)
            params["dlc"] = self.integer(where, entry, "dlc", 8, 0, 8)
        elif kind == "out_of_range":
            params["signal"] = self.signal_of(where, frames, entry["signal"])  # not a counter: freeze_counter's
            params["value"] = number(where, entry, "value")
        elif kind == "forge":
            params["message"] = message = self.message(f"{where} message", entry["message"])
            signals = entry.get("signals", {})
            if not isinstance(signals, dict):
                raise self.fail(f"{where} signals", f"expected a table of signal = value, got {signals!r}")
            known = self.codec.frame(message).signal_names
            for name, value in signals.items():
                if name not in known:
                    raise self.fail(f"{where} signals {name}", f"{message} has no such signal; its signals: {', '.join(known)}")
                if not _finite(value):
                    raise self.fail(f"{where} signals {name}", f"expected a number, got {value!r}")
            params["signals"] = MappingProxyType({k: float(v) for k, v in signals.items()})
        elif kind in SENSOR_KINDS:
            frames = (roles.feedback,)
            params["signal"] = self.signal_of(where, frames, entry["signal"])
            # bounded so that what the controller reads stays a finite number the frame can carry
            if kind == "sensor_offset":
                params["offset"] = number(where, entry, "offset", low=-1e6, high=1e6)
            elif kind == "sensor_noise":
                params["std"] = number(where, entry, "std", low=0.0, low_open=True, high=1e6)
            else:
                params["step"] = number(where, entry, "step", low=1e-9, high=1e6)
        elif kind == "inertia_step":
            params["factor"] = number(where, entry, "factor", low=0.01, high=100.0)
        elif kind == "load_step":
            params["load_nm"] = number(where, entry, "load_nm", low=-1e3, high=1e3)
        elif kind == "dc_bus_dip":
            params["factor"] = number(where, entry, "factor", low=0.0, high=1.0)
        return frames, params

    # -- the checks -----------------------------------------------------------

    def frames(self, where: str, names: Any) -> tuple[str, ...]:
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise self.fail(f"{where} frames", f"expected a non-empty list of message names, got {names!r}")
        for name in names:
            self.message(f"{where} frames", name)
        return tuple(dict.fromkeys(names))

    def message(self, where: str, name: Any) -> str:
        if name not in self.loop_frames:
            raise self.fail(where, f"expected a message of the loop ({', '.join(self.loop_frames)}), got {name!r}")
        return name

    def counter_of(self, message: str) -> str | None:
        return counter_signal(self.codec.frame(message).signal_names)

    def signal_of(self, where: str, frames: tuple[str, ...], name: Any) -> str:
        """``name``, a signal every one of ``frames`` has that a fault may change (not its CRC, not its counter)."""
        for message in frames:
            changeable = [n for n in self.codec.frame(message).signal_names
                          if n != CRC_SIGNAL and n not in COUNTER_SIGNALS]
            if name not in changeable:
                raise self.fail(f"{where} signal", f"{message} has no signal {name!r} to change; its signals: "
                                f"{', '.join(changeable)}")
        return name

    def number(self, where: str, entry: dict[str, Any], key: str, default: float | None = None, *,
               low: float = -math.inf, high: float = math.inf, low_open: bool = False) -> float:
        value = entry.get(key, default)
        if not _finite(value) or value < low or value > high or (low_open and value == low):
            bounds = [f"{'>' if low_open else '>='} {low:g}" if low > -math.inf else "",
                      f"<= {high:g}" if high < math.inf else ""]
            raise self.fail(f"{where} {key}", "expected a number" + (" " if any(bounds) else "")
                            + " and ".join(b for b in bounds if b) + f", got {value!r}")
        return float(value)

    def integer(self, where: str, entry: dict[str, Any], key: str, default: int | None, low: int, high: int) -> int:
        value = entry.get(key, default)
        if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
            raise self.fail(f"{where} {key}", f"expected an integer from {low} to {high}, got {value!r}")
        return value



def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
