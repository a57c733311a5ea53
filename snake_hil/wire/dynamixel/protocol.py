"""Dynamixel Protocol 2.0 and 1.0 packets: encoding and a streaming decoder. Pure, no I/O.

Protocol 2.0 (instruction, and status with INST = 0x55 plus an ERR byte)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | [ERR] | P1 .. Pn | CRC_L CRC_H      LEN = bytes after LEN

Byte stuffing applies from INST to the last parameter: after every ``FF FF FD`` an extra ``FD``
is inserted; LEN and the CRC (CRC-16/BUYPASS: poly 0x8005, init 0, no reflection) cover the
stuffed bytes. Protocol 1.0::

    FF FF | ID | LEN | INST or ERR | P1 .. Pn | CHK      LEN = n + 2, CHK = ~(ID + LEN + INST + sum P)

The decoders accept any byte stream and never raise on input: garbage before a header is
skipped, a partial packet waits for more bytes, a packet with a bad checksum is reported as a
:class:`BadPacket` and the search resumes one byte after its header.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06  # Protocol 1.0 calls it RESET
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


BROADCAST_ID = 0xFE
HEADER2 = b"\xff\xff\xfd\x00"
HEADER1 = b"\xff\xff"
#: longest LEN a Protocol 2.0 packet may declare before the decoder treats the header as garbage
MAX_LENGTH2 = 1024


@dataclass(frozen=True)
class Packet:
    """A decoded packet: instruction (``error`` None) or status (``instruction`` STATUS / None in 1.0)."""

    protocol: int
    id: int
    instruction: int | None
    params: bytes
    error: int | None = None
    raw: bytes = b""


@dataclass(frozen=True)
class BadPacket:
    """A complete packet whose checksum does not match (its ID byte may itself be damaged)."""

    protocol: int
    id: int
    reason: str
    raw: bytes = b""


# --- Protocol 2.0 ----------------------------------------------------------------------------

def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()
#: the register after two bytes, by (register XOR the two bytes as a big-endian word): a 16-bit CRC
#: two bytes a step (built on first use)
_CRC_TABLE2: list[int] = []
#: big-endian 16-bit words of a buffer from offset 1, by word count
_WORDS: dict[int, Callable[[bytes, int], tuple[int, ...]]] = {}


def _crc_table2() -> list[int]:
    table = _CRC_TABLE
    out = [0] * 65536
    for high in range(256):
        first = table[high]
        shifted, index = (first << 8) & 0xFF00, first >> 8
        out[high << 8 : (high + 1) << 8] = [shifted ^ table[index ^ low] for low in range(256)]
    return out


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/BUYPASS of ``data`` (Dynamixel Protocol 2.0), continuing from ``crc``."""
    if not isinstance(data, (bytes, bytearray)):
        data = bytes(data)  # any sequence of byte values
    count = len(data)
    if not count:
        return crc
    table = _CRC_TABLE
    crc = ((crc << 8) & 0xFF00) ^ table[((crc >> 8) & 0xFF) ^ data[0]]
    pairs = (count - 1) >> 1
    if pairs:
        if not _CRC_TABLE2:
            _CRC_TABLE2.extend(_crc_table2())
        table2 = _CRC_TABLE2
        words = _WORDS.get(pairs)
        if words is None:
            words = struct.Struct(f">{pairs}H").unpack_from
            if len(_WORDS) < 1024:
                _WORDS[pairs] = words
        for word in words(data, 1):
            crc = table2[crc ^ word]
    if not count & 1:  # one byte left
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ data[-1]]
    return crc


def stuff(data: bytes) -> bytes:
    """Insert FD after every FF FF FD."""
    if b"\xff\xff\xfd" not in data:
        return bytes(data)
    out = bytearray()
    for byte in data:
        out.append(byte)
        if byte == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(data: bytes) -> bytes:
    """Remove the FD that follows every FF FF FD."""
    if b"\xff\xff\xfd" not in data:
        return bytes(data)
    out = bytearray()
    skip = False
    for i, byte in enumerate(data):
        if skip:
            skip = False
            if byte == 0xFD:
                continue
        out.append(byte)
        if byte == 0xFD and i >= 2 and data[i - 2] == 0xFF and data[i - 1] == 0xFF:
            skip = True
    return bytes(out)


def _frame2(packet_id: int, body: bytes) -> bytes:
    stuffed = stuff(body)
    length = len(stuffed) + 2
    head = HEADER2 + bytes([packet_id & 0xFF, length & 0xFF, (length >> 8) & 0xFF])
    frame = head + stuffed
    crc = crc16(frame)
    return frame + bytes([crc & 0xFF, crc >> 8])


def encode_instruction2(packet_id: int, instruction: int, params: bytes = b"") -> bytes:
    return _frame2(packet_id, bytes([instruction]) + params)


#: (ID, error, parameter count) -> a status frame's first nine bytes (header to ERR) and their CRC
_STATUS_HEADS: dict[tuple[int, int, int], tuple[bytes, int]] = {}


def encode_status2(packet_id: int, error: int, params: bytes = b"") -> bytes:
    key = (packet_id, error, len(params))
    head = _STATUS_HEADS.get(key)
    # byte stuffing applies only where FF FF FD occurs in ERR and the parameters
    if head is None or b"\xff\xff\xfd" in params or (error == 0xFF and params[:2] == b"\xff\xfd"):
        frame = _frame2(packet_id, bytes([Instruction.STATUS, error]) + params)
        if head is None and len(frame) == len(params) + 11 and len(_STATUS_HEADS) < 4096:  # not stuffed
            _STATUS_HEADS[key] = (frame[:9], crc16(frame[:9]))
        return frame
    prefix, prefix_crc = head
    crc = crc16(params, prefix_crc)
    return prefix + params + bytes((crc & 0xFF, crc >> 8))


# --- Protocol 1.0 ----------------------------------------------------------------------------

def checksum1(body: bytes) -> int:
    """Protocol 1.0 checksum of ID, LEN, INST/ERR and parameters."""
    return (~sum(body)) & 0xFF


def _frame1(packet_id: int, code: int, params: bytes) -> bytes:
    body = bytes([packet_id & 0xFF, len(params) + 2, code]) + params
    return HEADER1 + body + bytes([checksum1(body)])


def encode_instruction1(packet_id: int, instruction: int, params: bytes = b"") -> bytes:
    return _frame1(packet_id, instruction, params)


def encode_status1(packet_id: int, error: int, params: bytes = b"") -> bytes:
    return _frame1(packet_id, error, params)


# --- one whole frame ---------------------------------------------------------------------------

CRC_MISMATCH = "CRC mismatch"


def decode_frame2(frame: bytes) -> Packet | BadPacket:
    """One whole Protocol 2.0 packet (header to CRC, its LEN already checked against its size)."""
    if crc16(frame[:-2]) != frame[-2] | (frame[-1] << 8):
        return BadPacket(2, frame[4], CRC_MISMATCH, frame)
    body = unstuff(frame[7:-2])
    code = body[0]
    if code == Instruction.STATUS:
        if len(body) < 2:
            return BadPacket(2, frame[4], "status without error byte", frame)
        return Packet(2, frame[4], code, body[2:], error=body[1], raw=frame)
    return Packet(2, frame[4], code, body[1:], raw=frame)


def decode_frame1(frame: bytes) -> Packet | BadPacket:
    """One whole Protocol 1.0 packet (header to checksum, its LEN already checked against its size)."""
    if checksum1(frame[2:-1]) != frame[-1]:
        return BadPacket(1, frame[2], "checksum mismatch", frame)
    return Packet(1, frame[2], frame[4], frame[5:-1], raw=frame)


# --- streaming decoders ----------------------------------------------------------------------

class Decoder:
    """Streaming decoder for one protocol; ``feed`` returns every packet completed by the bytes."""

    def __init__(self, protocol: int) -> None:
        if protocol not in (1, 2):
            raise ValueError(f"protocol must be 1 or 2, got {protocol!r}")
        self.protocol = protocol
        self._buffer = bytearray()
        self.discarded = 0  # bytes skipped while resynchronising

    def pending(self) -> int:
        return len(self._buffer)

    def reset(self) -> None:
        self._buffer.clear()

    def feed(self, data: bytes) -> list[Packet | BadPacket]:
        self._buffer.extend(data)
        out: list[Packet | BadPacket] = []
        while True:
            item = self._next2() if self.protocol == 2 else self._next1()
            if item is None:
                return out
            out.append(item)

    def _drop(self, count: int) -> None:
        del self._buffer[:count]
        self.discarded += count

    def _next2(self) -> Packet | BadPacket | None:
        buf = self._buffer
        while True:
            start = buf.find(b"\xff\xff\xfd")
            if start < 0:
                keep = 2 if buf.endswith(b"\xff\xff") else 1 if buf.endswith(b"\xff") else 0
                self._drop(len(buf) - keep)
                return None
            if start:
                self._drop(start)
            if len(buf) < 7:
                return None
            if buf[3] == 0xFD or buf[3] != 0x00:  # stuffed FF FF FD FD, or a bad reserved byte
                self._drop(1)
                continue
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > MAX_LENGTH2:
                self._drop(1)
                continue
            total = 7 + length
            if len(buf) < total:
                return None
            packet = decode_frame2(bytes(buf[:total]))
            if isinstance(packet, BadPacket) and packet.reason == CRC_MISMATCH:
                self._drop(1)
            else:
                del self._buffer[:total]  # a whole packet: consumed, not discarded
            return packet

    def _next1(self) -> Packet | BadPacket | None:
        buf = self._buffer
        while True:
            start = buf.find(b"\xff\xff")
            if start < 0:
                keep = 1 if buf.endswith(b"\xff") else 0
                self._drop(len(buf) - keep)
                return None
            if start:
                self._drop(start)
            if len(buf) < 4:
                return None
            if buf[2] == 0xFF:  # three FF in a row: the header starts one later
                self._drop(1)
                continue
            length = buf[3]
            if length < 2:
                self._drop(1)
                continue
            total = 4 + length
            if len(buf) < total:
                return None
            packet = decode_frame1(bytes(buf[:total]))
            if isinstance(packet, BadPacket):
                self._drop(1)
            else:
                del self._buffer[:total]  # a whole packet: consumed, not discarded
            return packet
