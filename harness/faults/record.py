"""The record of a run's fault injections: every injection (``faults_<strategy>.csv``), and what the bench
detected while each fault was at work, when and by whom (the report's ``faults``).

A detection is attributed to every fault that had injected something at or
before its tick, until ``grace_ticks`` after the fault's window (or its last
injection, if later) ended, plus the longest the fault delays a frame: a
watchdog trips some periods after the frames stopped. The controller's own account
of what it detected (:meth:`harness.loop.node.NodeBase.account`) has no
ticks: the report gives it beside, per run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from harness.faults.spec import FaultSpec

CSV_HEADER = "tick,t_s,fault,kind,direction,frame,action,data\n"
#: where an injection was: on a frame's way to the controller or to the bench, a frame another node put on
#: the bus, or in the plant itself
TO_CONTROLLER, TO_BENCH, ON_BUS, IN_PLANT = "to_controller", "to_bench", "on_bus", "plant"


@dataclass
class _Detection:
    count: int
    first_tick: int


@dataclass
class _Stats:
    #: the last tick a frame the fault hit may still show (its window's last, plus the longest it delays a
    #: frame; math.inf: to the end)
    window_last_tick: float
    injected: int = 0
    first_tick: int | None = None
    last_tick: int | None = None
    detections: dict[tuple[str, str], _Detection] = field(default_factory=dict)


class FaultRecord:
    """One run's injections and detections; its CSV (if ``csv_path``) is written as they come."""

    def __init__(self, specs: tuple[FaultSpec, ...], period_s: float, grace_ticks: int,
                 csv_path: Path | None = None) -> None:
        self.specs = specs
        self.period_s = period_s
        self.grace_ticks = grace_ticks
        self._stats = [_Stats(spec.ticks(period_s)[1] - 1 + _lateness_ticks(spec, period_s)) for spec in specs]
        self._file: TextIO | None = None
        if csv_path is not None:
            self._file = csv_path.open("w")
            self._file.write(CSV_HEADER)

    @classmethod
    def for_scenario(cls, scenario, csv_path: Path | None) -> FaultRecord:
        """A run's record: a detection counts for a fault until the bench's watchdog and the command delay
        have had their periods after its last injection."""
        return cls(scenario.faults, scenario.control_period_s,
                   scenario.watchdog_periods + scenario.command_delay_periods + 2, csv_path)

    def injected(self, spec: FaultSpec, tick: int, direction: str, frame: str, action: str,
                 data: bytes | bytearray | None = None) -> None:
        """One injection by ``spec`` at ``tick``: ``action`` in words, ``data`` the frame as it went on."""
        stats = self._stats[spec.index]
        stats.injected += 1
        if stats.first_tick is None:
            stats.first_tick = tick
        stats.last_tick = tick
        if self._file is not None:
            hex_data = bytes(data).hex() if data is not None else ""
            self._file.write(f"{tick},{tick * self.period_s:.9g},{spec.index},{spec.kind},{direction},{frame},"
                             f"\"{action}\",{hex_data}\n")

    def detected(self, by: str, what: str, tick: int) -> None:
        """``by`` (``bench``) detected ``what`` (a bad frame's kind, ``fault CODE``, ...) at ``tick``."""
        grace = self.grace_ticks
        for stats in self._stats:
            if stats.first_tick is not None and stats.first_tick <= tick <= max(stats.last_tick, stats.window_last_tick) + grace:
                detection = stats.detections.get((by, what))
                if detection is None:
                    stats.detections[(by, what)] = _Detection(1, tick)
                else:
                    detection.count += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def summary(self) -> list[dict[str, object]]:
        """Per fault: the entry, what it injected (how many, first and last time) and what was detected."""
        period_s = self.period_s
        out = []
        for spec, stats in zip(self.specs, self._stats):
            out.append({
                **spec.describe(),
                "injected": stats.injected,
                "first_t_s": None if stats.first_tick is None else stats.first_tick * period_s,
                "last_t_s": None if stats.last_tick is None else stats.last_tick * period_s,
                "detected": [{"by": by, "what": what, "count": d.count, "first_t_s": d.first_tick * period_s}
                             for (by, what), d in sorted(stats.detections.items(), key=lambda i: i[1].first_tick)],
            })
        return out


def _lateness_ticks(spec: FaultSpec, period_s: float) -> int:
    """The most ticks a fault makes a frame late (delay, jitter, a reorder's hold)."""
    late_s = max((spec.params.get(key, 0.0) for key in ("delay_s", "jitter_s", "hold_s")), default=0.0)
    return math.ceil(late_s / period_s)


def detection_text(fault: dict[str, object]) -> str:
    """One report.md cell: what was detected of a fault, or why nothing was."""
    if not fault["injected"]:
        return "nothing injected"
    found = fault["detected"]
    if not found:
        return "not detected"
    return "; ".join(f"{d['by']}: {d['what']} x{d['count']} from {_ms(d['first_t_s'])}" for d in found)


def account_text(account: dict[str, object]) -> str:
    """What a reference controller says it detected (:meth:`harness.loop.node.NodeBase.account`), in words."""
    bad = account.get("bad_frames") or {}
    parts = [", ".join(f"{kind} {count}" for kind, count in sorted(bad.items())) or "no bad frame",
             f"skipped {account.get('skipped', 0)}", f"feedback timeouts {account.get('feedback_timeouts', 0)}"]
    if account.get("first_feedback_timeout_s") is not None:
        parts[-1] += f" (the first {account['first_feedback_timeout_s']:.3f} s after START)"
    return "; ".join(parts)


def _ms(t_s: object) -> str:
    return "-" if t_s is None or (isinstance(t_s, float) and math.isnan(t_s)) else f"{t_s * 1e3:.1f} ms"


def fault_lines(faults: list[dict[str, object]]) -> list[str]:
    """report.md's table of a run's faults."""
    lines = ["- faults injected:", "", "  | # | kind | frames | from | injected | first - last | detected |",
             "  |---|---|---|---|---|---|---|"]
    for fault in faults:
        window = _ms(fault["start_s"]) + (f" for {_ms(fault['duration_s'])}" if fault["duration_s"] is not None else " on")
        lines.append(f"  | {fault['index'] + 1} | {fault['kind']} | {', '.join(fault['frames']) or '-'} | {window} | "
                     f"{fault['injected']} | {_ms(fault['first_t_s'])} - {_ms(fault['last_t_s'])} | "
                     f"{detection_text(fault)} |")
    lines.append("")
    return lines
