"""A kernel acceptance filter for python-can's ``udp_multicast``, as SocketCAN has one.

python-can applies a bus's ``can_filters`` in Python: on ``udp_multicast``
every datagram of the group is received, unpacked into a ``can.Message`` and
only then dropped if no filter takes it, and the interface returns each frame
to its own sender. In a lockstep period across processes the plant received
its own ``Feedback`` back beside the ``ControllerTelemetry`` and the
``Command``, and the controller its own two frames beside the ``Feedback``:
each a full receive in Python (about 45 us here, ``docs/design.md``).

:func:`attach` gives the bus's socket a classic BPF socket filter
(``SO_ATTACH_FILTER``, no privileges needed) that drops, in the kernel, the
datagrams of python-can's own format whose frame id and id format are not
among the accepted ones. That format
(``can.interfaces.udp_multicast.utils.pack_message``) is a msgpack map of
eleven entries whose first is the float64 ``timestamp`` and whose second is
the ``arbitration_id``, then ``is_extended_id``; the offsets are learned from
``pack_message`` itself at each attach and checked for ids of every msgpack
size. A datagram whose first bytes are not that layout (an integer timestamp,
another packer) and one whose ``is_extended_id`` is not a msgpack bool pass,
for python-can to judge as before; so the kernel drops only what python-can's
filters drop too (which still apply to what passes), and a datagram too short
to hold the id. If ``pack_message`` ever packs otherwise, nothing is
attached.

A socket filter sees a UDP datagram from its 8-byte UDP header on, on IPv4
and IPv6 alike. Datagrams queued before the filter is attached are not
filtered (python-can still drops them).
"""

from __future__ import annotations

import ctypes
import socket
import struct
import sys
from collections.abc import Iterable
from dataclasses import dataclass

import can

SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # Linux's value; Python does not name it
UDP_HEADER_BYTES = 8
MAX_INSTRUCTIONS = 4096  # BPF_MAXINSNS

# Classic BPF (linux/filter.h): loads at an absolute offset, a jump on equality, a return
_LD_W_ABS, _LD_H_ABS, _LD_B_ABS = 0x20, 0x28, 0x30
_JEQ_K = 0x15
_RET_K = 0x06
_PASS, _DROP = 0xFFFF_FFFF, 0
_LOADS = {4: _LD_W_ABS, 2: _LD_H_ABS, 1: _LD_B_ABS}
_INSTRUCTION = struct.Struct("=HBBI")  # struct sock_filter: code, jump if true, jump if false, k

_MAP_HEADER = b"\x8b"  # msgpack: a map of eleven entries
_TIMESTAMP_KEY, _ID_KEY, _FORMAT_KEY = b"\xa9timestamp", b"\xaearbitration_id", b"\xaeis_extended_id"  # fixstr
_FLOAT64, _TRUE, _FALSE = 0xCB, 0xC3, 0xC2
#: ids of every msgpack size: fixint, uint8, uint16, uint32
_PROBE_IDS = ((0, False), (0x7F, False), (0x80, False), (0xFF, False), (0x100, False), (0x7FF, False),
              (0xFFFF, True), (0x10000, True), (0x1FFF_FFFF, True))


@dataclass(frozen=True)
class Layout:
    """Where python-can's datagram holds what the filter reads (offsets in the UDP payload)."""

    prefix: tuple[tuple[int, int], ...]  # (offset, byte) that every datagram of the format has
    id_at: int                           # the id's first byte
    format_gap: int                      # from the id's last byte to the is_extended_id value


def _packed(arbitration_id: int, is_extended_id: bool, timestamp: float) -> bytes:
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


def layout() -> Layout | None:
    """python-can's datagram layout, found in its own packer; None unless it is the one above for
    every probe id and timestamp."""
    found = set()
    for arbitration_id, extended in _PROBE_IDS:
        for timestamp in (0.0, 1.75e9):
            data = _packed(arbitration_id, extended, timestamp)
            encoded, at = _msgpack_uint(arbitration_id), data.find(_ID_KEY)
            float_at = len(_MAP_HEADER) + len(_TIMESTAMP_KEY)
            start = at + len(_ID_KEY)
            after = start + len(encoded)
            flag_at = after + len(_FORMAT_KEY)
            if (not data.startswith(_MAP_HEADER + _TIMESTAMP_KEY) or data[float_at] != _FLOAT64 or at < 0
                    or data[start:after] != encoded or data[after:flag_at] != _FORMAT_KEY
                    or data[flag_at:flag_at + 1] != bytes([_TRUE if extended else _FALSE])):
                return None
            found.add(Layout(prefix=((0, _MAP_HEADER[0]), (float_at, _FLOAT64), (at, _ID_KEY[0])), id_at=start,
                             format_gap=len(_FORMAT_KEY)))
    return found.pop() if len(found) == 1 else None


def program(accepted: Iterable, found: Layout, reject: bool = False) -> list[tuple[int, int, int, int]]:
    """The filter's instructions (code, jump if true, jump if false, k).

    First the layout's prefix: a datagram without it passes. Then, for each accepted frame, its id's
    bytes compared in turn (a mismatch jumps to the next frame's checks) and its is_extended_id: the
    frame's own value passes, the other bool goes on to the next frame, anything else passes. No frame
    matched: drop. With ``reject`` the frames given are the ones dropped: a match drops, no match passes.
    """
    matched, unmatched = (_DROP, _PASS) if reject else (_PASS, _DROP)
    code: list[tuple[int, int, int, int]] = []
    checks = len(found.prefix)
    for n, (at, value) in enumerate(found.prefix):  # each mismatch jumps to the PASS right after them
        code.append((_LD_B_ABS, 0, 0, UDP_HEADER_BYTES + at))
        last = n == checks - 1
        code.append((_JEQ_K, 1 if last else 0, 2 * (checks - n - 1), value))
    code.append((_RET_K, 0, 0, _PASS))
    for frame in accepted:
        encoded = _msgpack_uint(frame.frame_id)
        pieces, offset = [], 0
        while offset < len(encoded):
            size = next(s for s in (4, 2, 1) if len(encoded) - offset >= s)
            pieces.append((found.id_at + offset, size, int.from_bytes(encoded[offset:offset + size], "big")))
            offset += size
        next_frame = len(code) + 2 * len(pieces) + 5
        for at, size, value in pieces:
            code.append((_LOADS[size], 0, 0, UDP_HEADER_BYTES + at))
            code.append((_JEQ_K, 0, next_frame - len(code) - 1, value))
        own, other = (_TRUE, _FALSE) if frame.is_extended_id else (_FALSE, _TRUE)
        code.append((_LD_B_ABS, 0, 0, UDP_HEADER_BYTES + found.id_at + len(encoded) + found.format_gap))
        code.append((_JEQ_K, 2, 0, own))       # the frame's format: to the match
        code.append((_JEQ_K, 2, 0, other))     # the other format: the next frame; not a bool: PASS
        code.append((_RET_K, 0, 0, _PASS))
        code.append((_RET_K, 0, 0, matched))
    code.append((_RET_K, 0, 0, unmatched))
    return code


def attach(bus: can.BusABC, accepted: Iterable, reject: bool = False) -> bool:
    """Give ``bus``'s socket the kernel filter for the ``accepted`` frames (anything with
    ``frame_id`` and ``is_extended_id``), or with ``reject`` the filter that drops those and passes the
    rest; False, and nothing attached, where that cannot be done (not Linux, python-can's format not the
    one above, no frames, or more than one program holds)."""
    accepted = list(accepted)
    found = layout() if sys.platform.startswith("linux") and accepted else None
    if found is None:
        return False
    code = program(accepted, found, reject)
    if len(code) > MAX_INSTRUCTIONS:
        return False
    instructions = ctypes.create_string_buffer(b"".join(_INSTRUCTION.pack(*i) for i in code))
    fprog = struct.pack("@HP", len(code), ctypes.addressof(instructions))  # struct sock_fprog
    sock = socket.socket(fileno=bus.fileno())  # the bus's own socket, detached again below
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    finally:
        sock.detach()
    return True
