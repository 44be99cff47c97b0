"""What the plant's side does with frames it did not expect: count them, never apply them, and end the
run as a fault only past the scenario's budget.

A bus carries more than the loop: other nodes' frames, a stray datagram, a
frame of the wrong length, a second node answering the bench. None of them
aborts a run any more. Each frame the side reads is either *applied* (the
awaited answer, its telemetry) or one of:

* *ignored*: a frame on an id the loop does not read (another node's
  traffic; counted per id, logged, harmless);
* *bad*, by kind (:data:`BAD_KINDS`): counted, logged, discarded. Past the
  budget (``bad_frames_pct`` of the run's periods in all, or
  ``bad_frames_in_a_row`` with no good answer between them; keys of every
  kind's ``[scenario]``) the plant latches the fault ``BAD_FRAMES`` and
  applies its idle command for the rest of the run, as its watchdog does.

Two answers to the same tick that carry the same command are a duplicate
(the report's ``duplicate_commands``, harmless); two that disagree are the
mark of a second node answering the bench (``conflicting``, bad). The
report's ``timing.frame_checks`` lists the counts, and the first frame of
each bad kind, with its tick.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

#: what makes a frame bad
BAD_KINDS = {
    "malformed": "a frame of the loop that does not fit its DBC message (length, remote, id format)",
    "crc": "a protected frame whose E2E CRC is not its payload's (harness.wire.e2e)",
    "undecodable": "a datagram the interface could not unpack into a frame",
    "foreign_sender": "a frame on an id only the bench sends, from another node",
    "unexpected_echo": "an answer echoing a counter the bench has not sent",
    "conflicting": "a second answer to a tick, with another command: a second node answers",
    "counter": "an ECU's frame whose rolling counter is not the one after its last (lost, repeated or frozen)",
}


@dataclass(frozen=True)
class FrameBudget:
    """How many bad frames a run tolerates before it ends as the fault BAD_FRAMES.

    Defaults: AUTOSAR's E2E state machine judges a window of frames rather than one frame; the bench
    tolerates 1 % of a run's periods, and 10 in a row (10 periods is also the default watchdog).
    """

    percent_of_periods: float = 1.0
    in_a_row: int = 10

    def allowed(self, periods: int) -> int:
        """Bad frames a run of ``periods`` may have in all."""
        return int(self.percent_of_periods / 100.0 * periods)


def frame_id_text(msg: can.Message) -> str:
    """``0x101``, or ``0x00000101x`` for an extended id (another frame than the 11-bit one)."""
    return f"0x{msg.arbitration_id:08X}x" if msg.is_extended_id else f"0x{msg.arbitration_id:03X}"


class FrameChecks:
    """The counts of one run; ``trip(code, message)`` latches the plant's fault when the budget is spent."""

    def __init__(self, budget: FrameBudget, periods: int, trip: Callable[[str, str], None],
                 describe: Callable[[can.Message], str], detected: Callable[[str, int], None] | None = None) -> None:
        self.budget = budget
        self._detected = detected  # told of each frame ignored or bad (what, tick)
        self.allowed = budget.allowed(periods)
        self._trip = trip
        self._describe = describe
        self.bad: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.first: dict[str, str] = {}
        self._in_a_row = 0

    def ignore(self, msg: can.Message, tick: int) -> None:
        frame_id = frame_id_text(msg)
        self.ignored[frame_id] += 1
        if self._detected is not None:
            self._detected(f"ignored {frame_id}", tick)

    def good(self) -> None:
        self._in_a_row = 0

    def bad_frame(self, kind: str, tick: int, msg: can.Message | None, detail: str = "") -> None:
        """Count a bad frame of ``kind`` (a key of BAD_KINDS) met at ``tick``; trip past the budget."""
        self.bad[kind] += 1
        self._in_a_row += 1
        if self._detected is not None:
            self._detected(kind, tick)
        if kind not in self.first:
            what = self._describe(msg) if msg is not None else "no frame"
            self.first[kind] = f"tick {tick}: {what}{'; ' + detail if detail else ''}"
        total = sum(self.bad.values())
        if total > self.allowed or self._in_a_row > self.budget.in_a_row:
            reason = (f"{self._in_a_row} bad frames in a row" if self._in_a_row > self.budget.in_a_row
                      else f"{total} bad frames, more than {self.budget.percent_of_periods:g} % of the periods")
            if self.bad["conflicting"]:
                reason += (f"; a second node answers the bench ({self.bad['conflicting']} conflicting "
                           f"answers, the first at {self.first['conflicting']})")
            self._trip("BAD_FRAMES", f"bad frames: {reason}")

    def summary(self) -> dict[str, object]:
        return {
            "bad": dict(sorted(self.bad.items())),
            "bad_total": sum(self.bad.values()),
            "budget": {"bad_frames_pct": self.budget.percent_of_periods, "allowed": self.allowed,
                       "bad_frames_in_a_row": self.budget.in_a_row},
            "first": dict(sorted(self.first.items())),
            "ignored_by_id": dict(sorted(self.ignored.items())),
        }
