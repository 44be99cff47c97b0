"""The kernel acceptance filter on udp_multicast (harness/wire/udp_filter.py), on a real kernel.

Inside scripts/netns-run, frames of every id size python-can's msgpack format has (a 1-byte
fixint, uint8, uint16, uint32), in both id formats, are sent to a bus opened with ``open_bus``.
What its socket holds is then read raw (a second descriptor of the socket, unpacked with
python-can's own ``unpack_message``): exactly the accepted frames and the datagrams not laid out
as python-can packs them, in order, while an unfiltered bus on the same group holds every frame
(so the frames were sent, and the test can fail).
"""

from __future__ import annotations

import json
import sys

import can

from conftest import NETNS_RUN, run_process
from harness.wire import udp_filter
from harness.wire.bus import FrameId

PROBE = r"""
import json, os, socket, sys
import can
from can.interfaces.udp_multicast.utils import unpack_message
from harness.wire.bus import BusOptions, FrameId, open_bus

# one CPU: the loopback delivers in the order sent (one backlog)
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
fd = sys.argv[1] == "fd"
accepted, sent, sentinel = (json.loads(arg) for arg in sys.argv[2:5])
sentinel = tuple(sentinel)
options = BusOptions(interface="udp_multicast", fd=fd).resolved()
filtered = open_bus(options, [FrameId(*f) for f in accepted])
unfiltered = open_bus(options)
sender = open_bus(options)

def held(bus):
    # every datagram the bus's socket holds up to the sentinel, without python-can's receive
    sock = socket.socket(fileno=os.dup(bus.fileno()))
    sock.settimeout(30)
    frames = []
    try:
        while True:
            msg = unpack_message(sock.recv(4096))
            frames.append([msg.arbitration_id, msg.is_extended_id])
            if (msg.arbitration_id, msg.is_extended_id) == sentinel:
                return frames
    finally:
        sock.close()

filtered.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"own", is_fd=fd))  # its own frame, not accepted
for frame_id, extended in sent:
    sender.send(can.Message(arbitration_id=frame_id, is_extended_id=extended, data=b"\x01\x02", is_fd=fd))
# not python-can's usual datagram: an integer timestamp (an id nobody takes), an int for is_extended_id
odd = can.Message(arbitration_id=0x567, is_extended_id=False, data=b"\x03", is_fd=fd)
odd.timestamp = 0
sender.send(odd)
sender.send(can.Message(arbitration_id=0x101, is_extended_id=1, data=b"\x04", is_fd=fd, check=False))
sender.send(can.Message(arbitration_id=sentinel[0], is_extended_id=sentinel[1], data=b"\x05", is_fd=fd))
print(json.dumps({"filtered": held(filtered), "unfiltered": held(unfiltered)}))
for bus in (filtered, unfiltered, sender):
    bus.shutdown()
"""

ACCEPTED = {(0x7F, False), (0x80, False), (0x101, False), (0x180, False), (0x7FF, False), (0x1234567, True),
            (0x7F, True)}
SENT = [(0x100, False), (0x7F, False), (0x7E, False), (0x80, True), (0x80, False), (0x180, True), (0x101, False),
        (0x181, False), (0x1234567, True), (0x1234566, True), (0x567, False), (0x7F, True), (0x7FF, False)]


SENTINEL = (0x180, False)  # accepted, and sent last


def held_frames(mode: str) -> dict[str, list[tuple[int, bool]]]:
    """What the filtered and the unfiltered bus's sockets hold, in a private namespace."""
    arguments = [json.dumps(sorted(ACCEPTED)), json.dumps(SENT), json.dumps(SENTINEL)]
    result = run_process([str(NETNS_RUN), sys.executable, "-c", PROBE, mode, *arguments], 120)
    assert result.returncode == 0, result.stderr
    held = json.loads(result.stdout)
    return {name: [tuple(frame) for frame in frames] for name, frames in held.items()}


ODD = [(0x567, False), (0x101, True)]  # not the layout the filter reads: the kernel lets them by


def check_held(held: dict[str, list[tuple[int, bool]]]) -> None:
    assert held["unfiltered"] == [(0x100, False), *SENT, *ODD, SENTINEL]  # everything was on the bus
    assert held["filtered"] == [frame for frame in SENT if frame in ACCEPTED] + ODD + [SENTINEL]


def test_the_kernel_holds_only_the_accepted_frames_for_a_bus(namespace):
    """Its own frame and every frame python-can's filters would drop never reach the socket, but for
    datagrams not laid out as python-can packs them, which are left to python-can."""
    check_held(held_frames("classic"))


def test_the_kernel_filter_reads_can_fd_datagrams_too(namespace):
    check_held(held_frames("fd"))


def test_python_cans_format_is_the_one_the_filter_reads():
    """The id starts at the same byte for any timestamp and id (the float64 timestamp comes first), as
    found in python-can's own packer; without that, ``attach`` would attach nothing."""
    found = udp_filter.layout()
    from can.interfaces.udp_multicast.utils import pack_message

    data = pack_message(can.Message(timestamp=12.5, arbitration_id=0x1234567, is_extended_id=True, data=b"\x01"))
    assert data[found.id_at:found.id_at + 5] == b"\xce\x01\x23\x45\x67"
    assert data[found.id_at + 5 + found.format_gap] == 0xC3
    assert all(data[at] == byte for at, byte in found.prefix)


def test_a_filter_too_large_for_one_program_is_not_attached():
    """More frames than BPF_MAXINSNS instructions can check: python-can's own filtering alone (nothing
    is attached, and nothing is touched on the bus)."""

    frames = [FrameId(0x1000_0000 + n, is_extended_id=True) for n in range(700)]
    assert len(udp_filter.program(frames, udp_filter.layout())) > udp_filter.MAX_INSTRUCTIONS
    assert udp_filter.attach(None, frames) is False
