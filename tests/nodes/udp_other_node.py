"""Another node on the bench's udp_multicast group (run inside scripts/netns-run only), for the tests of
frames the bench did not expect.

``stray``: at the first ``Feedback`` it sees and every 100th after it, a datagram that is not a frame
(``b"x"``) and a frame on an id nobody uses (0x555). ``rogue``: it answers every ``Feedback`` with a ``Command`` of its own (-1 N.m,
the feedback's counter, a valid CRC), as the issue's second node did. It prints ``ready`` once its bus is open, and
serves until killed.
"""

from __future__ import annotations

import socket
import sys

import can

from harness import resources
from harness.wire.bus import BusOptions, FrameId, open_bus
from harness.wire.codec import Codec

GROUP, PORT = "239.74.163.2", 43113  # python-can's udp_multicast defaults (IPv4)
FEEDBACK = 0x100


def main(mode: str) -> None:
    interfaces = [name for _, name in socket.if_nameindex()]
    if interfaces != ["lo"]:
        sys.exit(f"udp_other_node: refusing to start outside scripts/netns-run (interfaces: {interfaces})")
    # the kernel filter too: a node that reads every datagram of the group in Python falls behind the bench
    bus = open_bus(BusOptions(interface="udp_multicast", channel=GROUP), [FrameId(FEEDBACK)])
    command = Codec(resources.dbc_path()).frame("Command")
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    print("ready", flush=True)
    seen = 0
    try:
        while True:
            msg = bus.recv(timeout=1.0)
            if msg is None or msg.dlc != 8:
                continue
            seen += 1
            if mode == "rogue":  # it knows the protocol: its frames carry the right CRC
                bus.send(command.encode({"TorqueRef": -1.0, "ControllerState": 1, "CounterEcho": msg.data[7]}))
            elif seen % 100 == 1:
                raw.sendto(b"x", (GROUP, PORT))
                bus.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)))
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main(sys.argv[1])
