"""A kernel acceptance filter for python-can's ``udp_multicast``, as SocketCAN has one.

python-can applies a bus's ``can_filters`` in Python: on ``udp_multicast``
every datagram of the group is received, unpacked into a ``can.Message`` and
only then dropped if no filter takes it, and the interface returns each frame
to its own sender. Across processes in lockstep that was a third of the plant
process's bus receives (its own ``Feedback`` coming back) and two thirds of
the controller's (its ``ControllerTelemetry`` and ``Command``), each a full
receive in Python (benchmarks/README.md, "A kernel acceptance filter").

:func:`attach` gives the bus's socket a classic BPF socket filter
(``SO_ATTACH_FILTER``, no privileges needed) that passes only the datagrams
whose frame id and id format are among the accepted ones, so the others
never leave the kernel. It reads python-can's own wire format: a msgpack map
whose first entry is the float64 ``timestamp`` and whose second is the
``arbitration_id``, then ``is_extended_id`` (``can.interfaces.udp_multicast.utils.pack_message``).
Where the offsets are learned from ``pack_message`` itself, and checked to be
the same for any timestamp and id; if python-can's format ever differs,
nothing is attached and python-can's own filtering works as before. The
program only drops what python-can's filters would drop too (an exact id and
its format; python-can still applies its filters to what passes), and a
datagram too short to hold the fields is dropped, as python-can would fail
to unpack it.

A socket filter sees a UDP datagram from its UDP header on (8 bytes), on IPv4
and IPv6 alike.
"""

from __future__ import annotations

import ctypes
import os
import socket
import struct
import sys
from collections.abc import Iterable

import can

SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # Linux's value; Python does not name it
UDP_HEADER_BYTES = 8
MAX_INSTRUCTIONS = 4096  # BPF_MAXINSNS

# Classic BPF opcodes (linux/filter.h)
_LD_W_ABS, _LD_H_ABS, _LD_B_ABS = 0x20, 0x28, 0x30
_JEQ_K = 0x15
_RET_K = 0x06
_ACCEPT, _DROP = 0xFFFF_FFFF, 0
_LOADS = {4: _LD_W_ABS, 2: _LD_H_ABS, 1: _LD_B_ABS}
_INSTRUCTION = struct.Struct("=HBBI")  # struct sock_filter: code, jt, jf, k


def _packed(arbitration_id: int, is_extended_id: bool, timestamp: float = 0.0) -> bytes:
    from can.interfaces.udp_multicast.utils import pack_message

    return pack_message(can.Message(timestamp=timestamp, arbitration_id=arbitration_id,
                                    is_extended_id=is_extended_id, data=b""))


def _msgpack_uint(value: int) -> bytes:
    """msgpack's encoding of a non-negative int, as msgpack-python packs it (the smallest form)."""
    if value < 0x80:
        return bytes([value])
    for tag, size in ((0xCC, 1), (0xCD, 2), (0xCE, 4)):
        if value < 1 << (8 * size):
            return bytes([tag]) + value.to_bytes(size, "big")
    raise ValueError(f"{value:#x} is not a CAN id")


def _field_layout() -> tuple[int, int] | None:
    """Where a frame's id starts in python-can's datagram, and how many bytes after the id its
    ``is_extended_id`` flag is; None unless both hold for every timestamp and id tried."""
    layouts = set()
    for arbitration_id, extended in ((0, False), (0x7F, False), (0x7FF, False), (0x1FFF_FFFF, True)):
        for timestamp in (0.0, 1.75e9):
            data = _packed(arbitration_id, extended, timestamp)
            encoded = _msgpack_uint(arbitration_id)
            key = b"\xaearbitration_id"
            at = data.find(key)
            if at < 0 or data[at + len(key):at + len(key) + len(encoded)] != encoded:
                return None
            start = at + len(key)
            flag_key = b"\xaeis_extended_id"
            after = start + len(encoded)
            if data[after:after + len(flag_key)] != flag_key or data[after + len(flag_key)] != (0xC3 if extended else 0xC2):
                return None
            layouts.add((start, len(flag_key)))
    return layouts.pop() if len(layouts) == 1 else None


def program(accepted: Iterable, id_at: int, flag_gap: int) -> list[tuple[int, int, int, int]]:
    """The filter's instructions (code, jump if true, jump if false, k): for each accepted frame, its
    id's bytes and then its format's byte compared in turn, a mismatch jumping to the next frame's
    checks; all equal passes the datagram, no frame equal drops it. ``id_at`` and ``flag_gap`` are
    :func:`_field_layout`'s, in the payload."""
    instructions: list[tuple[int, int, int, int]] = []
    for frame in accepted:
        encoded = _msgpack_uint(frame.frame_id)
        checks, offset = [], 0
        while offset < len(encoded):
            size = next(s for s in (4, 2, 1) if len(encoded) - offset >= s)
            checks.append((id_at + offset, size, int.from_bytes(encoded[offset:offset + size], "big")))
            offset += size
        checks.append((id_at + len(encoded) + flag_gap, 1, 0xC3 if frame.is_extended_id else 0xC2))
        next_frame = len(instructions) + 2 * len(checks) + 1
        for at, size, value in checks:
            instructions.append((_LOADS[size], 0, 0, UDP_HEADER_BYTES + at))
            instructions.append((_JEQ_K, 0, next_frame - len(instructions) - 1, value))
        instructions.append((_RET_K, 0, 0, _ACCEPT))
    instructions.append((_RET_K, 0, 0, _DROP))
    return instructions


def attach(bus: can.BusABC, accepted: Iterable) -> bool:
    """Give ``bus``'s socket the kernel filter for the ``accepted`` frames (anything with
    ``frame_id`` and ``is_extended_id``); False, and nothing attached, where that cannot be done
    (not Linux, python-can's format not the one above, no frames, or more than one program holds)."""
    accepted = list(accepted)
    layout = _field_layout() if sys.platform.startswith("linux") and accepted else None
    if layout is None:
        return False
    instructions = program(accepted, *layout)
    if len(instructions) > MAX_INSTRUCTIONS:
        return False
    code = ctypes.create_string_buffer(b"".join(_INSTRUCTION.pack(*i) for i in instructions))
    fprog = struct.pack("@HP", len(instructions), ctypes.addressof(code))  # struct sock_fprog
    sock = socket.socket(fileno=os.dup(bus.fileno()))  # a second descriptor of the bus's socket
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    finally:
        sock.close()
    return True
