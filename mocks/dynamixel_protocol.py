"""Dynamixel Protocol 2.0 packets: CRC, byte stuffing, building and parsing.

Written from the protocol facts (``shared/reference/dynamixel/PROTOCOL2.md``):

``FF FF FD 00 | ID | LEN_L LEN_H | INST | params... | CRC_L CRC_H``

- LEN counts INST, the (stuffed) params and the two CRC bytes.
- Status packets carry INST 0x55 and an error byte before their params.
- CRC-16 with polynomial 0x8005, initial value 0, no reflection, no final
  XOR, over header through the last (stuffed) param, sent low byte first.
- Wherever ``FF FF FD`` appears from INST to the last param, one extra
  ``FD`` is inserted after it.

Used by the emulated servo (:mod:`palpate.mocks.dynamixel_emulator`) and by
the byte-exact tests; the real driver speaks through the vendor SDK.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "HEADER",
    "BROADCAST_ID",
    "Instruction",
    "ProtocolError",
    "Packet",
    "crc16",
    "stuff",
    "unstuff",
    "build_packet",
    "build_instruction",
    "build_status",
    "parse_packet",
    "PacketReader",
    "le_bytes",
    "from_le",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
_STUFF_PATTERN = b"\xff\xff\xfd"
_MIN_PACKET = 10  # header(4) + id + len(2) + inst + crc(2)


class Instruction(enum.IntEnum):
    """Protocol 2.0 instruction codes."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93


class ProtocolError(ValueError):
    """Bytes that are not a well-formed Protocol 2.0 packet."""


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16 (poly 0x8005, init 0, no reflection, no final XOR) of ``data``."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in ``body`` (INST through last param)."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if out[-3:] == _STUFF_PATTERN:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Undo :func:`stuff`: drop the ``FD`` that follows each ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if out[-3:] == _STUFF_PATTERN and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, body: bytes) -> bytes:
    """A complete packet around ``body`` = INST + params (unstuffed)."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"ID must be 0..254, got {dxl_id}")
    stuffed = stuff(body)
    length = len(stuffed) + 2
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    crc = crc16(head + stuffed)
    return head + stuffed + bytes([crc & 0xFF, crc >> 8])


def build_instruction(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """An instruction packet."""
    return build_packet(dxl_id, bytes([int(instruction)]) + bytes(params))


def build_status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """A status packet (INST 0x55) with ``error`` byte and ``params``."""
    return build_packet(dxl_id, bytes([Instruction.STATUS, error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """One parsed packet.

    Attributes
    ----------
    id : int
        Servo ID (0xFE broadcast).
    instruction : int
        Instruction code (0x55 for status packets).
    params : bytes
        Parameters after unstuffing; for a status packet without the error byte.
    error : int or None
        Status error byte, None for instruction packets.
    crc_ok : bool
        Whether the received CRC matched.
    """

    id: int
    instruction: int
    params: bytes
    error: int | None = None
    crc_ok: bool = True

    @property
    def is_status(self) -> bool:
        return self.instruction == Instruction.STATUS


def _decode(frame: bytes) -> Packet:
    """Decode one framed packet (header through CRC), CRC checked but not enforced."""
    body = frame[7:-2]
    received = frame[-2] | frame[-1] << 8
    crc_ok = crc16(frame[:-2]) == received
    plain = unstuff(body)
    if not plain:
        raise ProtocolError("packet has no instruction byte")
    instruction, params = plain[0], plain[1:]
    if instruction == Instruction.STATUS:
        if not params:
            raise ProtocolError("status packet without error byte")
        return Packet(frame[4], instruction, bytes(params[1:]), params[0], crc_ok)
    return Packet(frame[4], instruction, bytes(params), None, crc_ok)


def parse_packet(data: bytes) -> Packet:
    """Parse exactly one packet; raises :class:`ProtocolError` on bad framing or CRC."""
    data = bytes(data)
    if len(data) < _MIN_PACKET or not data.startswith(HEADER):
        raise ProtocolError(f"not a Protocol 2.0 packet: {data.hex(' ')}")
    length = data[5] | data[6] << 8
    if len(data) != 7 + length:
        raise ProtocolError(f"LEN says {length} bytes after it, got {len(data) - 7}")
    packet = _decode(data)
    if not packet.crc_ok:
        raise ProtocolError(f"CRC mismatch in {data.hex(' ')}")
    return packet


class PacketReader:
    """Incremental framer: feed raw bytes, take complete packets.

    Bytes before a header are discarded; a packet whose CRC fails is still
    returned (``crc_ok=False``) so that a servo can answer with a CRC error.
    """

    def __init__(self, max_length: int = 1024) -> None:
        self._buffer = bytearray()
        self._max_length = max_length

    def feed(self, data: bytes) -> list[Packet]:
        """Append ``data``; return every packet completed by it, in order."""
        self._buffer.extend(data)
        packets = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:
                del self._buffer[: max(0, len(self._buffer) - 3)]  # keep a possible partial header
                return packets
            del self._buffer[:start]
            if len(self._buffer) < 7:
                return packets
            length = self._buffer[5] | self._buffer[6] << 8
            if length < 3 or length > self._max_length:
                del self._buffer[:1]  # not a real header: resynchronise
                continue
            if len(self._buffer) < 7 + length:
                return packets
            frame = bytes(self._buffer[: 7 + length])
            del self._buffer[: 7 + length]
            try:
                packets.append(_decode(frame))
            except ProtocolError:
                continue


def le_bytes(value: int, size: int) -> bytes:
    """``value`` as ``size`` little-endian bytes (two's complement when negative)."""
    return (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def from_le(data: bytes) -> int:
    """Unsigned little-endian integer from ``data``."""
    return int.from_bytes(data, "little")
