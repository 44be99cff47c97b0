"""End-to-end protection of the bench's frames: a CRC-8 over the frame's id and payload.

Every DBC message with a signal named ``Crc`` is protected (``docs/protocol.md``,
"End-to-end protection"): its ``Crc`` byte holds CRC-8/SAE-J1850 (polynomial
0x1D, the polynomial of AUTOSAR E2E profile 1; initial value 0xFF, final XOR
0xFF, no reflection; the check value of ``b"123456789"`` is 0x4B) computed
over the frame's id as two bytes, low byte first (the data id, as profile 1's
"both bytes" mode puts it: a payload copied onto another id fails), then the
payload's bytes in order without the ``Crc`` byte itself. Together with the
counter or sequence every protected frame carries, a receiver tells a
corrupted, repeated, skipped or misrouted frame from a good one. A CRC is no
authentication: a second node that knows the protocol can compute it (the
bench finds such a node by its answers, :mod:`harness.loop.checks`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

CRC_SIGNAL = "Crc"
POLYNOMIAL = 0x1D
INITIAL = 0xFF
FINAL_XOR = 0xFF


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLYNOMIAL) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


TABLE = _table()


def crc8(data: bytes | bytearray, state: int = INITIAL) -> int:
    """CRC-8/SAE-J1850 of ``data`` (from ``state``, the register before it: INITIAL for a whole message)."""
    table = TABLE
    for byte in data:
        state = table[state ^ byte]
    return state ^ FINAL_XOR


@dataclass(frozen=True)
class Protection:
    """Where one message's CRC sits and what it covers; ``crc(data)`` computes it.

    The CRC is affine in the payload's bits: it is the CRC of the frame with a zero payload, XOR one
    table lookup per covered byte (that byte's own contribution at its place). ``crc`` is that
    expression compiled for the message, about 30 % faster than the byte-by-byte loop of :func:`crc8`,
    whose results it gives (``tests/test_codec.py``).
    """

    crc_byte: int                                 # the payload byte that holds the CRC
    covered: tuple[int, ...]                      # the payload bytes it covers, in order
    crc: Callable[[bytes | bytearray], int] = field(repr=False, compare=False)

    @classmethod
    def for_frame(cls, frame_id: int, length: int, crc_byte: int) -> Protection:
        covered = tuple(i for i in range(length) if i != crc_byte)
        head = bytes([frame_id & 0xFF, (frame_id >> 8) & 0xFF])

        def crc_of(payload: bytes | bytearray) -> int:
            return crc8(head + bytes(payload[i] for i in covered))

        zero = crc_of(bytes(length))
        tables = {}
        for i in covered:
            payload = bytearray(length)
            rows = []
            for value in range(256):
                payload[i] = value
                rows.append(crc_of(payload) ^ zero)
            tables[f"t{i}"] = tuple(rows)
        source = f"def crc(data):\n    return {zero} ^ " + " ^ ".join(f"t{i}[data[{i}]]" for i in covered) + "\n"
        namespace: dict[str, object] = dict(tables)
        exec(compile(source, f"<e2e crc of {frame_id:#x}>", "exec"), namespace)  # noqa: S102 - our own source
        return cls(crc_byte, covered, namespace["crc"])

    def seal(self, data: bytearray) -> None:
        """Write the CRC of ``data`` into its CRC byte."""
        data[self.crc_byte] = self.crc(data)

    def intact(self, data: bytes | bytearray) -> bool:
        return data[self.crc_byte] == self.crc(data)
