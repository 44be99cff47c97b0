"""The roles frames play in the bench's protocol (``docs/protocol.md``), and which DBC message plays each."""

from __future__ import annotations

from dataclasses import dataclass


def modulus(codec, message: str, signal: str) -> int:
    """How many values a counter (or sequence) signal tells apart: 256 for an 8-bit one."""
    low, high = codec.bounds(message, signal)
    return int(high - low) + 1


@dataclass(frozen=True)
class FrameRoles:
    """The DBC messages (and the mechanism's signals in them) that play each role of the protocol.

    ``feedback`` goes from the plant to the controller every tick, its
    ``counter`` signal the tick's number modulo the signal's range;
    ``answer`` comes back, echoing it in ``counter_echo`` with the
    controller's ``state``; ``telemetry`` (optional) comes before the answer
    and echoes the counter too. ``reference`` carries the reference in force,
    ``status`` (optional) the plant's state, ``control`` the bench's
    START/STOP/RESET.
    """

    feedback: str
    reference: str
    answer: str
    telemetry: str | None = None
    status: str | None = None
    control: str = "BenchControl"
    counter: str = "Counter"
    counter_echo: str = "CounterEcho"
    state: str = "ControllerState"
    sequence: str = "Sequence"  # the reference's

    def controller_receives(self) -> tuple[str, ...]:
        return self.control, self.reference, self.feedback

    def controller_sends(self) -> tuple[str, ...]:
        return tuple(name for name in (self.answer, self.telemetry) if name)

    def plant_sends(self) -> tuple[str, ...]:
        """What the bench's side sends (on udp_multicast its bus drops their echo; anywhere else a frame on
        one of these ids comes from another node)."""
        return tuple(name for name in (self.control, self.reference, self.feedback, self.status) if name)
